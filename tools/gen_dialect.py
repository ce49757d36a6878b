#!/usr/bin/env python3
"""Regenerate the wavehil MAVLink 2 dialect module from its XML.

Usage::

    python tools/gen_dialect.py            # rewrite shared/mavlink/wavehil_v20.py and wavelink_v20.py
    python tools/gen_dialect.py --check    # exit 1 if a committed module is stale

The generated module is committed (no build-time mavgen/lxml, no
``MAVLINK_DIALECT`` environment variable, no ``mavutil``). Regenerate and
commit it whenever ``shared/mavlink/wavehil.xml`` or the installed pymavlink
(whose ``common.xml`` we include) changes; ``tests/test_mavlink.py`` fails
until you do.

How: mavgen resolves ``<include>`` relative to the including file, so the
project XML is copied into a temporary directory next to the
``common.xml``/``standard.xml``/``minimal.xml`` shipped inside the installed
pymavlink wheel, and mavgen (Python3 language, wire protocol 2.0, schema
validation on) writes the module there.

Two modules come out of the one XML: ``wavehil_v20.py``, the whole dialect (every
``common.xml`` message, 1.8 MB; the GCS bridge and the tlog tools), and ``wavelink_v20.py``,
the wave link's slice of it: the project's messages and enums plus the few standard messages
the processes exchange among themselves (:data:`WAVELINK_MESSAGES`) and the enums those
reference.  The slice is generated from the same XML elements, copied verbatim, so its message
ids, CRC extras and frames are the whole dialect's (tests/test_wavelink.py compares them); it
loads in a few milliseconds instead of half a second.

Determinism: mavgen's Python output depends only on the XML contents except
for ``DIALECT``, which it derives from the output file name. We always
generate under the fixed name ``wavehil_v20.py`` and then set
``DIALECT = "wavehil"``, so the bytes do not depend on ``out_path``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shutil
import sys
import tempfile
from importlib.resources import files
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
XML_PATH = ROOT / "shared" / "mavlink" / "wavehil.xml"
OUT_PATH = ROOT / "shared" / "mavlink" / "wavehil_v20.py"
DIALECT_NAME = "wavehil"
_INCLUDES = ("common.xml", "standard.xml", "minimal.xml")
_GEN_NAME = "wavehil_v20.py"
WAVELINK_OUT_PATH = ROOT / "shared" / "mavlink" / "wavelink_v20.py"
_WAVELINK_GEN_NAME = "wavelink_v20.py"
#: the standard messages of the wave link (vehicle, ground station, netem shim, dashboard and
#: launcher among themselves); every message of wavehil.xml is in the slice too
WAVELINK_MESSAGES = (
    "HEARTBEAT",
    "SYSTEM_TIME",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "SET_POSITION_TARGET_LOCAL_NED",
    "POSITION_TARGET_LOCAL_NED",
    "STATUSTEXT",
    "PARAM_SET",  # the GCS bridge's live shaper limits to the ground station, on the mode key
)
#: enums the slice keeps although no kept message's field names them (endpoint defaults)
WAVELINK_EXTRA_ENUMS = ("MAV_COMPONENT",)


def _wavelink_xml(xml_path: Path, v20) -> str:
    """One self-contained XML (no ``<include>``): wavehil.xml's enums and messages, the
    :data:`WAVELINK_MESSAGES` of the included files and the enums every kept message names."""
    import xml.etree.ElementTree as ET

    chain = [ET.fromstring((v20 / name).read_text(encoding="utf-8")) for name in reversed(_INCLUDES)]
    own = ET.parse(xml_path).getroot()
    messages = {m.get("name"): m for root in chain for m in root.iter("message")}
    enums = {e.get("name"): e for root in chain for e in root.iter("enum")}
    missing = [name for name in WAVELINK_MESSAGES if name not in messages]
    if missing:
        raise RuntimeError(f"the included XML has no message(s) {missing}")
    kept_messages = [messages[name] for name in WAVELINK_MESSAGES] + list(own.iter("message"))
    wanted = {f.get("enum") for m in kept_messages for f in m.iter("field") if f.get("enum")}
    wanted.update(WAVELINK_EXTRA_ENUMS)
    own_enums = list(own.iter("enum"))
    wanted.difference_update(e.get("name") for e in own_enums)
    kept_enums = [e for name, e in enums.items() if name in wanted] + own_enums
    if len(kept_enums) - len(own_enums) != len(wanted):
        raise RuntimeError(f"the included XML lacks enum(s) {sorted(wanted - set(enums))}")
    root = ET.Element("mavlink")
    for tag in ("version", "dialect"):  # the version of the first file mavgen reads sets HEARTBEAT's default
        ET.SubElement(root, tag).text = chain[0].findtext(tag) if tag == "version" else own.findtext(tag)
    ET.SubElement(root, "enums").extend(kept_enums)
    ET.SubElement(root, "messages").extend(kept_messages)
    return ET.tostring(root, encoding="unicode")


def render(xml_path: Path = XML_PATH, wavelink: bool = False) -> bytes:
    """Return the generated module's bytes for the dialect XML at ``xml_path``.

    ``wavelink``: the wave link's slice of the dialect (``wavelink_v20.py``) instead of the
    whole of it.

    Raises
    ------
    RuntimeError
        If mavgen rejects the XML (the message carries mavgen's output).
    """
    from pymavlink.generator import mavgen, mavparse

    xml_path = Path(xml_path)
    with tempfile.TemporaryDirectory(prefix="wavehil_gen_") as td:
        tmp = Path(td)
        v20 = files("pymavlink.dialects.v20")
        if wavelink:
            src = tmp / "wavelink.xml"
            src.write_text(_wavelink_xml(xml_path, v20), encoding="utf-8")
            out = tmp / _WAVELINK_GEN_NAME
        else:
            for name in _INCLUDES:
                (tmp / name).write_bytes((v20 / name).read_bytes())
            src = tmp / xml_path.name
            shutil.copyfile(xml_path, src)
            out = tmp / _GEN_NAME
        opts = mavgen.Opts(str(out), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=True)
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(src)])
        except SystemExit as exc:  # some mavgen error paths call exit()
            raise RuntimeError(f"mavgen exited ({exc.code}):\n{log.getvalue()}") from None
        if not ok or not out.exists():
            raise RuntimeError(f"mavgen failed:\n{log.getvalue()}")
        text = out.read_text(encoding="utf-8")
    text, n = re.subn(r'^DIALECT = "[^"\n]*"$', f'DIALECT = "{DIALECT_NAME}"', text, count=1, flags=re.MULTILINE)
    if n != 1:
        raise RuntimeError("generated module has no DIALECT line to normalise")
    if td in text:  # nothing path-dependent may remain
        raise RuntimeError("generated module embeds the temporary directory path")
    return text.encode("utf-8")


def generate(xml_path: Path = XML_PATH, out_path: Path = OUT_PATH, wavelink: bool = False) -> Path:
    """Generate the dialect module (or with ``wavelink`` its slice) from ``xml_path`` into ``out_path``.

    The bytes written depend only on the XML and on the installed pymavlink,
    not on ``out_path``. Returns ``out_path``.
    """
    data = render(xml_path, wavelink)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(out_path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(out_path)
    return out_path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--check",
        action="store_true",
        help="do not write; exit 1 if the committed module differs from a fresh generation",
    )
    p.add_argument("--xml", type=Path, default=XML_PATH, help=f"dialect XML (default {XML_PATH})")
    p.add_argument("--out", type=Path, default=OUT_PATH, help=f"module to write (default {OUT_PATH})")
    p.add_argument(
        "--wavelink-out",
        type=Path,
        default=WAVELINK_OUT_PATH,
        help=f"the wave link's slice to write (default {WAVELINK_OUT_PATH})",
    )
    args = p.parse_args(argv)
    targets = ((args.out, False), (args.wavelink_out, True))
    if args.check:
        status = 0
        for out, wavelink in targets:
            fresh = render(args.xml, wavelink)
            current = out.read_bytes() if out.exists() else b""
            if fresh != current:
                print(f"{out} is stale: run python tools/gen_dialect.py and commit it", file=sys.stderr)
                status = 1
            else:
                print(f"{out} is up to date")
        return status
    for out, wavelink in targets:
        generate(args.xml, out, wavelink)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
