#!/usr/bin/env python3
"""Regenerate the wavehil MAVLink 2 dialect module from its XML.

Usage::

    python tools/gen_dialect.py            # rewrite shared/mavlink/wavehil_v20.py
    python tools/gen_dialect.py --check    # exit 1 if the committed module is stale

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


def render(xml_path: Path = XML_PATH) -> bytes:
    """Return the generated module's bytes for the dialect XML at ``xml_path``.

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


def generate(xml_path: Path = XML_PATH, out_path: Path = OUT_PATH) -> Path:
    """Generate the dialect module from ``xml_path`` into ``out_path``.

    The bytes written depend only on the XML and on the installed pymavlink,
    not on ``out_path``. Returns ``out_path``.
    """
    data = render(xml_path)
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
    args = p.parse_args(argv)
    if args.check:
        fresh = render(args.xml)
        current = args.out.read_bytes() if args.out.exists() else b""
        if fresh != current:
            print(f"{args.out} is stale: run python tools/gen_dialect.py and commit it", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date")
        return 0
    generate(args.xml, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
