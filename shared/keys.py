"""MAVLink 2 signing keys: read, made, named.

A key is 32 bytes. A key file or the ``WAVEHIL_SIGNING_KEY`` environment
variable holds either 64 hexadecimal characters (the key itself, what
``wavehil keygen`` writes) or a passphrase, hashed with SHA-256 as MAVProxy's
``signing setup PASSPHRASE`` does, so a passphrase shared with
MAVProxy/ArduPilot gives the same key. See :func:`load_key`; the signer and
verifier that use a key are in :mod:`wavehil.shared.signing`.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
from pathlib import Path

__all__ = [
    "DEFAULT_ENV",
    "KEY_LEN",
    "MissingKeyError",
    "SigningKeyError",
    "create_key",
    "default_key_path",
    "generate_key",
    "key_fingerprint",
    "key_from_text",
    "load_key",
    "missing_key_message",
    "passphrase_key",
]

#: Length of a MAVLink 2 signing key in bytes.
KEY_LEN = 32
#: Environment variable holding the key (64 hex characters or a passphrase);
#: ``<DEFAULT_ENV>_FILE`` may name a key file instead.
DEFAULT_ENV = "WAVEHIL_SIGNING_KEY"

_HEX64 = re.compile(r"[0-9a-fA-F]{64}")
_sha256 = hashlib.sha256


class SigningKeyError(ValueError):
    """A signing key could not be read or is not valid."""


class MissingKeyError(SigningKeyError):
    """Signing is on but no key was found; ``str(exc)`` is :func:`missing_key_message`."""


def default_key_path() -> Path:
    """``$XDG_CONFIG_HOME/wavehil/signing.key`` (``~/.config/wavehil/signing.key``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "wavehil" / "signing.key"


def passphrase_key(passphrase: str) -> bytes:
    """SHA-256 of the UTF-8 passphrase (MAVProxy's ``signing setup PASSPHRASE``)."""
    return _sha256(passphrase.encode("utf-8")).digest()


def key_from_text(text: str) -> bytes:
    """Key from text: 64 hex characters are the key itself, anything else is a passphrase.

    Leading and trailing whitespace (a newline at the end of a file) is
    ignored.

    Raises
    ------
    SigningKeyError
        For empty text.
    """
    s = text.strip()
    if not s:
        raise SigningKeyError("empty signing key (expected 64 hex characters or a passphrase)")
    if _HEX64.fullmatch(s):
        return bytes.fromhex(s)
    return passphrase_key(s)


def key_fingerprint(key: bytes) -> str:
    """Short public identifier of a key (first 8 hex digits of SHA-256(key)), safe to log."""
    return _sha256(b"wavehil-key-id" + bytes(key)).hexdigest()[:8]


def _read_key_file(path: Path) -> bytes:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key {str(path)!r}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"signing key file {str(path)!r} is not text (expected 64 hex characters or a passphrase)"
        ) from None
    try:
        return key_from_text(text)
    except SigningKeyError as exc:
        raise SigningKeyError(f"{path}: {exc}") from None


def load_key(path: str | os.PathLike | None = None, env: str | None = DEFAULT_ENV) -> bytes:
    """Find and read the signing key.

    Lookup order: ``path`` if given (it must exist); else the environment
    variable ``env`` (64 hex characters or a passphrase); else the file named
    by ``<env>_FILE``; else :func:`default_key_path`.

    Returns
    -------
    bytes
        The 32-byte key.

    Raises
    ------
    MissingKeyError
        If no key is found (the message says how to create one).
    SigningKeyError
        If a key is found but unreadable or empty.
    """
    if path is not None:
        p = Path(os.fspath(path)).expanduser()
        try:
            return _read_key_file(p)
        except FileNotFoundError:
            raise MissingKeyError(missing_key_message(p, env)) from None
    if env:
        value = os.environ.get(env)
        if value is not None and value.strip():
            try:
                return key_from_text(value)
            except SigningKeyError as exc:
                raise SigningKeyError(f"${env}: {exc}") from None
        file_value = os.environ.get(f"{env}_FILE")
        if file_value:
            p = Path(file_value).expanduser()
            try:
                return _read_key_file(p)
            except FileNotFoundError:
                raise MissingKeyError(missing_key_message(p, env)) from None
    p = default_key_path()
    try:
        return _read_key_file(p)
    except FileNotFoundError:
        raise MissingKeyError(missing_key_message(None, env)) from None


def missing_key_message(path: str | os.PathLike | None = None, env: str | None = DEFAULT_ENV) -> str:
    """First-run text for a process that signs but found no key."""
    where = Path(os.fspath(path)) if path is not None else default_key_path()
    looked = f"{where}" + (f", ${env} or ${env}_FILE" if env and path is None else "")
    return (
        f"MAVLink signing is on but no signing key was found (looked for {looked}).\n"
        f"  Create one (once per machine/user):   wavehil keygen" + ("" if path is None else f" --out {where}") + "\n"
        f"  or set {env or 'WAVEHIL_SIGNING_KEY'} to 64 hex characters or a passphrase shared by all processes,\n"
        f"  or pass --signing-key FILE; every process of one system needs the same key.\n"
        f"  To run without authentication (trusted loopback only): --no-signing."
    )


def generate_key() -> bytes:
    """A new random 32-byte key (``secrets.token_bytes``)."""
    return secrets.token_bytes(KEY_LEN)


def create_key(path: str | os.PathLike | None = None, overwrite: bool = False) -> Path:
    """Write a new random key as 64 hex characters to ``path`` (mode 0600).

    Parameters
    ----------
    path : path-like, optional
        Default :func:`default_key_path`. Missing directories are created
        (mode 0700).
    overwrite : bool
        Replace an existing file (every process must then get the new key).

    Returns
    -------
    pathlib.Path
        Where the key was written.

    Raises
    ------
    FileExistsError
        If the file exists and ``overwrite`` is False.
    """
    p = Path(os.fspath(path)).expanduser() if path is not None else default_key_path()
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, mode=0o700, exist_ok=True)
    data = (generate_key().hex() + "\n").encode("ascii")
    if overwrite:
        tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    else:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)
    return p
