"""Soak every decoder with valid, mutated, truncated and random frames (prints figures; exit 1 on a crash).

Decoders: ``MavlinkWaveCodec.decode`` (plain and with a signing verifier),
``MavEndpoint.parse`` (plain and with a verifier).
Per decoder ``--frames`` inputs (default 100 000) drawn from a seeded mix:

    valid      a fresh, correct frame (for the signed paths: freshly signed)
    mutated    a correct frame after 1-4 random edits (bit flip, byte set,
               insertion, deletion, header byte, append), or the same frame
               replayed (signed paths)
    truncated  a correct frame cut at a random length
    random     random bytes, half of them starting with the decoder's magic

A *crash* is any exception other than the documented ``RejectedFrame``
(``MavEndpoint.parse`` must never raise), or an accepted frame that is not
a valid packet. Also prints the cost of signing: µs per signed
encode + verify of one wave sample, next to the unsigned round trip.

    python bench/soak_decoders.py                 # 100 000 frames per decoder
    python bench/soak_decoders.py --frames 20000  # quicker
    python bench/soak_decoders.py --quick         # 10 000 frames, shorter cost timing (CI smoke)
"""

from __future__ import annotations

import argparse
import math
import os
import random
import sys
import time
import timeit
from collections import Counter

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wavehil.shared.mavcodec import MavlinkWaveCodec  # noqa: E402
from wavehil.shared.mavendpoint import MavEndpoint  # noqa: E402
from wavehil.shared.packets import RejectedFrame  # noqa: E402
from wavehil.shared.samples import Direction, WavePacket  # noqa: E402
from wavehil.shared.signing import Signer, Verifier  # noqa: E402

KEY = bytes(range(32))
CHANNELS = 4
EXTREMES = (0.0, -0.0, 5e-324, 1e-300, 1.0, -1.0, 1e154, 1e300, 1.7976931348623157e308, -1.7976931348623157e308)


def random_packet(rng: random.Random, seq: int) -> WavePacket:
    def value() -> float:
        return rng.choice(EXTREMES) if rng.random() < 0.1 else rng.uniform(-10.0, 10.0)

    return WavePacket(
        vehicle_id=rng.randrange(256),
        direction=rng.randrange(2),
        seq=seq if rng.random() < 0.9 else rng.choice((0, 2**32 - 1, rng.randrange(2**32))),
        sender_time_us=rng.randrange(-(2**63), 2**63),
        values=tuple(value() for _ in range(CHANNELS)),
        energy=abs(value()),
        period_us=rng.choice((20_000, 1, 2**32 - 1)),
    )


def mutate(rng: random.Random, frame: bytes, magic: bytes) -> bytes:
    data = bytearray(frame)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        n = len(data)
        if op == 0 and n:
            data[rng.randrange(n)] ^= 1 << rng.randrange(8)
        elif op == 1 and n:
            data[rng.randrange(n)] = rng.randrange(256)
        elif op == 2:
            i = rng.randint(0, n)
            data[i:i] = rng.randbytes(rng.randint(1, 8))
        elif op == 3 and n:
            i = rng.randrange(n)
            del data[i : i + rng.randint(1, 8)]
        elif op == 4 and n > 3:
            data[rng.randint(1, min(9, n - 1))] = rng.choice((0, 1, 2, 3, 0x7F, 0xFD, 0xFE, 0xFF))
        else:
            data += rng.randbytes(rng.randint(1, 20))
    return bytes(data)


def inputs(rng: random.Random, n: int, make_valid, magic: bytes, replay: bool):
    """Yield (kind, data) for n inputs; make_valid(i) returns a fresh correct frame."""
    last = make_valid(0)
    for i in range(n):
        r = rng.random()
        if r < 0.25:
            last = make_valid(i)
            yield "valid", last
        elif r < 0.60:
            if replay and rng.random() < 0.1:
                yield "mutated", last  # the same (signed) frame again: a replay
            else:
                yield "mutated", mutate(rng, make_valid(i), magic)
        elif r < 0.80:
            f = make_valid(i)
            yield "truncated", f[: rng.randrange(len(f))]
        else:
            body = rng.randbytes(rng.randint(0, 140))
            yield "random", (magic + body) if rng.random() < 0.5 else body


def check_packet(pkt) -> bool:
    return (
        isinstance(pkt, WavePacket)
        and len(pkt.values) == CHANNELS
        and all(math.isfinite(v) for v in pkt.values)
        and math.isfinite(pkt.energy)
        and pkt.energy >= 0
        and pkt.period_us >= 1
    )


def soak_codec(name: str, encoder, decoder, magic: bytes, n: int, seed: int, replay: bool = False) -> dict:
    rng = random.Random(seed)

    def make_valid(i: int) -> bytes:
        return encoder.encode(random_packet(rng, i))

    # generate first, then time the decoder alone
    data = list(inputs(rng, n, make_valid, magic, replay))
    reasons: Counter = Counter()
    kinds: Counter = Counter()
    crashes = []
    accepted = 0
    decode = decoder.decode
    t0 = time.perf_counter()
    for kind, frame in data:
        kinds[kind] += 1
        try:
            pkt = decode(frame)
        except RejectedFrame as exc:
            reasons[exc.reason] += 1
            continue
        except Exception as exc:  # a crash
            crashes.append((kind, frame.hex(), f"{type(exc).__name__}: {exc}"))
            continue
        if not check_packet(pkt):
            crashes.append((kind, frame.hex(), f"accepted an invalid packet {pkt!r}"))
        accepted += 1
    dt = time.perf_counter() - t0
    return {
        "name": name,
        "frames": n,
        "seconds": dt,
        "accepted": accepted,
        "reasons": reasons,
        "kinds": kinds,
        "crashes": crashes,
    }


def soak_endpoint(name: str, tx: MavEndpoint, rx: MavEndpoint, n: int, seed: int, replay: bool = False) -> dict:
    rng = random.Random(seed)
    builders = [
        lambda: tx.heartbeat(),
        lambda: tx.attitude(rng.randrange(2**32), rng.uniform(-3, 3), 0.1, 0.2, 0.0, 0.0, 0.0),
        lambda: tx.local_position_ned(rng.randrange(2**32), 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
        lambda: tx.statustext("info", "soak " + str(rng.random())),
        lambda: tx.mode(1, controller=rng.choice(("passive", "naive"))),
        lambda: tx.link_config(vehicle_id=1, delay_ms=rng.uniform(0, 500)),
        lambda: tx.wave_sample(values=[rng.uniform(-1, 1)] * 4, energy=1.0, period_us=20000, seq=rng.randrange(2**32)),
    ]

    def make_valid(i: int) -> bytes:
        if rng.random() < 0.1:  # several frames in one payload
            return b"".join(rng.choice(builders)() for _ in range(rng.randint(2, 4)))
        return rng.choice(builders)()

    data = list(inputs(rng, n, make_valid, b"\xfd", replay))
    kinds: Counter = Counter(k for k, _ in data)
    crashes = []
    messages = 0
    parse = rx.parse
    t0 = time.perf_counter()
    for kind, payload in data:
        try:
            messages += len(parse(payload))
        except Exception as exc:  # parse must never raise
            crashes.append((kind, payload.hex(), f"{type(exc).__name__}: {exc}"))
    dt = time.perf_counter() - t0
    return {
        "name": name,
        "frames": n,
        "seconds": dt,
        "accepted": messages,
        "reasons": Counter(rx.rejects.as_dict()),
        "kinds": kinds,
        "crashes": crashes,
    }


def report(r: dict) -> None:
    rate = r["frames"] / r["seconds"] if r["seconds"] > 0 else float("inf")
    print(f"\n{r['name']}")
    print(f"  inputs    {r['frames']:>8}  ({', '.join(f'{k} {v}' for k, v in sorted(r['kinds'].items()))})")
    print(f"  speed     {rate:>8.0f} frames/s  ({1e6 / rate:.2f} µs per input)")
    print(f"  accepted  {r['accepted']:>8}")
    total = sum(r["reasons"].values())
    print(f"  rejected  {total:>8}")
    for reason, count in r["reasons"].most_common():
        print(f"    {reason:<18} {count:>8}")
    print(f"  crashes   {len(r['crashes']):>8}")
    for kind, data, err in r["crashes"][:5]:
        print(f"    [{kind}] {err}\n      {data[:160]}")


def signing_cost(number: int = 20_000, repeat: int = 5) -> None:
    pkt = WavePacket(1, Direction.UP, 1, 0, (0.125, -1.5, 2.25, 1e-3), 42.0, 20_000)
    plain = MavlinkWaveCodec(CHANNELS)
    tx = MavlinkWaveCodec(CHANNELS, signer=Signer(KEY, 1))
    rx = MavlinkWaveCodec(CHANNELS, verifier=Verifier(KEY))
    signer = Signer(KEY, 2)
    ep_tx, ep_rx = MavEndpoint(1, 1, signer=Signer(KEY, 3)), MavEndpoint(255, 190, verifier=Verifier(KEY))
    ep_plain_tx, ep_plain_rx = MavEndpoint(1, 1), MavEndpoint(255, 190)
    frame = plain.encode(pkt)

    def best(fn) -> float:
        return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6

    def verify_us() -> float:
        signed = [tx.encode(pkt) for _ in range(number)]
        times = []
        for _ in range(repeat):
            v = Verifier(KEY)
            check = v.check
            t0 = time.perf_counter()
            for f in signed:
                check(f)
            times.append(time.perf_counter() - t0)
            assert v.accepted == number
        return min(times) / number * 1e6

    rows = [
        ("wave round trip, unsigned (encode + decode)", best(lambda: plain.decode(plain.encode(pkt)))),
        ("wave round trip, signed (encode + sign + decode + verify)", best(lambda: rx.decode(tx.encode(pkt)))),
        ("  of which Signer.sign_block", best(lambda: signer.sign_block(frame))),
        ("  of which Verifier.check", verify_us()),
        (
            "HEARTBEAT via MavEndpoint, unsigned (build + parse)",
            best(lambda: ep_plain_rx.parse(ep_plain_tx.heartbeat())),
        ),
        (
            "HEARTBEAT via MavEndpoint, signed (build + sign + parse + verify)",
            best(lambda: ep_rx.parse(ep_tx.heartbeat())),
        ),
    ]
    assert ep_rx.rejects.total == 0 and rx.verifier.rejects.total == 0
    print(f"\nsigning cost (best of {repeat} x {number}):")
    for label, us in rows:
        print(f"  {label:<66} {us:6.2f} µs")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--quick", action="store_true", help="10 000 inputs per decoder and a shorter signing cost timing (CI smoke)"
    )
    p.add_argument(
        "--frames", type=int, default=None, metavar="N", help="inputs per decoder (default 100000; 10000 with --quick)"
    )
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--no-cost", action="store_true", help="skip the signing cost measurement")
    args = p.parse_args(argv)
    if args.frames is None:
        args.frames = 10_000 if args.quick else 100_000
    if args.frames < 1:
        p.error("--frames must be >= 1")
    n, seed = args.frames, args.seed
    results = [
        soak_codec("MavlinkWaveCodec.decode", MavlinkWaveCodec(CHANNELS), MavlinkWaveCodec(CHANNELS), b"\xfd", n, seed),
        soak_codec(
            "MavlinkWaveCodec.decode, signed (Verifier)",
            MavlinkWaveCodec(CHANNELS, signer=Signer(KEY, 1)),
            MavlinkWaveCodec(CHANNELS, verifier=Verifier(KEY)),
            b"\xfd",
            n,
            seed + 1,
            replay=True,
        ),
        soak_endpoint("MavEndpoint.parse", MavEndpoint(1, 1), MavEndpoint(255, 190), n, seed + 3),
        soak_endpoint(
            "MavEndpoint.parse, signed (Verifier)",
            MavEndpoint(1, 1, signer=Signer(KEY, 2)),
            MavEndpoint(255, 190, verifier=Verifier(KEY)),
            n,
            seed + 4,
            replay=True,
        ),
    ]
    for r in results:
        report(r)
    if not args.no_cost:
        signing_cost(*((2_000, 3) if args.quick else (20_000, 5)))
    crashes = sum(len(r["crashes"]) for r in results)
    print(f"\ntotal: {sum(r['frames'] for r in results)} inputs through {len(results)} decoders, {crashes} crashes")
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
