"""What a process needs to sign: the :class:`SigningSetup` and the signing flags that build it."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from wavehil.shared.keys import DEFAULT_ENV, default_key_path, key_fingerprint, load_key
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.signing import LINK_IDS, Signer, Verifier

__all__ = [
    "OFF",
    "STREAM_REORDER_WINDOW",
    "SigningSetup",
    "add_signing_flags",
    "process_signing",
    "signing_from_args",
]

#: Reorder window of the verifiers of wave streams and of control/telemetry endpoints (1 s in 10 µs
#: units): the shim reorders and delays wave samples and one sender's frames reach a subscriber on
#: several keys, so the strict MAVLink rule would turn reordering into loss; exact duplicates
#: (a replay, or the shim's duplication) are still rejected as ``replayed``.
STREAM_REORDER_WINDOW = 100_000


@dataclass(frozen=True)
class SigningSetup:
    """What a process needs for signing: the key (None = signing off) and options."""

    key: bytes | None
    allow_unsigned: bool = False
    reorder_window: int = 0
    _signers: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def signer(self, link_id: int) -> Signer | None:
        """The :class:`Signer` of ``link_id`` (None when signing is off), one per link id and setup:
        the codec and the endpoint of one process sign one stream (link id, sysid, compid), so they
        must share its strictly increasing timestamp (a Signer is thread-safe)."""
        if self.key is None:
            return None
        signer = self._signers.get(link_id)
        if signer is None:
            signer = self._signers.setdefault(link_id, Signer(self.key, link_id))
        return signer

    def verifier(self, reorder_window: int | None = None) -> Verifier | None:
        """A new :class:`Verifier` (None when signing is off); use one per subscription."""
        if self.key is None:
            return None
        window = self.reorder_window if reorder_window is None else reorder_window
        return Verifier(self.key, allow_unsigned=self.allow_unsigned, reorder_window=window)

    def endpoint(self, role: str, system_id: int, component_id: int, verify: bool = True):
        """A :class:`~wavehil.shared.mavcodec.MavEndpoint` that signs as ``role`` (link id :data:`LINK_IDS`)
        and, with ``verify``, checks what it parses with its own verifier."""
        return MavEndpoint(
            system_id, component_id, signer=self.signer(LINK_IDS[role]), verifier=self.verifier() if verify else None
        )

    def wave_codec(self, role: str, channels: int, system_id: int, component_id: int):
        """A :class:`~wavehil.shared.mavcodec.MavlinkWaveCodec` signing as ``role`` and verifying what it decodes."""
        return MavlinkWaveCodec(
            channels, system_id, component_id, signer=self.signer(LINK_IDS[role]), verifier=self.verifier()
        )

    def describe(self) -> str:
        if self.key is None:
            return "MAVLink signing off"
        return (
            f"MAVLink signing on (key {key_fingerprint(self.key)}"
            + (", unsigned frames accepted" if self.allow_unsigned else "")
            + ")"
        )


def add_signing_flags(parser: argparse.ArgumentParser) -> None:
    """``--signing-key FILE``, ``--no-signing``, ``--allow-unsigned`` (signing on by default)."""
    g = parser.add_argument_group("MAVLink signing")
    g.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help=f"signing key file (default: ${DEFAULT_ENV}, ${DEFAULT_ENV}_FILE, "
        f"then {default_key_path()}; create one with `wavehil keygen`)",
    )
    g.add_argument(
        "--no-signing",
        dest="signing",
        action="store_false",
        default=True,
        help="send unsigned frames and accept them (no authentication; trusted networks only)",
    )
    g.add_argument(
        "--allow-unsigned",
        action="store_true",
        default=False,
        help="sign outgoing frames but also accept unsigned ones (migration); badly signed frames are still rejected",
    )


def signing_from_args(args) -> SigningSetup:
    """Build the :class:`SigningSetup` from :func:`add_signing_flags` flags.

    Raises
    ------
    MissingKeyError
        Signing is on and no key was found; print ``str(exc)`` and exit 2.
    SigningKeyError
        The key file is unreadable or empty.
    """
    if not getattr(args, "signing", True):
        return SigningSetup(None)
    key = load_key(getattr(args, "signing_key", None))
    return SigningSetup(
        key, allow_unsigned=bool(getattr(args, "allow_unsigned", False)), reorder_window=STREAM_REORDER_WINDOW
    )


OFF = SigningSetup(None)


def process_signing(args) -> SigningSetup:
    """The setup :func:`wavehil.shared.runtime.serve` resolved into ``args.signing_setup``; signing off
    for objects built without it (unit tests that construct a process directly)."""
    setup = getattr(args, "signing_setup", None)
    return setup if isinstance(setup, SigningSetup) else OFF
