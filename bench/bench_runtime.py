"""Real-time stack figures on loopback (targets: docs/architecture.md §7).

1. Stack-added one-way latency per direction: encode a WAVEHIL_WAVE_SAMPLE →
   Zenoh → netem shim at zero delay → Zenoh → decode, at 1 kHz and at the default
   wave rate (50 Hz).  Targets: p50 ≤ 0.5 ms, p99 ≤ 2 ms.
2. Shim delay error vs configured: the same path with a 50 ms delay; error =
   measured − 50 ms (raw, and with the zero-delay median subtracted).  Target:
   p99 ≤ 1 ms.
3. Vehicle loop lateness p99 (< 1 ms) and CPU shares, from a 15 s `wavehil up`.

    python bench/bench_runtime.py [--quick] [--base-port N] [--no-signing]

MAVLink signing is on, as in a deployed system: the bench makes a fresh key for the
run (in a temporary directory), passes it to every process it starts
(``--signing-key``) and signs and verifies its own wave samples with it, so the
latencies include the signing cost.  ``--no-signing`` runs everything unsigned.
``--quick``: fewer samples and a shorter ``wavehil up`` (about 40 s in all).

Prints figures; asserts nothing (machines here are noisy).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from tests.support import free_base_port  # noqa: E402
from wavehil.shared.keys import create_key, key_fingerprint  # noqa: E402
from wavehil.shared.samples import Direction, WavePacket  # noqa: E402
from wavehil.shared.signing_setup import OFF, SigningSetup, signing_from_args  # noqa: E402
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint  # noqa: E402

CLI = [sys.executable, "-m", "wavehil"]


def run_signing(tmp: str, enabled: bool = True) -> tuple[SigningSetup, list[str]]:
    """This run's signing: a fresh key in ``tmp`` and the flags that give it to a process
    (``--no-signing`` when disabled).  The setup is resolved as the processes resolve it."""
    if not enabled:
        return OFF, ["--no-signing"]
    path = str(create_key(os.path.join(tmp, "signing.key")))
    setup = signing_from_args(argparse.Namespace(signing=True, signing_key=path, allow_unsigned=False))
    return setup, ["--signing-key", path]


class Shim:
    """``wavehil netem`` as a child process; its output goes to a log file, shown if it does not start."""

    def __init__(self, base: int, delay_ms: float, signing_flags: list[str], tmp: str):
        self.log_path = os.path.join(tmp, f"netem-{base}.log")
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                CLI + ["netem", "--base-port", str(base), "--delay-ms", str(delay_ms), *signing_flags],
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def describe_failure(self) -> str:
        state = "running" if self.proc.poll() is None else f"exited with {self.proc.returncode}"
        with open(self.log_path, errors="replace") as fh:
            tail = fh.read().strip().splitlines()[-10:]
        return f"shim not running (process {state}); its output:\n  " + "\n  ".join(tail or ["(none)"])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def measure(shim: Shim, base: int, rate_hz: float, count: int, direction: str, signing: SigningSetup) -> np.ndarray:
    """One-way latencies [ms] raw → shim → delivered for ``count`` samples sent at ``rate_hz``.

    The samples are signed and verified with ``signing`` as the vehicle (up) or the ground
    station (down) would; the shim passes wave frames unchanged."""
    keys = Keys(1)
    transport = TransportConfig(
        mode="peer", listen=(local_endpoint("vehicle", base),), connect=(local_endpoint("netem", base),)
    )
    role = "vehicle" if direction == "up" else "ground"
    codec = signing.wave_codec(role, 4, 1, 1)
    d = Direction.UP if direction == "up" else Direction.DOWN
    with Node(role, keys, transport) as node:
        node.watch_presence()
        if node.presence.wait_for({"netem.running"}, 30):
            raise RuntimeError(shim.describe_failure())
        node.subscribe(keys.wave(direction, "delivered"), "rx")
        pub = node.publisher(keys.wave(direction, "raw"))
        # the shim's subscriber must be matched before timing starts
        time.sleep(0.5)
        sent = {}
        lat = []
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for seq in range(count):
            t_next += period
            while time.monotonic() < t_next:
                time.sleep(max(0.0, t_next - time.monotonic() - 0.0002))
            t0 = time.monotonic()
            sent[seq] = t0
            pub.put(codec.encode(WavePacket(1, d, seq, 0, (0.1, 0.2, 0.3, 0.4), float(seq), 20000)))
            for item in node.drain():
                lat.append(_latency_ms(codec, item, sent))
        deadline = time.monotonic() + 2.0
        while sent and time.monotonic() < deadline:
            try:
                item = node.inbox.get(timeout=0.1)
            except Exception:
                continue
            lat.append(_latency_ms(codec, item, sent))
    return np.asarray(lat)


def _latency_ms(codec, item, sent) -> float:
    """Arrival (stamped in the Zenoh callback) − send, plus the decode time of this frame."""
    t0 = time.perf_counter()
    pkt = codec.decode(item.payload)
    decode_s = time.perf_counter() - t0
    return (item.t_mono - sent.pop(pkt.seq) + decode_s) * 1e3


def fmt(arr: np.ndarray) -> str:
    return f"p50 {np.percentile(arr, 50):6.3f} ms  p99 {np.percentile(arr, 99):6.3f} ms  (n={arr.size})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples, an 8 s `wavehil up` (CI smoke)")
    parser.add_argument(
        "--base-port",
        type=int,
        default=None,
        help="first of three base ports (N, N+10, N+20; default: free ones from 26000)",
    )
    parser.add_argument(
        "--no-signing",
        dest="signing",
        action="store_false",
        help="run every process unsigned (default: sign with a fresh per-run key)",
    )
    args = parser.parse_args()
    n_fast = 1500 if args.quick else 5000
    n_slow = 200 if args.quick else 750
    if args.base_port is None:
        bases = [free_base_port(26000) for _ in range(3)]
    else:
        bases = [args.base_port + 10 * k for k in range(3)]
    with tempfile.TemporaryDirectory(prefix="wavehil-bench-runtime-") as tmp:
        signing, signing_flags = run_signing(tmp, args.signing)
        print(
            "signing                    : "
            + (f"on (fresh run key {key_fingerprint(signing.key)})" if signing.enabled else "off")
        )
        shim = Shim(bases[0], 0.0, signing_flags, tmp)
        try:
            zero = {}
            for direction in ("up", "down"):
                fast = measure(shim, bases[0], 1000.0, n_fast, direction, signing)
                slow = measure(shim, bases[0], 50.0, n_slow, direction, signing)
                zero[direction] = np.median(fast)
                print(f"stack-added latency {direction:>4} @1 kHz : {fmt(fast)}")
                print(f"stack-added latency {direction:>4} @50 Hz : {fmt(slow)}")
        finally:
            shim.stop()
        shim = Shim(bases[1], 50.0, signing_flags, tmp)
        try:
            for direction in ("up", "down"):
                lat = measure(shim, bases[1], 200.0, n_slow * 2, direction, signing)
                err = lat - 50.0
                print(f"shim delay error {direction:>4} (50 ms)  : raw {fmt(err)}")
                print(f"                      minus stack median: {fmt(err - zero[direction])}")
        finally:
            shim.stop()
        out = os.path.join(tmp, "s.json")
        duration = "8" if args.quick else "15"
        subprocess.run(
            CLI
            + [
                "up",
                "--headless",
                "--quiet",
                "--base-port",
                str(bases[2]),
                "--duration",
                duration,
                "--setpoint",
                "1:1,0.5,-1,0.3",
                "--json",
                out,
                *signing_flags,
            ],
            cwd=ROOT,
            check=True,
        )
        with open(out) as fh:
            s = json.load(fh)
    late = s["vehicle_lateness"]
    print(
        f"vehicle step lateness      : p50 {late['p50_ms']} ms  p99 {late['p99_ms']} ms  max {late['max_ms']} ms "
        f"({late['count']} steps, skipped {s['skipped_steps']})"
    )
    for role, p in s["processes"].items():
        print(f"cpu share {role:<8}         : {100 * p['cpu_share']:.1f} % of one core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
