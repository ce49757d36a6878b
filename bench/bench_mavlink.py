"""Cost of the MAVLink 2 wave-sample codec (prints figures, asserts nothing).

Round trip = ``MavlinkWaveCodec.encode`` + ``decode`` of one 4-channel
``WAVEHIL_WAVE_SAMPLE`` (103-byte frame), best of 5 repeats. For comparison:
pymavlink's own generic path (message
``pack`` + ``MAVLink.decode``) and ``MavEndpoint.parse`` of the same frame.

    python bench/bench_mavlink.py            # 5 x 50 000
    python bench/bench_mavlink.py --quick    # 3 x 5 000 (CI smoke)
"""

from __future__ import annotations

import argparse
import os
import sys
import timeit

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wavehil.shared.mavcodec import MavlinkWaveCodec, mav  # noqa: E402
from wavehil.shared.mavendpoint import MavEndpoint  # noqa: E402
from wavehil.shared.samples import Direction, WavePacket  # noqa: E402


def best_us(fn, number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer iterations")
    args = p.parse_args(argv)
    number, repeat = (5_000, 3) if args.quick else (50_000, 5)

    pkt = WavePacket(1, Direction.UP, 123456, 987654321, (0.125, -1.5, 2.25, 1e-3), 42.0, 20_000)
    codec = MavlinkWaveCodec(4)
    frame = codec.encode(pkt)
    assert codec.decode(frame) == pkt

    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mav.MAVLink(None, srcSystem=255, srcComponent=190)

    def pymavlink_rt():
        m = tx.wavehil_wave_sample_encode(
            pkt.sender_time_us,
            pkt.energy,
            pkt.seq,
            pkt.period_us,
            pkt.incarnation,
            pkt.vehicle_id,
            0,
            4,
            list(pkt.values) + [0.0] * 4,
        )
        rx.decode(bytearray(m.pack(tx)))

    ep = MavEndpoint(255, 190)
    rows = [
        ("MavlinkWaveCodec encode", lambda: codec.encode(pkt)),
        ("MavlinkWaveCodec decode", lambda: codec.decode(frame)),
        ("MavlinkWaveCodec round trip", lambda: codec.decode(codec.encode(pkt))),
        ("pymavlink pack + MAVLink.decode", pymavlink_rt),
        ("MavEndpoint.parse (1 frame)", lambda: ep.parse(frame)),
    ]
    print(f"frame {len(frame)} bytes, best of {repeat} x {number}")
    for name, fn in rows:
        print(f"  {name:<36} {best_us(fn, number, repeat):7.2f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
