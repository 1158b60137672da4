"""The slcan (Lawicel) serial-line CAN protocol: a pure codec, shared by the host HAL and the emulated adapter.

Without a CAN kernel driver (no ``vcan`` here), the host and the virtual QUBE talk the way a host talks
to a USB-CAN adapter: python-can's ``slcan`` interface opens a serial port, and the other end plays the
adapter's firmware. :class:`rl_hil.board.slcan_pty.SlcanPtyAdapter` is that other end, on a pseudo-terminal::

    adapter = SlcanPtyAdapter()                        # device side, pty master
    bus = can.Bus(interface="slcan", channel=adapter.port_path, bitrate=1_000_000, sleep_after_open=0)

Wire format (Lawicel CANUSB / CAN232 manual; python-can ``can/interfaces/slcan.py``), one ASCII line per
frame or command, ended by ``\\r`` (``\\n`` accepted too), hex digits upper case on output:

=====================  ==========================================  ==============================
line                   meaning                                     adapter reply
=====================  ==========================================  ==============================
``tIIILDD..``          standard data frame: 3 hex id, dlc 0-8,     nothing (``z\\r`` if
                       ``2*dlc`` hex data                           ``ack_transmit``)
``TIIIIIIIILDD..``     extended data frame: 8 hex id (29 bit)      nothing (``Z\\r`` if asked)
``rIIIL`` ``RIIIIIIIIL``  remote (RTR) frames, dlc and no data        as above
``O`` / ``L``          open channel / open listen-only             ``\\r``; ``\\a`` if already open
``C``                  close channel                               ``\\r``; ``\\a`` if closed
``S0``..``S8``         bitrate 10k,20k,50k,100k,125k,250k,500k,     ``\\r`` when closed, else ``\\a``
                       800k,1M bit/s
``sxxyy``              SJA1000 BTR0/BTR1 bit timing                ``\\r`` when closed, else ``\\a``
``V`` / ``v``          hardware+software / software version        ``V1013\\r`` / ``v1013\\r``
``N``                  serial number                               ``NQUBE\\r``
``F``                  status flags (open only)                    ``F00\\r`` (no errors)
``Z0`` / ``Z1``        timestamps off / on (closed only)           ``\\r``
``Mxxxxxxxx``          acceptance code / mask (closed only)        ``\\r``; stored, not applied
``mxxxxxxxx``
``Y2``, ``Y5``         CAN FD data bitrate (python-can, CANable)   ``\\a``: CAN FD is not emulated
anything else          malformed: counted, skipped                 ``\\a``
=====================  ==========================================  ==============================

With timestamps on (``Z1``), frames to the host carry 4 more hex digits, milliseconds modulo 60000.
Lawicel defines no ``E`` command; it is treated as malformed. Empty lines (python-can writes one when
no CAN FD data bitrate is set, and ``\\r\\n`` makes one) are ignored without a reply.

Not modelled: bus errors, arbitration, acceptance filtering, the ``X``/``W``/``U``/``Q``/``P``/``A``
commands, CAN FD frames (``d``/``D``/``b``/``B``, counted as malformed).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

STANDARD_ID_MAX = 0x7FF
EXTENDED_ID_MAX = 0x1FFF_FFFF
MAX_DLC = 8
TIMESTAMP_PERIOD_MS = 60_000
"""Lawicel timestamps count milliseconds and wrap at 60000 (0xEA60)."""

OK = b"\r"
ERROR = b"\a"

BITRATES_BPS = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 800_000,
    "S8": 1_000_000,
}
"""Lawicel bitrate commands. python-can maps 750 kbit/s to ``S7``; the Lawicel manual says 800 kbit/s."""

# Longest valid line: "T" + 8 id + 1 dlc + 16 data + 4 timestamp = 30 characters.
MAX_LINE = 64
_LINE_END = re.compile(rb"[\r\n]")
_FRAME = {
    ord("t"): (re.compile(rb"t([0-9A-Fa-f]{3})([0-8])([0-9A-Fa-f]*)"), False, False),
    ord("T"): (re.compile(rb"T([0-9A-Fa-f]{8})([0-8])([0-9A-Fa-f]*)"), True, False),
    ord("r"): (re.compile(rb"r([0-9A-Fa-f]{3})([0-8])([0-9A-Fa-f]*)"), False, True),
    ord("R"): (re.compile(rb"R([0-9A-Fa-f]{8})([0-8])([0-9A-Fa-f]*)"), True, True),
}
_COMMAND = re.compile(rb"[OLCVvNF]|S[0-8]|s[0-9A-Fa-f]{4}|Z[01]|[Mm][0-9A-Fa-f]{8}|Y[0-9]")


@dataclass(frozen=True, slots=True)
class Frame:
    """One classic CAN frame. ``dlc`` defaults to ``len(data)``; a remote frame has a dlc and no data.

    ``timestamp_ms`` is the adapter's timestamp (``Z1`` mode) when the line carried one, else None.
    Invalid ids, lengths or dlc raise ``ValueError``.
    """

    arbitration_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int | None = None
    timestamp_ms: int | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        id_max = EXTENDED_ID_MAX if self.extended else STANDARD_ID_MAX
        if not 0 <= self.arbitration_id <= id_max:
            kind = "extended" if self.extended else "standard"
            raise ValueError(f"{kind} CAN id must be in 0..{id_max:#x}, got {self.arbitration_id:#x}")
        if len(self.data) > MAX_DLC:
            raise ValueError(f"classic CAN carries at most {MAX_DLC} data bytes, got {len(self.data)}")
        if self.remote and self.data:
            raise ValueError("a remote frame carries no data; give its length as dlc")
        if self.dlc is None:
            object.__setattr__(self, "dlc", len(self.data))
        elif not 0 <= self.dlc <= MAX_DLC or (not self.remote and self.dlc != len(self.data)):
            raise ValueError(f"dlc {self.dlc} does not fit {len(self.data)} data bytes (remote={self.remote})")


@dataclass(frozen=True, slots=True)
class AdapterCommand:
    """A command line the host sent to the adapter, without its terminator, e.g. ``"O"`` or ``"S8"``."""

    text: str


Event = Frame | AdapterCommand


def encode(frame: Frame, timestamp_ms: int | None = None) -> bytes:
    """The slcan line for ``frame``, terminator included; ``timestamp_ms`` appends a ``Z1`` timestamp."""
    letter = ("R" if frame.extended else "r") if frame.remote else ("T" if frame.extended else "t")
    id_width = 8 if frame.extended else 3
    line = f"{letter}{frame.arbitration_id:0{id_width}X}{frame.dlc}{frame.data.hex().upper()}"
    if timestamp_ms is not None:
        line += f"{timestamp_ms % TIMESTAMP_PERIOD_MS:04X}"
    return line.encode("ascii") + OK


def encode_frame(arbitration_id: int, data: bytes, extended: bool = False) -> bytes:
    """The slcan line of a data frame: ``tIIILDD..\\r`` (standard) or ``TIIIIIIIILDD..\\r`` (extended).

    Raises ``ValueError`` for an id outside 11 / 29 bits or more than 8 data bytes.
    """
    return encode(Frame(arbitration_id, bytes(data), extended))


def parse_line(line: bytes) -> Event | None:
    """The event of one complete line (without its terminator), or None if it is malformed."""
    spec = _FRAME.get(line[0])
    if spec is not None:
        pattern, extended, remote = spec
        match = pattern.fullmatch(line)
        if match is None:
            return None
        dlc = int(match[2])
        payload = match[3]
        n_data_hex = 0 if remote else 2 * dlc
        if len(payload) not in (n_data_hex, n_data_hex + 4):
            return None
        timestamp = int(payload[n_data_hex:], 16) if len(payload) > n_data_hex else None
        arbitration_id = int(match[1], 16)
        if arbitration_id > (EXTENDED_ID_MAX if extended else STANDARD_ID_MAX):
            return None
        data = bytes.fromhex(payload[:n_data_hex].decode("ascii"))
        return Frame(arbitration_id, data, extended, remote, dlc, timestamp)
    if _COMMAND.fullmatch(line):
        return AdapterCommand(line.decode("ascii"))
    return None


class SlcanParser:
    """Incremental slcan parser: bytes in any chunking, complete events out, in order.

    Lines end at ``\\r`` or ``\\n``. A malformed line (unknown letter, bad hex, wrong length, id out of
    range, or longer than any valid line) adds one to ``malformed`` and is skipped; ``feed`` never
    raises. Empty lines are ignored.
    """

    def __init__(self) -> None:
        self._partial = bytearray()
        self._overlong = False
        self.malformed = 0

    def feed(self, chunk: bytes) -> list[Event]:
        events: list[Event] = []
        start = 0
        for end_match in _LINE_END.finditer(chunk):
            end = end_match.start()
            if self._partial:
                self._partial += chunk[start:end]
                line = bytes(self._partial)
                self._partial.clear()
            else:
                line = chunk[start:end]
            start = end + 1
            if self._overlong:
                self._overlong = False
                continue
            if not line:
                continue
            event = parse_line(line) if len(line) <= MAX_LINE else None
            if event is None:
                self.malformed += 1
            else:
                events.append(event)
        if not self._overlong:
            self._partial += chunk[start:]
            if len(self._partial) > MAX_LINE:
                # Garbage without terminators must not grow the buffer: count it once, drop to the next end.
                self.malformed += 1
                self._overlong = True
                self._partial.clear()
        return events
