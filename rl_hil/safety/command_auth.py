"""Proof that a voltage command comes from the armed policy (docs/ros2.md, "Only the armed policy
moves the motor"). Pure: no ROS, no clock but the one the signer is handed.

DDS tells a subscriber nothing it could trust about a message's sender: rclpy's ``MessageInfo``
in Jazzy carries source and receive timestamps and sequence numbers, no publisher GID, and any
process on the domain may publish on ``voltage_command``. So the sender proves itself in the
message: an HMAC-SHA256 (RFC 2104) over what the plant acts on, keyed with a per-run secret that
``rl-hil bringup`` writes to a file only the user can read (mode 0600) and hands to the policy and
plant nodes. A node that reads the topic sees tags but not the key: it can neither forge a
command nor change one it saw.

The signed fields (:func:`signed_bytes`): the answered sample's stamp [ns of device time], the
voltage [V, IEEE-754 double, exact], a sequence number, and flags (:data:`FLAG_CUTOFF`: the policy
is latched and this 0 V says so). The sequence number strictly increases over the run, across
node restarts on one host: it is ``max(previous + 1, time.monotonic_ns())`` at signing, so the
verifier takes each sequence number once and a replayed command (an old one, or a copy of the
newest) is refused whatever its stamp.

Wire form, in ``voltage_command``'s ``header.frame_id`` (:func:`encode_tag`)::

    rlhil1:<sequence, decimal>:<flags, decimal>:<first 16 bytes of the HMAC, 32 hex digits>

128 bits of tag: a forger's chance per attempt is 2⁻¹²⁸.
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from hashlib import sha256
from pathlib import Path
from typing import NamedTuple

from rl_hil.config.checks import ConfigError

TAG_PREFIX = "rlhil1"
"""Version of the wire form; a tag with another prefix is refused."""
KEY_BYTES = 32
"""Length of a command key [bytes] (256 bits, as HMAC-SHA256's block-size guidance allows)."""
TAG_BYTES = 16
"""Bytes of the HMAC carried in a command (truncated as RFC 2104 section 5 allows)."""
FLAG_CUTOFF = 1
"""The sender is latched on a cutoff: the plant latches too (0 V until the supervisor re-arms)."""
KNOWN_FLAGS = FLAG_CUTOFF
MAX_TAG_CHARS = 128
"""A longer ``frame_id`` is refused before it is parsed (bounded work per message)."""


class CommandTag(NamedTuple):
    """The authentication part of one command."""

    sequence: int
    flags: int
    mac: bytes


def signed_bytes(stamp_ns: int, volts: float, sequence: int, flags: int) -> bytes:
    """The bytes the HMAC covers: stamp (int64), volts (float64), sequence (uint64), flags (uint32),
    big-endian. The voltage is signed exactly as it is sent (a double in ``effort``)."""
    return struct.pack(">qdQI", stamp_ns, volts, sequence, flags)


def encode_tag(tag: CommandTag) -> str:
    return f"{TAG_PREFIX}:{tag.sequence}:{tag.flags}:{tag.mac.hex()}"


def parse_tag(text: object) -> CommandTag | None:
    """The tag in ``text`` (a ``frame_id``), or None when it is not one (never raises)."""
    if not isinstance(text, str) or len(text) > MAX_TAG_CHARS:
        return None
    parts = text.split(":")
    if len(parts) != 4 or parts[0] != TAG_PREFIX:
        return None
    sequence, flags, mac = parts[1:]
    # ASCII digits only: str.isdigit() is also true of "²" and other digits int() refuses.
    if not (_is_decimal(sequence) and _is_decimal(flags) and len(mac) == 2 * TAG_BYTES):
        return None
    if len(sequence) > 20 or len(flags) > 10:
        return None
    try:
        raw = bytes.fromhex(mac)
    except ValueError:
        return None
    value, flag_bits = int(sequence), int(flags)
    if value >= 2**64 or flag_bits & ~KNOWN_FLAGS:
        return None
    return CommandTag(value, flag_bits, raw)


def _is_decimal(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _mac(key: bytes, stamp_ns: int, volts: float, sequence: int, flags: int) -> bytes:
    return hmac.new(key, signed_bytes(stamp_ns, volts, sequence, flags), sha256).digest()[:TAG_BYTES]


def unsigned_tag(flags: int = 0) -> str:
    """The tag of a sender without a key: sequence 0, an all-zero MAC. It proves nothing; a plant
    without a key reads its flags (a cutoff can only take the motor to 0 V), one with a key
    refuses it (``bad_tag``)."""
    return encode_tag(CommandTag(0, int(flags), bytes(TAG_BYTES)))


# -- the key file -------------------------------------------------------------------------------


def write_key_file(path: Path) -> bytes:
    """Make a new random key and write it (hex) to ``path``, created 0600 (never overwritten).
    Returns the key."""
    key = secrets.token_bytes(KEY_BYTES)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(key.hex() + "\n")
    return key


def read_key_file(path: Path) -> bytes:
    """The key in ``path``. Refuses (ConfigError, naming the file) a missing file, a link, one of
    another user, one that group or others may read or write (as ssh refuses such a private key),
    and one that is not a key."""
    try:
        # One open, then fstat and read of that file: no window between the check and the read.
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
        with os.fdopen(fd) as file:
            info = os.fstat(file.fileno())
            text = file.read(4096)
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"command key file {str(path)!r}: {getattr(error, 'strerror', None) or error}") from None
    mode = info.st_mode
    if info.st_uid != os.geteuid():
        raise ConfigError(f"command key file {str(path)!r} belongs to another user (uid {info.st_uid})")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(
            f"command key file {str(path)!r} is accessible by others (mode {stat.S_IMODE(mode):04o}): "
            "it must be readable by its owner only (chmod 600)"
        )
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(f"command key file {str(path)!r} does not hold a {KEY_BYTES}-byte key in hex")
    return key


# -- sender and receiver ------------------------------------------------------------------------


class CommandSigner:
    """Signs the policy's commands. ``clock_ns`` (default ``time.monotonic_ns``) seeds the sequence."""

    def __init__(self, key: bytes, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if len(key) != KEY_BYTES:
            raise ConfigError(f"a command key has {KEY_BYTES} bytes, got {len(key)}")
        self._key = bytes(key)
        self._clock_ns = clock_ns
        self._sequence = 0

    def sign(self, stamp_ns: int, volts: float, flags: int = 0) -> str:
        """The tag (``frame_id`` text) of a command answering ``stamp_ns`` with ``volts``."""
        self._sequence = max(self._sequence + 1, int(self._clock_ns()))
        mac = _mac(self._key, int(stamp_ns), float(volts), self._sequence, int(flags))
        return encode_tag(CommandTag(self._sequence, int(flags), mac))


VERIFY_OUTCOMES = ("authentic", "no_tag", "bad_tag", "replayed")
"""``no_tag``: the message carries no tag of ours; ``bad_tag``: the HMAC does not match (forged or
altered); ``replayed``: authentic but its sequence number was taken already."""


@dataclass
class CommandVerifier:
    """Checks commands against the key; counts every outcome (``counts``)."""

    key: bytes
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(VERIFY_OUTCOMES, 0))
    _last_sequence: int = -1

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise ConfigError(f"a command key has {KEY_BYTES} bytes, got {len(self.key)}")

    def verify(self, stamp_ns: int, volts: float, text: object) -> tuple[str, int]:
        """(outcome, flags) of a command; flags are 0 unless the outcome is ``authentic``.

        ``stamp_ns`` and ``volts`` must already be an int and a float (the node's decoding); a
        non-finite voltage verifies like any other (the gate refuses it afterwards). Only an
        authentic tag takes its sequence number: a forged copy of the next one cannot block it."""
        tag = parse_tag(text)
        if tag is None:
            return self._count("no_tag"), 0
        expected = _mac(self.key, stamp_ns, volts, tag.sequence, tag.flags)
        if not hmac.compare_digest(expected, tag.mac):
            return self._count("bad_tag"), 0
        if tag.sequence <= self._last_sequence:
            return self._count("replayed"), 0
        self._last_sequence = tag.sequence
        return self._count("authentic"), tag.flags

    def _count(self, outcome: str) -> str:
        self.counts[outcome] += 1
        return outcome


__all__ = [
    "FLAG_CUTOFF",
    "CommandSigner",
    "CommandTag",
    "CommandVerifier",
    "VERIFY_OUTCOMES",
    "encode_tag",
    "parse_tag",
    "read_key_file",
    "signed_bytes",
    "unsigned_tag",
    "write_key_file",
]
