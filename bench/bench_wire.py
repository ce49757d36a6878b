"""Per-packet cost of a wave sample's path through the wire (prints figures, asserts nothing).

One direction of the simulator's tick, piece by piece and end to end, best of ``repeat``:
``WaveSender.frame`` (E_s, framing, MAVLink encode and CRC), the impaired link (``send`` +
``deliver`` and the simulator's ``relay``, default and an impaired profile), ``decode_wave`` (CRC and
checks, or a frame the codec recalls) and the receiver (``offer`` + ``tick``, the default budget
policy), on a 4-channel wave.

    python bench/bench_wire.py            # 5 x 20 000
    python bench/bench_wire.py --quick    # 3 x 2 000 (CI smoke)
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import numpy as np  # noqa: E402

from wavehil.netem.model import ImpairedLink, LinkProfile  # noqa: E402
from wavehil.shared.mavcodec import MavlinkWaveCodec  # noqa: E402
from wavehil.shared.packets import RejectCounter, WaveSender, decode_wave  # noqa: E402
from wavehil.shared.receivers import make_receiver, offer  # noqa: E402
from wavehil.shared.samples import Direction  # noqa: E402

PERIOD = 0.02
SLACK = 1e-9
IMPAIRED = LinkProfile(delay_ms=100.0, jitter_ms=20.0, loss=0.1, loss_corr=0.3)


def _waves(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return list(rng.normal(size=(n, 4)))


def run(n: int, part: str, profile: LinkProfile, recall: bool = False) -> float:
    """CPU seconds of ``n`` packets through ``part`` (frames, links and receivers built fresh); ``recall``: the
    codec recalls every frame it wrote (MavlinkWaveCodec's ``recall``, as the simulator's one codec does)."""
    waves = _waves(n)
    codec = MavlinkWaveCodec(4, recall=n + 1 if recall else 0)
    sender = WaveSender(codec, 1, Direction.UP, PERIOD, RejectCounter())
    frames = [sender.frame(j, j * PERIOD, w) for j, w in enumerate(waves)]
    sender = WaveSender(codec, 1, Direction.UP, PERIOD, RejectCounter())
    link = ImpairedLink(profile, seed=1)
    rx = make_receiver("budget", 4)
    rejects = RejectCounter()
    events: list[str] = []
    # decoded by another codec: the frames stay recalled by this one for the timed part
    packets = [decode_wave(MavlinkWaveCodec(4), f, 1, Direction.UP, j, None, rejects) for j, f in enumerate(frames)]
    send, deliver, relay, frame, tick = link.send, link.deliver, link.relay, sender.frame, rx.tick
    t0 = time.process_time()
    if part == "frame":
        for j, w in enumerate(waves):
            frame(j, j * PERIOD, w)
    elif part == "link":
        for j, f in enumerate(frames):
            t = j * PERIOD
            send(t, f)
            deliver(t + SLACK)
    elif part == "relay":  # the simulator's per-tick path: send, then deliver the payloads
        for j, f in enumerate(frames):
            t = j * PERIOD
            relay(t, [f], t + SLACK)
    elif part == "decode":
        for j, f in enumerate(frames):
            decode_wave(codec, f, 1, Direction.UP, j, None, rejects)
    elif part == "receiver":
        for j, p in enumerate(packets):
            offer(rx, p, "restarted", events)
            tick(j)
    elif part == "sim":  # the whole path as the simulator takes it (relay; with recall)
        for j, w in enumerate(waves):
            t = j * PERIOD
            for payload in relay(t, [frame(j, t, w)], t + SLACK):
                p = decode_wave(codec, payload, 1, Direction.UP, j, None, rejects)
                if p is not None:
                    offer(rx, p, "restarted", events)
            tick(j)
    else:  # the whole path
        for j, w in enumerate(waves):
            t = j * PERIOD
            send(t, frame(j, t, w))
            for d in deliver(t + SLACK):
                p = decode_wave(codec, d.payload, 1, Direction.UP, j, None, rejects)
                if p is not None:
                    offer(rx, p, "restarted", events)
            tick(j)
    return time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer packets")
    args = p.parse_args(argv)
    n, repeat = (2_000, 3) if args.quick else (20_000, 5)
    rows = [
        ("WaveSender.frame (E_s + encode)", "frame", LinkProfile(), False),
        ("WaveSender.frame (recalling codec)", "frame", LinkProfile(), True),
        ("link send + deliver (no impairment)", "link", LinkProfile(), False),
        ("link relay (no impairment)", "relay", LinkProfile(), False),
        ("link send + deliver (100+-20 ms, 10 % loss)", "link", IMPAIRED, False),
        ("link relay (100+-20 ms, 10 % loss)", "relay", IMPAIRED, False),
        ("decode_wave", "decode", LinkProfile(), False),
        ("decode_wave (a frame the codec recalls)", "decode", LinkProfile(), True),
        ("budget receiver offer + tick", "receiver", LinkProfile(), False),
        ("whole path (no impairment)", "all", LinkProfile(), False),
        ("whole path (impaired)", "all", IMPAIRED, False),
        ("simulator's path (relay, recall; no impairment)", "sim", LinkProfile(), True),
    ]
    print(f"per packet, best of {repeat} x {n} (CPU time)")
    for name, part, prof, recall in rows:
        best = min(run(n, part, prof, recall) for _ in range(repeat))
        print(f"  {name:<46} {best / n * 1e6:7.2f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
