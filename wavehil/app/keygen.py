"""``wavehil keygen``: write a new MAVLink signing key (:mod:`wavehil.shared.keys`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wavehil.shared.keys import DEFAULT_ENV, create_key, default_key_path, key_fingerprint, load_key

__all__ = ["cmd_keygen", "register"]


def cmd_keygen(args) -> int:
    try:
        path = create_key(args.out, overwrite=args.force)
    except FileExistsError:
        target = args.out or default_key_path()
        print(
            f"wavehil: error: {target} exists; keep it, or replace it with --force "
            "(every process must then use the new key)",
            file=sys.stderr,
        )
        return 2
    except OSError as exc:
        print(f"wavehil: error: cannot write the key: {exc}", file=sys.stderr)
        return 2
    key = load_key(path)
    print(f"wrote a new MAVLink signing key to {path} (key id {key_fingerprint(key)}, mode 0600)")
    if args.out is not None and Path(args.out).expanduser() != default_key_path():
        print(f"processes read it with --signing-key {path} or {DEFAULT_ENV}_FILE={path}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``wavehil keygen [--out PATH] [--force]``."""
    p = subparsers.add_parser(
        "keygen",
        help="create a MAVLink signing key",
        description="Write a new random 32-byte MAVLink 2 signing key as 64 hex "
        f"characters (mode 0600). Default: {default_key_path()}.",
    )
    p.add_argument("--out", metavar="PATH", default=None, help=f"key file (default {default_key_path()})")
    p.add_argument("--force", action="store_true", help="replace an existing key file")
    p.set_defaults(func=cmd_keygen)
    return p
