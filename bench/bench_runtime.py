"""Real-time stack figures on loopback (SPEC §9).

1. Stack-added one-way latency per direction: encode a WAVEHIL_WAVE_SAMPLE →
   Zenoh → netem shim at zero delay → Zenoh → decode, at 1 kHz and at the default
   wave rate (50 Hz).  Targets: p50 ≤ 0.5 ms, p99 ≤ 2 ms.
2. Shim delay error vs configured: the same path with a 50 ms delay; error =
   measured − 50 ms (raw, and with the zero-delay median subtracted).  Target:
   p99 ≤ 1 ms.
3. Vehicle loop lateness p99 (< 1 ms) and CPU shares, from a 15 s `wavehil up`.

    python bench/bench_runtime.py [--quick]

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

from shared.mavcodec import MavlinkWaveCodec  # noqa: E402
from shared.packets import Direction, WavePacket  # noqa: E402
from shared.transport import Keys, Node, TransportConfig, local_endpoint  # noqa: E402

CLI = [sys.executable, "-m", "shared.cli"]


def start_shim(base: int, delay_ms: float) -> subprocess.Popen:
    return subprocess.Popen(CLI + ["netem", "--base-port", str(base), "--delay-ms", str(delay_ms)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def measure(base: int, rate_hz: float, count: int, direction: str) -> np.ndarray:
    """One-way latencies [ms] raw → shim → delivered for ``count`` samples sent at ``rate_hz``."""
    keys = Keys(1)
    transport = TransportConfig(mode="peer", listen=(local_endpoint("vehicle", base),),
                                connect=(local_endpoint("netem", base),))
    codec = MavlinkWaveCodec(4, system_id=1)
    d = Direction.UP if direction == "up" else Direction.DOWN
    with Node("vehicle" if direction == "up" else "ground", keys, transport) as node:
        node.watch_presence()
        if node.presence.wait_for({"netem.running"}, 30):
            raise RuntimeError("shim not running")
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
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--base-port", type=int, default=26000)
    args = parser.parse_args()
    n_fast = 1500 if args.quick else 5000
    n_slow = 200 if args.quick else 750
    base = args.base_port
    shim = start_shim(base, 0.0)
    try:
        zero = {}
        for direction in ("up", "down"):
            fast = measure(base, 1000.0, n_fast, direction)
            slow = measure(base, 50.0, n_slow, direction)
            zero[direction] = np.median(fast)
            print(f"stack-added latency {direction:>4} @1 kHz : {fmt(fast)}")
            print(f"stack-added latency {direction:>4} @50 Hz : {fmt(slow)}")
    finally:
        shim.terminate()
        shim.wait(timeout=10)
    shim = start_shim(base + 10, 50.0)
    try:
        for direction in ("up", "down"):
            lat = measure(base + 10, 200.0, n_slow * 2, direction)
            err = lat - 50.0
            print(f"shim delay error {direction:>4} (50 ms)  : raw {fmt(err)}")
            print(f"                      minus stack median: {fmt(err - zero[direction])}")
    finally:
        shim.terminate()
        shim.wait(timeout=10)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "s.json")
        duration = "8" if args.quick else "15"
        subprocess.run(CLI + ["up", "--headless", "--quiet", "--base-port", str(base + 20), "--duration", duration,
                              "--setpoint", "1:1,0.5,-1,0.3", "--json", out], cwd=ROOT, check=True)
        s = json.load(open(out))
    late = s["vehicle_lateness"]
    print(f"vehicle step lateness      : p50 {late['p50_ms']} ms  p99 {late['p99_ms']} ms  max {late['max_ms']} ms "
          f"({late['count']} steps, skipped {s['skipped_steps']})")
    for role, p in s["processes"].items():
        print(f"cpu share {role:<8}         : {100 * p['cpu_share']:.1f} % of one core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
