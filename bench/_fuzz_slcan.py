"""``bench/fuzz_decoders.py``'s first part: slcan lines into the HAL over a pseudo-terminal, every
line the host takes attributed to what the HAL counted for it (see that module's docstring)."""

from __future__ import annotations

import math
import os
import random
import re
import select
import string
import sys
import time
import tty
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install


from bench._harness import record_crash
from rl_hil.hal.device import create_device
from rl_hil.hal.errors import DeviceFaultError, DeviceTimeoutError
from rl_hil.hal.slcan_host import MAX_PENDING_BYTES, SLCAN_BUS_KWARGS
from rl_hil.wire import protocol
from rl_hil.wire.protocol import EncoderState, Heartbeat, StatusState
from rl_hil.wire.slcan import encode_frame

# -- slcan lines into the HAL -------------------------------------------------------------------

# Lawicel replies (the host's own grammar lives in rl_hil.hal.slcan_host; this one is written
# from the manual, so an unknown line the host let through uncounted shows up as "uncounted").
_REPLY = re.compile(r"(?:[zZ]|[Vv][0-9A-Fa-f]{4}|N[0-9A-Za-z]{4}|F[0-9A-Fa-f]{2})?[\r\a]")

_REJECT_REASONS = (
    ("malformed line", "malformed slcan line"),
    ("without a line terminator", "run without terminator"),
    ("codec can't decode", "not UTF-8"),
    ("error, remote or extended", "error/remote/extended frame"),
    ("unknown arbitration id", "unknown id"),
    ("data bytes, expected", "wrong length"),
    ("checksum mismatch", "checksum"),
    ("reserved bits", "reserved bits set"),
    ("outside", "value out of range"),
    ("unexpected COMMAND", "COMMAND from the device side"),
)


def _reject_reason(last_error: str) -> str:
    for needle, reason in _REJECT_REASONS:
        if needle in last_error:
            return reason
    return f"other: {last_error[:60]}"


class _LineTracker:
    """Wraps the bus's line reader (``ChunkedSlcanBus._pop_line``) to attribute to each line what
    the HAL counted for it: when the reader is called again, the previous line is fully handled."""

    OVERLONG = "<run without terminator>"
    UNDECODABLE = "<not UTF-8>"

    def __init__(self, bus: Any, counters: Any) -> None:
        self.bus, self.counters = bus, counters
        self._pop = bus._pop_line
        bus._pop_line = self.pop
        self.removed_bytes = 0
        self.lines = 0
        self.kind = ""
        self.outcomes: Counter[str] = Counter()
        self.by_kind: Counter[tuple[str, str]] = Counter()
        self._current: str | None = None
        self._snapshot = (counters.rejected, counters.frames_received)

    def pop(self) -> str | None:
        self.settle()
        before = len(self.bus._buffer)
        try:
            line = self._pop()
        except UnicodeDecodeError:
            self._current = self.UNDECODABLE
            raise
        except ValueError:
            self._current = self.OVERLONG
            raise
        finally:
            self.removed_bytes += before - len(self.bus._buffer)
        if line is not None:
            self._current = line
        return line

    def settle(self) -> None:
        c = self.counters
        now = (c.rejected, c.frames_received)
        rejected, decoded = now[0] - self._snapshot[0], now[1] - self._snapshot[1]
        self._snapshot = now
        line, self._current = self._current, None
        if line is None:
            if rejected or decoded:
                self._count("attribution error")
            return
        self.lines += 1
        if (rejected, decoded) == (1, 0):
            outcome = f"rejected on the bus: {_reject_reason(c.last_error)}"
        elif (rejected, decoded) == (1, 1):
            outcome = f"rejected by the codec: {_reject_reason(c.last_error)}"
        elif (rejected, decoded) == (0, 1):
            outcome = "frame decoded"
        elif (rejected, decoded) == (0, 0):
            outcome = "adapter reply" if _REPLY.fullmatch(line) else "uncounted"
        else:
            outcome = "attribution error"
        self._count(outcome)

    def _count(self, outcome: str) -> None:
        self.outcomes[outcome] += 1
        self.by_kind[(self.kind, outcome)] += 1


class _SampleStream:
    """Frames of a valid 1 kHz sample stream, encoded with the project's codec."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.sequence = 0
        self.timestamp_us = 5_000
        self.arm = 0
        self.pendulum = 0
        self.heartbeats = 0
        self.samples = 0
        self._queue: list[bytes] = []
        self.history: list[bytes] = []

    def host_time_s(self) -> float:
        """A host clock [s] that runs with the board's: 1 ms per sample generated."""
        return 100.0 + self.samples * 1e-3

    def _refill(self) -> None:
        rng = self.rng
        self.samples += 1
        self.sequence = (self.sequence + 1) % 256
        self.timestamp_us = (self.timestamp_us + 1000) % protocol.TIMESTAMP_WRAP_US
        self.arm = max(-(2**23), min(2**23 - 1, self.arm + rng.randint(-20, 20)))
        self.pendulum = max(-(2**23), min(2**23 - 1, self.pendulum + rng.randint(-40, 40)))
        status = StatusState(
            self.timestamp_us,
            round(rng.uniform(-2.0, 2.0), 3),
            rng.random() < 0.9,
            rng.random() < 0.01,
            rng.random() < 0.01,
            rng.random() < 0.01,
            rng.randrange(256),
            self.sequence,
        )
        frames = [EncoderState(self.arm, self.pendulum, self.sequence), status]
        if self.sequence % 100 == 0:
            self.heartbeats = (self.heartbeats + 1) % 256
            frames.append(Heartbeat(self.timestamp_us // 1000, rng.randrange(256), rng.randrange(256), self.heartbeats))
        self._queue.extend(encode_frame(*protocol.encode(frame)) for frame in frames)

    def next_line(self) -> bytes:
        if not self._queue:
            self._refill()
        line = self._queue.pop(0)
        self.history.append(line)
        if len(self.history) > 2000:
            del self.history[:1000]
        return line


_HEX = "0123456789ABCDEF"


def _random_payload_frame(rng: random.Random) -> bytes:
    """A frame of a known id, right length, random body, valid checksum: reaches the codec's
    reserved-bit and range checks and cantools."""
    ids = (protocol.COMMAND_ID, protocol.STATE_ENCODERS_ID, protocol.STATE_STATUS_ID, protocol.HEARTBEAT_ID)
    frame_id = rng.choice(ids)
    length = 5 if frame_id == protocol.COMMAND_ID else 8
    body = rng.randbytes(length - 1)
    crc = protocol.crc8_sae_j1850(frame_id.to_bytes(2, "big") + body)
    return encode_frame(frame_id, body + bytes((crc,)))


def _mutate(line: bytes, rng: random.Random, history: list[bytes]) -> tuple[str, bytes]:
    """One mutation of a valid slcan line (terminator included); (name, bytes)."""
    body = bytearray(line[:-1])
    how = rng.choice(
        (
            "bit flip", "hex digit", "truncate", "insert", "delete", "dlc", "wrong id", "swap id", "extended",
            "remote", "wrong length", "valid checksum, random body", "lower case", "replay", "terminator", "huge",
        )
    )  # fmt: skip
    if how == "bit flip":
        data = bytearray(line)
        for _ in range(rng.randint(1, 3)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        return how, bytes(data)
    if how == "hex digit":
        i = rng.randrange(5, len(body)) if len(body) > 5 else rng.randrange(len(body))
        body[i] = ord(rng.choice(_HEX.replace(chr(body[i]), "")))
    elif how == "truncate":
        cut = rng.randrange(len(line))
        return how, line[:cut] + (b"\r" if rng.random() < 0.7 else b"")
    elif how == "insert":
        at = rng.randrange(len(body) + 1)
        pool = (string.hexdigits + "\r\a\n\x00 -_+").encode()
        extra = bytes(rng.choice(pool) if rng.random() < 0.7 else rng.getrandbits(8) for _ in range(rng.randint(1, 8)))
        body[at:at] = extra
    elif how == "delete":
        at = rng.randrange(len(body))
        del body[at : at + rng.randint(1, 4)]
    elif how == "dlc":
        body[4] = ord(rng.choice("0123456789ABCDEF-x "))
    elif how == "wrong id":
        body[1:4] = f"{rng.randrange(0x800):03X}".encode()
    elif how == "swap id":
        ids = {b"201": b"202", b"202": b"201", b"300": b"100"}
        body[1:4] = ids.get(bytes(body[1:4]), b"201")
    elif how == "extended":
        body[0:4] = b"T00000" + bytes(body[1:4])
    elif how == "remote":
        body[:] = body[:5]
        body[0] = ord("r")
    elif how == "wrong length":
        data = bytes.fromhex(body[5:].decode())
        data = data[: rng.randrange(len(data))] if rng.random() < 0.5 else data[:7] + b"\x00"
        return how, encode_frame(int(body[1:4], 16), data)
    elif how == "valid checksum, random body":
        return how, _random_payload_frame(rng)
    elif how == "lower case":
        return how, bytes(body).lower() + b"\r"
    elif how == "replay":
        return how, rng.choice(history) if history else line
    elif how == "terminator":
        return how, bytes(body) + rng.choice((b"\a", b"\n", b"\r\n", b"\r\r", b"", b"\a\r"))
    elif how == "huge":
        # Below the HAL's bound without a terminator (MAX_PENDING_BYTES), so one line however the pty splits it.
        pad = bytes(rng.choices(b"0123456789ABCDEF", k=rng.randint(100, 3500)))
        return how, bytes(body) + pad + b"\r"
    return how, bytes(body) + b"\r"


def _slcan_case(rng: random.Random, stream: _SampleStream) -> tuple[str, bytes]:
    roll = rng.random()
    if roll < 0.25:
        return "valid", stream.next_line()
    if roll < 0.63:
        how, data = _mutate(stream.next_line(), rng, stream.history)
        return f"mutated: {how}", data
    if roll < 0.78:
        return "random bytes", rng.randbytes(rng.randint(0, 80))
    if roll < 0.88:
        return "random printable", "".join(rng.choices(string.printable, k=rng.randint(0, 60))).encode() + b"\r"
    if roll < 0.995:
        letter = rng.choice("tTrRdDbBxzZVvNFSOLC")
        digits = "".join(rng.choices(_HEX + "abcdef", k=rng.randint(0, 30)))
        return "random slcan-like", (letter + digits).encode() + (b"\r" if rng.random() < 0.9 else b"\a")
    size = rng.randint(MAX_PENDING_BYTES + 1, 3 * MAX_PENDING_BYTES)
    return "run without terminator", bytes(rng.choices(b"0123456789ABCDEFtx ", k=size)) + b"\r"


def _sample_is_finite(sample: Any) -> bool:
    values = (*sample.state, sample.device_time_s, sample.host_time_s, sample.motor_current_a, sample.age_s)
    return all(math.isfinite(v) for v in values)


def _poll_once(device: Any, polls: Counter[str]) -> None:
    """One ``device.poll()`` as the plant node makes it, its outcome counted in ``polls``."""
    try:
        sample = device.poll()
    except DeviceTimeoutError:
        polls["late sample (DeviceTimeoutError, counted in late)"] += 1
    except DeviceFaultError as error:
        if getattr(error, "sample", None) is None:
            raise
        polls["sample with fault flags (DeviceFaultError)"] += 1
    else:
        if sample is not None:
            polls["sample returned"] += 1
            if not _sample_is_finite(sample):
                polls["NON-FINITE SAMPLE"] += 1


def _feed(
    master: int, data: bytes, device: Any, tracker: _LineTracker, written: int, polls: Counter[str]
) -> tuple[int, bool]:
    """Write ``data`` to the pty's master while the host polls, until the host has taken every byte
    written so far (``written`` before this case); returns (bytes sent, whether it got stuck: bytes
    written that never reached the host)."""
    bus = device.bus
    port = bus.fileno()
    sent = 0
    for _ in range(100_000):  # bounded: each pass writes or lets the host read
        if sent < len(data):
            try:
                sent += os.write(master, data[sent:])
            except BlockingIOError:
                pass
        consumed = tracker.removed_bytes + len(bus._buffer)
        if consumed >= written + sent and sent == len(data) and not bus.has_buffered_line():
            break
        if not bus.has_pending_input() and not select.select([port], [], [], 1.0)[0]:
            if sent == len(data):
                return sent, True
        _poll_once(device, polls)
    return sent, False


def _checks(report: dict[str, Any], outcomes: Counter[str], counters: dict[str, int], polls: Counter[str],
            written: int, leftover: int, tracker: _LineTracker) -> tuple[dict[str, bool], int]:  # fmt: skip
    """The slcan part's checks (module docstring of ``fuzz_decoders``), and the halves still waiting."""
    rejected_lines = sum(v for k, v in outcomes.items() if k.startswith("rejected"))
    codec_rejected = sum(v for k, v in outcomes.items() if k.startswith("rejected by the codec"))
    decoded = outcomes["frame decoded"] + codec_rejected
    halves = decoded - codec_rejected - counters["heartbeats"] - 2 * (counters["samples"] + counters["stale"])
    halves -= counters["unpaired"]
    checks = {
        "every line counted (no 'uncounted', no attribution error)": outcomes["uncounted"] == 0
        and outcomes["attribution error"] == 0,
        "rejected lines == counters.rejected": rejected_lines == counters["rejected"],
        "decoded frames == counters.frames_received": decoded == counters["frames_received"],
        "frames_received == rejected by codec + heartbeats + 2 (samples + stale) + unpaired + waiting halves (0..2)":
            0 <= halves <= 2,
        "every byte written was consumed": tracker.removed_bytes + leftover == written and report["stuck"] == 0,
        "every returned sample finite": polls["NON-FINITE SAMPLE"] == 0,
        "no crash": report["crashes"] == 0,
    }  # fmt: skip
    return checks, halves


def fuzz_slcan(n_cases: int, seed: int) -> dict[str, Any]:
    """``n_cases`` cases into the HAL over a pty (module docstring); the counts and the checks."""
    rng = random.Random(seed)
    stream = _SampleStream(random.Random(seed + 1))
    report: dict[str, Any] = {"cases": n_cases, "crashes": 0, "crash_examples": [], "stuck": 0}
    polls: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    master, slave = os.openpty()
    tty.setraw(master)
    os.set_blocking(master, False)
    written = 0
    t0 = time.perf_counter()
    device = create_device(
        {"backend": "can", "can": {"interface": "slcan", "channel": os.ttyname(slave), "options": SLCAN_BUS_KWARGS}}
    )
    try:
        with device:
            # The host clock the HAL times samples on, simulated as the sim backend's is: the board's
            # own time of the newest frame sent, so a sample's age (and "late") does not depend on how
            # fast this machine runs the cases.
            device._clock = stream.host_time_s
            tracker = _LineTracker(device.bus, device.counters)
            for _ in range(n_cases):
                kind, data = _slcan_case(rng, stream)
                kinds[kind] += 1
                tracker.kind = kind
                try:
                    sent, stuck = _feed(master, data, device, tracker, written, polls)
                    report["stuck"] += stuck
                    written += sent
                    tracker.settle()
                except Exception as error:  # noqa: BLE001 - a crash of the host's parsing path, counted
                    record_crash(report, "device.poll", error, data)
                    written = tracker.removed_bytes + len(device.bus._buffer)
            counters = {k: v for k, v in device.counters.as_dict().items() if k != "last_error"}
            leftover = len(device.bus._buffer)
    finally:
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass
    report["wall_s"] = time.perf_counter() - t0
    checks, halves = _checks(report, tracker.outcomes, counters, polls, written, leftover, tracker)
    report.update(
        bytes_written=written,
        host_lines=tracker.lines,
        line_outcomes=dict(sorted(tracker.outcomes.items())),
        cases_by_kind=dict(sorted(kinds.items())),
        outcomes_by_kind={f"{k} -> {o}": v for (k, o), v in sorted(tracker.by_kind.items())},
        counters=counters,
        halves_waiting=halves,
        poll_outcomes=dict(sorted(polls.items())),
        checks=checks,
    )
    return report
