"""The wave link's slice of the dialect (``wavelink_v20``) against the whole dialect (``wavehil_v20``).

The processes of the loop load only the slice (half a second less per process when no .pyc is
kept); a frame must not depend on which of the two packed it: the same message ids, CRC extras,
field layouts and enum values, and byte-identical frames, signed or not.
"""

from __future__ import annotations

import importlib.util
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.mavlink import wavehil_v20 as full
from wavehil.shared.mavlink import wavelink_v20 as slim
from wavehil.shared.signing import Signer

ROOT = Path(__file__).resolve().parents[1]


def _gen_module():
    spec = importlib.util.spec_from_file_location("gen_dialect", ROOT / "tools" / "gen_dialect.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_regenerated_slice_is_byte_identical(tmp_path):
    gen = _gen_module()
    out = gen.generate(ROOT / "shared" / "mavlink" / "wavehil.xml", tmp_path / "any_name.py", wavelink=True)
    committed = (ROOT / "shared" / "mavlink" / "wavelink_v20.py").read_bytes()
    assert out.read_bytes() == committed, "run `python tools/gen_dialect.py` and commit the result"
    stale = tmp_path / "stale.py"
    stale.write_bytes(committed + b"# edited\n")
    assert gen.main(["--check", "--wavelink-out", str(stale)]) == 1


def test_the_slice_holds_the_wave_link_messages_with_the_full_dialects_layout():
    gen = _gen_module()
    wanted = set(gen.WAVELINK_MESSAGES) | {
        c.msgname for c in full.mavlink_map.values() if c.msgname.startswith("WAVEHIL_")
    }
    got = {c.msgname for c in slim.mavlink_map.values()}
    print(sorted(got))
    assert got == wanted and len(got) == 14  # 8 common.xml messages (PARAM_SET for the live shaper) + 6 of wavehil.xml
    for msgid, cls in slim.mavlink_map.items():
        ref = full.mavlink_map[msgid]
        assert (cls.msgname, cls.id, cls.crc_extra) == (ref.msgname, ref.id, ref.crc_extra)
        assert (cls.fieldnames, cls.ordered_fieldnames, cls.fieldtypes) == (
            ref.fieldnames,
            ref.ordered_fieldnames,
            ref.fieldtypes,
        )
        assert (cls.array_lengths, cls.unpacker.format, cls.unpacker.size) == (
            ref.array_lengths,
            ref.unpacker.format,
            ref.unpacker.size,
        )
    # every enum of the slice is the full dialect's, entry for entry; the project's are all there
    for name, entries in slim.enums.items():
        assert {v: e.name for v, e in entries.items()} == {v: e.name for v, e in full.enums[name].items()}, name
    assert {n for n in full.enums if n.startswith("WAVEHIL_")} <= set(slim.enums)
    for const in ("MAV_COMP_ID_AUTOPILOT1", "MAV_TYPE_GCS", "MAV_FRAME_LOCAL_NED", "MAV_SEVERITY_WARNING"):
        assert getattr(slim, const) == getattr(full, const)


def _values(cls, rng: random.Random) -> dict:
    """Random in-range values for every field of a message class (extension fields included)."""
    ints = {"int8_t": 7, "uint8_t": 8, "int16_t": 15, "uint16_t": 16, "int32_t": 31, "uint32_t": 32}
    ints |= {"int64_t": 63, "uint64_t": 64}
    out: dict = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if ftype == "char":
            out[name] = bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, max(n, 1) + 1)))
            continue
        if ftype in ("float", "double"):
            draw = lambda: rng.uniform(-1e3, 1e3)  # noqa: E731
        else:
            bits = ints[ftype]
            lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if bits % 2 else (0, 2**bits - 1)
            draw = lambda lo=lo, hi=hi: rng.randint(lo, hi)  # noqa: E731
        out[name] = [draw() for _ in range(n)] if n else draw()
    return out


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_frames_are_byte_identical_to_the_full_dialects(signed):
    rng = random.Random(14)
    key = bytes(range(32))
    for cls in slim.mavlink_map.values():
        for _ in range(5):
            values = _values(cls, rng)
            frames = []
            for dialect in (slim, full):
                signer = Signer(key, link_id=3, clock=lambda: 1_700_000_000.0) if signed else None
                ep = MavEndpoint(7, 9, signer=signer, dialect=dialect)
                ep.mav.seq = 42
                frames.append(ep.build(cls.msgname, **values))
            assert frames[0] == frames[1], cls.msgname
            if not signed:  # and both dialects parse it to the same fields
                (a,), (b,) = MavEndpoint().parse(frames[0]), MavEndpoint(dialect=full).parse(frames[0])
                assert a.to_dict() == b.to_dict()


_LOOP_IMPORTS = """
import json, sys
from wavehil.app.simulator import SimConfig, simulate
import wavehil.vehicle.process, wavehil.groundstation.process, wavehil.netem.shim
import wavehil.shared.signing_setup, wavehil.shared.runtime
import wavehil.app.sides, wavehil.app.launcher  # the children's command module, `wavehil up` itself
import wavehil.app.dashboard.app
simulate(SimConfig(duration_s=0.2))
print(json.dumps(sorted(m for m in sys.modules if m.startswith("wavehil.shared.mavlink."))))
"""


def test_the_loop_never_loads_the_full_dialect():
    # a simulation, the modules of the three real-time processes, the launcher's and the dashboard's:
    # the slice only (the GCS bridge and the tlog tools load the whole dialect when they are used)
    proc = subprocess.run([sys.executable, "-c", _LOOP_IMPORTS], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    print("dialect modules loaded:", loaded)
    assert loaded == ["wavehil.shared.mavlink.wavelink_v20"]
