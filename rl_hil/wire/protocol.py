"""Wire protocol between the host HAL and a QUBE-Servo 2 board (or the virtual QUBE): a pure codec.

The layout is specified in ``qube.dbc`` (next to this module, :data:`DBC_PATH`) and read with
cantools; this module turns the four frames into frozen dataclasses and back. It does no I/O, owns
no bus and starts no threads: the HAL, the virtual device and the tests call it on plain bytes.

Classic CAN 2.0A (11-bit ids, at most 8 data bytes; no CAN FD, slcan adapters do not do FD). All
signals are little-endian; the last byte of every frame is its checksum.

============== ====== =========== === ==========================================================
frame          id     direction   DLC signals (bit width)
============== ====== =========== === ==========================================================
COMMAND        0x100  host→device 5   voltage int16 ×1 mV (±12 V), amplifier_enable 1, 7 reserved
                                      (0), counter uint8, checksum
STATE_ENCODERS 0x201  device→host 8   arm_counts int24, pendulum_counts int24 (2048 counts/rev;
                                      the pendulum accumulates turns), sequence uint8, checksum
STATE_STATUS   0x202  device→host 8   timestamp_us uint24 (wraps every 16.78 s), current int12
                                      ×1 mA (±2.047 A), amplifier_on, amplifier_fault,
                                      watchdog_tripped, stall (1 bit each),
                                      last_command_counter uint8, sequence uint8, checksum
HEARTBEAT      0x300  device→host 8   uptime_ms uint32 (wraps), overruns uint8 (saturating),
                                      rx_rejected uint8 (saturating), heartbeat_counter uint8,
                                      checksum
============== ====== =========== === ==========================================================

Timing. The device sends STATE_ENCODERS then STATE_STATUS once per state period (configurable,
default 1 ms = 1 kHz, the physics rate); both frames of a sample carry the same ``sequence`` so the
host pairs them. It sends HEARTBEAT every 100 ms. The host sends COMMAND once per control period
(default 10 ms; the stack also runs at 2 ms and 1 ms). The device watchdog disables the amplifier
when no valid COMMAND arrives for 50 ms (configurable). STATE_STATUS.last_command_counter echoes the
counter of the last COMMAND the device applied, so the host can measure command latency and loss.

Checksum. CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, not reflected) over the arbitration id
as 2 big-endian bytes followed by the payload bytes before the checksum byte: a frame corrupted in
any single bit, or sent under another id, fails it. Bits covered by no signal are reserved and must
be 0.

Speed. cantools packs and unpacks the signals (the DBC is loaded once, at import); this module adds
the type/range checks, the CRC and the dataclasses. Measured on the development host (x86-64,
CPython 3.11, cantools 45.1): encode+decode 14–23 µs per frame (STATE_STATUS, the widest, ~23 µs),
a few percent of a core at the 1 kHz state rate.

Example::

    can_id, payload = encode(Command(voltage_v=1.5, amplifier_enable=True, counter=7))
    message = decode(can_id, payload)   # Command(voltage_v=1.5, amplifier_enable=True, counter=7)
"""

from __future__ import annotations

import enum
import importlib.resources
import math
import operator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import cantools
import numpy as np

from rl_hil.wire.errors import EncodeError, ProtocolError

__all__ = [
    "COMMAND_ID",
    "COUNTS_PER_REV",
    "CURRENT_RESOLUTION_A",
    "DBC_PATH",
    "HEARTBEAT_ID",
    "STATE_ENCODERS_ID",
    "STATE_STATUS_ID",
    "TIMESTAMP_WRAP_US",
    "VOLTAGE_LIMIT_V",
    "VOLTAGE_RESOLUTION_V",
    "Command",
    "CounterCheck",
    "EncoderState",
    "Heartbeat",
    "Message",
    "StatusState",
    "Verdict",
    "crc8_sae_j1850",
    "decode",
    "encode",
    "encoder_angles",
    "encoder_counts",
    "quantize_voltage",
]

COMMAND_ID = 0x100
STATE_ENCODERS_ID = 0x201
STATE_STATUS_ID = 0x202
HEARTBEAT_ID = 0x300

DBC_PATH: Path = Path(__file__).with_name("qube.dbc")

VOLTAGE_LIMIT_V = 12.0
VOLTAGE_RESOLUTION_V = 0.001
CURRENT_RESOLUTION_A = 0.001
COUNTS_PER_REV = 2048
TIMESTAMP_WRAP_US = 1 << 24


# --- messages ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Command:
    """COMMAND (0x100), host → device: what the amplifier should apply."""

    voltage_v: float
    """Motor voltage [V], within ±:data:`VOLTAGE_LIMIT_V`; sent in 1 mV steps (:func:`quantize_voltage`)."""
    amplifier_enable: bool
    """True: drive the motor; False: amplifier off, the voltage is ignored."""
    counter: int
    """Rolling 0..255, +1 per command; the device echoes it in :attr:`StatusState.last_command_counter`."""


@dataclass(frozen=True, slots=True)
class EncoderState:
    """STATE_ENCODERS (0x201), device → host: the encoders of one sample."""

    arm_counts: int
    """Arm (motor) encoder [counts], :data:`COUNTS_PER_REV` per revolution, int24."""
    pendulum_counts: int
    """Pendulum encoder [counts], :data:`COUNTS_PER_REV` per revolution, int24; accumulates turns."""
    sequence: int
    """Sample sequence number 0..255, rolling; the STATE_STATUS of the same sample carries the same."""


@dataclass(frozen=True, slots=True)
class StatusState:
    """STATE_STATUS (0x202), device → host: clock, current and flags of one sample."""

    timestamp_us: int
    """Device clock at the sample [µs], 0..2^24-1; wraps every :data:`TIMESTAMP_WRAP_US`, the host unwraps."""
    current_a: float
    """Motor current [A], ±2.047 in 1 mA steps."""
    amplifier_on: bool
    amplifier_fault: bool
    watchdog_tripped: bool
    """No valid COMMAND for the watchdog timeout (default 50 ms); amplifier forced off."""
    stall: bool
    last_command_counter: int
    """Counter of the last COMMAND the device applied, 0..255."""
    sequence: int
    """Sample sequence number 0..255, equal to that of the STATE_ENCODERS of the same sample."""


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT (0x300), device → host, every 100 ms: device health."""

    uptime_ms: int
    """Device uptime [ms], 0..2^32-1, wraps."""
    overruns: int
    """Device periods that missed their deadline, saturating at 255."""
    rx_rejected: int
    """COMMAND frames the device rejected (checksum, range, reserved bits), saturating at 255."""
    counter: int
    """Rolling heartbeat counter 0..255."""


Message = Command | EncoderState | StatusState | Heartbeat


# --- checksum ------------------------------------------------------------------------------------


def _crc8_table(poly: int) -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_CRC8_TABLE = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850 of ``data``: poly 0x1D, init 0xFF, xorout 0xFF, not reflected (check: 0x4B)."""
    crc = 0xFF
    table = _CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


# --- layout, read from the DBC once --------------------------------------------------------------

_CHECKSUM_SIGNAL = "checksum"
_CANTOOLS_ERRORS = (cantools.database.EncodeError, cantools.database.DecodeError, ValueError, OverflowError)

# Message class → (frame id, [(dataclass field, DBC signal)]) in dataclass field order.
_SIGNAL_NAMES: dict[type, tuple[int, dict[str, str]]] = {
    Command: (COMMAND_ID, {"voltage_v": "voltage", "amplifier_enable": "amplifier_enable", "counter": "counter"}),
    EncoderState: (
        STATE_ENCODERS_ID,
        {"arm_counts": "arm_counts", "pendulum_counts": "pendulum_counts", "sequence": "sequence"},
    ),
    StatusState: (
        STATE_STATUS_ID,
        {
            "timestamp_us": "timestamp_us",
            "current_a": "current",
            "amplifier_on": "amplifier_on",
            "amplifier_fault": "amplifier_fault",
            "watchdog_tripped": "watchdog_tripped",
            "stall": "stall",
            "last_command_counter": "last_command_counter",
            "sequence": "sequence",
        },
    ),
    Heartbeat: (
        HEARTBEAT_ID,
        {
            "uptime_ms": "uptime_ms",
            "overruns": "overruns",
            "rx_rejected": "rx_rejected",
            "counter": "heartbeat_counter",
        },
    ),
}


def _load_database() -> cantools.database.can.Database:
    text = importlib.resources.files(__package__).joinpath(DBC_PATH.name).read_text(encoding="utf-8")
    return cantools.database.load_string(text, database_format="dbc", strict=True)


_DB = _load_database()


@dataclass(frozen=True, slots=True)
class _Field:
    """One dataclass field ↔ one DBC signal: type, range and scaling, read from the DBC."""

    owner: str
    attribute: str
    kind: type  # float (scaled), int or bool
    signal: str
    minimum: float
    maximum: float
    tolerance: float  # cantools' own slack at the range limits: |scale|·1e-6
    narrower_than_raw: bool  # the DBC range excludes some raw values, so decode must check it
    unit: str
    conversion: Any  # the cantools conversion (scale, offset) of the signal

    def describe_range(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"[{self.minimum:g}, {self.maximum:g}]{unit}"

    def _reject(self, value: Any, why: str) -> EncodeError:
        return EncodeError(f"{self.owner}.{self.attribute} = {value!r}: {why}; expected {self.describe_range()}")

    def wire_value(self, value: Any) -> int | float:
        """``value`` as cantools takes it (scaled, bools as 0/1), after type and range checks."""
        if self.kind is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise self._reject(value, f"must be a bool, not {type(value).__name__}")
            return 1 if value else 0
        if isinstance(value, (bool, np.bool_)):
            raise self._reject(value, "must be a number, not bool")
        if self.kind is int:
            try:
                value = operator.index(value)
            except TypeError:
                raise self._reject(value, f"must be an integer, not {type(value).__name__}") from None
            if not self.minimum <= value <= self.maximum:
                raise self._reject(value, "out of range")
            return value
        if not isinstance(value, (int, float, np.integer, np.floating)):
            raise self._reject(value, f"must be a real number, not {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise self._reject(value, "not finite")
        if not self.minimum - self.tolerance <= value <= self.maximum + self.tolerance:
            raise self._reject(value, "out of range")
        return value

    def from_wire(self, frame_name: str, wire_value: int | float) -> Any:
        """The dataclass value of a decoded (scaled) signal; ProtocolError outside the DBC range."""
        if self.narrower_than_raw and not self.minimum - self.tolerance <= wire_value <= self.maximum + self.tolerance:
            raise ProtocolError(f"{frame_name}: {self.signal} = {wire_value!r} outside {self.describe_range()}")
        return bool(wire_value) if self.kind is bool else wire_value


def _make_field(owner: type, attribute: str, kind: type, signal: Any) -> _Field:
    if signal.byte_order != "little_endian":
        raise RuntimeError(f"{signal.name}: the reserved-bit mask assumes little-endian signals")
    conversion = signal.conversion
    raw_lo, raw_hi = (
        (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1)
        if signal.is_signed
        else (0, (1 << signal.length) - 1)
    )
    lo, hi = conversion.raw_to_scaled(raw_lo), conversion.raw_to_scaled(raw_hi)
    if signal.minimum is None or signal.maximum is None or signal.minimum < lo or signal.maximum > hi:
        raise RuntimeError(f"{signal.name}: the DBC range must be declared and fit in {signal.length} bits")
    return _Field(
        owner=owner.__name__,
        attribute=attribute,
        kind=kind,
        signal=signal.name,
        minimum=signal.minimum,
        maximum=signal.maximum,
        tolerance=abs(conversion.scale) * 1e-6 if kind is float else 0.0,
        narrower_than_raw=(signal.minimum, signal.maximum) != (lo, hi),
        unit=signal.unit or "",
        conversion=conversion,
    )


@dataclass(frozen=True, slots=True)
class _Frame:
    frame_id: int
    name: str
    cls: type
    length: int
    id_prefix: bytes  # the arbitration id as it enters the CRC
    fields: tuple[_Field, ...]
    reserved_mask: int  # payload bits (as a little-endian integer) covered by no signal
    cantools_message: Any


def _make_frame(cls: type, frame_id: int, names: dict[str, str]) -> _Frame:
    message = _DB.get_message_by_frame_id(frame_id)
    kinds = {f.name: {"float": float, "bool": bool, "int": int}[f.type] for f in fields(cls)}
    if list(kinds) != list(names):
        raise RuntimeError(f"{cls.__name__}: field table does not match the dataclass")
    checksum = message.get_signal_by_name(_CHECKSUM_SIGNAL)
    if (checksum.start, checksum.length) != (8 * (message.length - 1), 8):
        raise RuntimeError(f"{message.name}: the checksum must be the whole last byte")
    declared = {s.name for s in message.signals} - {_CHECKSUM_SIGNAL}
    if declared != set(names.values()):
        raise RuntimeError(f"{message.name}: DBC signals {sorted(declared)} do not match {cls.__name__}")
    frame_fields = tuple(
        _make_field(cls, attribute, kinds[attribute], message.get_signal_by_name(signal))
        for attribute, signal in names.items()
    )
    used = 0
    for signal in message.signals:
        used |= ((1 << signal.length) - 1) << signal.start
    return _Frame(
        frame_id=frame_id,
        name=message.name,
        cls=cls,
        length=message.length,
        id_prefix=frame_id.to_bytes(2, "big"),
        fields=frame_fields,
        reserved_mask=((1 << (8 * message.length)) - 1) & ~used,
        cantools_message=message,
    )


_FRAMES_BY_TYPE: dict[type, _Frame] = {cls: _make_frame(cls, fid, names) for cls, (fid, names) in _SIGNAL_NAMES.items()}
_FRAMES_BY_ID: dict[int, _Frame] = {frame.frame_id: frame for frame in _FRAMES_BY_TYPE.values()}
_VOLTAGE_FIELD = _FRAMES_BY_TYPE[Command].fields[0]


# --- codec ---------------------------------------------------------------------------------------


def _frame_of(message: Any) -> _Frame:
    frame = _FRAMES_BY_TYPE.get(type(message))
    if frame is None:
        raise EncodeError(
            f"cannot encode {type(message).__name__}: not one of Command, EncoderState, StatusState, Heartbeat"
        )
    return frame


def encode(message: Message) -> tuple[int, bytes]:
    """Encode ``message`` as ``(arbitration_id, payload)``, checksum filled in.

    Raises :class:`EncodeError`, naming the field and its range, for a value out of range, not
    finite or of the wrong type (bools for flags, integers for counts and counters, real numbers
    for voltage and current).
    """
    frame = _frame_of(message)
    signals: dict[str, int | float] = {f.signal: f.wire_value(getattr(message, f.attribute)) for f in frame.fields}
    signals[_CHECKSUM_SIGNAL] = 0
    try:
        payload = frame.cantools_message.encode(signals, scaling=True, strict=True)
    except _CANTOOLS_ERRORS as error:  # our checks come first; this is cantools' own strict range check
        raise EncodeError(f"{frame.cls.__name__}: {error}") from error
    body = payload[:-1]
    return frame.frame_id, body + bytes((crc8_sae_j1850(frame.id_prefix + body),))


def _checked_frame(arbitration_id: int, data: bytes) -> _Frame:
    frame = _FRAMES_BY_ID.get(arbitration_id)
    if frame is None:
        raise ProtocolError(f"unknown arbitration id {arbitration_id:#x}")
    if len(data) != frame.length:
        raise ProtocolError(f"{frame.name} ({arbitration_id:#x}): {len(data)} data bytes, expected {frame.length}")
    if crc8_sae_j1850(frame.id_prefix + data[:-1]) != data[-1]:
        raise ProtocolError(f"{frame.name} ({arbitration_id:#x}): checksum mismatch in {data.hex()}")
    if int.from_bytes(data, "little") & frame.reserved_mask:
        raise ProtocolError(f"{frame.name} ({arbitration_id:#x}): reserved bits set in {data.hex()}")
    return frame


def decode(arbitration_id: int, data: bytes) -> Message:
    """Decode one frame into its message.

    Raises :class:`ProtocolError` for an unknown id, a wrong data length, a checksum mismatch (any
    corrupted bit, or a payload sent under another id), reserved bits set, or a value outside the
    range the DBC declares.
    """
    data = bytes(data)
    frame = _checked_frame(arbitration_id, data)
    try:
        signals = frame.cantools_message.decode(data, decode_choices=False, scaling=True)
    except _CANTOOLS_ERRORS as error:
        raise ProtocolError(f"{frame.name} ({arbitration_id:#x}): {error}") from error
    return frame.cls(*(field.from_wire(frame.name, signals[field.signal]) for field in frame.fields))


def quantize_voltage(v: float) -> float:
    """The voltage [V] the device applies when commanded ``v``: rounded to the wire's 1 mV step.

    Raises :class:`EncodeError` if ``v`` cannot be sent (beyond ±12 V or not finite).
    """
    field = _VOLTAGE_FIELD
    return field.conversion.raw_to_scaled(field.conversion.numeric_scaled_to_raw(field.wire_value(v)))


# --- what the counts mean ------------------------------------------------------------------------


def encoder_counts(theta_rad: Any, alpha_rad: Any, counts_per_rev: int = COUNTS_PER_REV) -> tuple[Any, Any]:
    """The encoders' readings [counts, whole-valued floats] of the arm angle θ and the pendulum
    angle α [rad] (numbers or arrays of one shape): floor(θ / q) and floor((α − π) / q), q = 2π / N.

    The arm counts from θ = 0, the pendulum from hanging (α = π, its position at power-up), both
    continuous over turns (no wrap); a growing angle counts up. The board, the HAL
    (:func:`encoder_angles`) and the env's encoder observation read counts this one way."""
    q = 2.0 * math.pi / counts_per_rev
    arm, pendulum = theta_rad / q, (alpha_rad - math.pi) / q
    if isinstance(arm, float):
        # the board's path, at 1 kHz: math.floor is 40x faster than numpy's on scalars, and the same
        return float(math.floor(arm)), float(math.floor(pendulum))
    return np.floor(arm), np.floor(pendulum)


def encoder_angles(arm_counts: Any, pendulum_counts: Any, counts_per_rev: int = COUNTS_PER_REV) -> tuple[Any, Any]:
    """(θ, α) [rad] of encoder readings (numbers or arrays): c·q and π + c·q, q = 2π / N — the angles
    :func:`encoder_counts` reads, to the counts' resolution (the start of each count's interval).
    Plain arithmetic: no numpy temporaries on the HAL's per-sample path."""
    q = 2.0 * math.pi / counts_per_rev
    return arm_counts * q, math.pi + pendulum_counts * q


# --- rolling counters ----------------------------------------------------------------------------


class Verdict(enum.Enum):
    """How a received rolling 8-bit counter relates to the last one accepted."""

    FIRST = "first"
    """Nothing received since construction or :meth:`CounterCheck.reset`."""
    NEXT = "next"
    """Exactly one after the last."""
    GAP = "gap"
    """Newer, but some counters in between are missing."""
    REPEATED = "repeated"
    """Equal to the last: a duplicate."""
    STALE = "stale"
    """Older than the last: a reordered or late frame."""


class CounterCheck:
    """Receiver side of a rolling 8-bit counter (the command counter, the sample sequence).

    A counter is newer than the last accepted one when ``(counter - last) mod 256`` is in 1..127
    (1: NEXT, more: GAP), a repeat when it is 0, and stale when it is in 128..255. Only FIRST, NEXT
    and GAP advance :attr:`last`; REPEATED and STALE frames should be dropped by the caller.
    """

    MODULUS = 256

    def __init__(self) -> None:
        self.last: int | None = None
        self.counts: dict[Verdict, int] = dict.fromkeys(Verdict, 0)
        self.missing = 0
        """Total counters skipped by GAPs."""

    def check(self, counter: int) -> Verdict:
        if isinstance(counter, bool) or not 0 <= operator.index(counter) < self.MODULUS:
            raise ValueError(f"counter must be an integer in 0..{self.MODULUS - 1}, got {counter!r}")
        counter = operator.index(counter)
        if self.last is None:
            verdict = Verdict.FIRST
        else:
            delta = (counter - self.last) % self.MODULUS
            if delta == 0:
                verdict = Verdict.REPEATED
            elif delta >= self.MODULUS // 2:
                verdict = Verdict.STALE
            elif delta == 1:
                verdict = Verdict.NEXT
            else:
                verdict = Verdict.GAP
                self.missing += delta - 1
        if verdict in (Verdict.FIRST, Verdict.NEXT, Verdict.GAP):
            self.last = counter
        self.counts[verdict] += 1
        return verdict

    def reset(self) -> None:
        """Forget the last counter and the statistics (e.g. after the device restarts)."""
        self.last = None
        self.counts = dict.fromkeys(Verdict, 0)
        self.missing = 0
