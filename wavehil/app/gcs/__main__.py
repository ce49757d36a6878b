"""The bridge as a module run: ``python -m wavehil.app.gcs`` takes the flags of ``wavehil gcs-bridge``."""

from __future__ import annotations

import argparse
import sys

from wavehil.app.flags import CliError

from .process import register


def _main(argv=None) -> int:
    """``python -m wavehil.app.gcs [gcs-bridge flags]`` (same as ``wavehil gcs-bridge``)."""
    parser = argparse.ArgumentParser(prog="python -m wavehil.app.gcs")
    sub = parser.add_subparsers(dest="command")
    register(sub)
    args = parser.parse_args(["gcs-bridge", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
