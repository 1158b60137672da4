"""Fuzz the host's decode paths: slcan lines into the HAL, joint states and voltage commands
through the chains the nodes run. Seeded and reproducible; no ROS graph (messages are built from
the installed message classes, which needs no ``rclpy.init``).

    python bench/fuzz_decoders.py [--lines 100000] [--messages 100000] [--seed 0] [--json PATH]

Three parts; in each a crash is any exception that escapes the chain under test, and must be 0.

``slcan``: cases written to the master of a pseudo-terminal whose slave is the HAL's own slcan
port (``create_device`` with ``interface: slcan``, i.e. :class:`rl_hil.hal.slcan_host.ChunkedSlcanBus`
and :class:`rl_hil.hal.can_backend.CanDevice`), taken with ``device.poll()`` as the plant node
does. Cases: frames of a valid sample stream made with the project's encoders
(:func:`rl_hil.wire.protocol.encode`, :func:`rl_hil.wire.slcan.encode_frame`), mutations of them
(bit flips, hex digits, truncations, insertions, deletions, dlc, ids, extended/remote, lengths,
random payloads with a valid checksum, lower case, replays, terminators, huge lines), random
bytes, random printable lines, random slcan-like lines and runs longer than the HAL's line bound.
Every line the host takes off the port is attributed (the bus's line reader is wrapped to count
lines and bytes; the HAL's code is not changed) to what the HAL counted for it: a frame decoded,
a rejection (by ``counters.last_error``), or an adapter reply. Checked: every line is one of
those; the rejections add up to ``counters.rejected``; the decoded frames add up to
``counters.frames_received``, which splits into heartbeats, samples, stale pairs, unpaired
halves (and at most two halves waiting); every byte written was consumed; every returned sample
is finite.

``joint_states``: ``sensor_msgs/JointState`` messages (a valid 100 Hz stream interleaved with
wrong, swapped, missing, duplicated and huge name lists, arrays of random length holding NaN, inf,
1e308 and denormals, random stamps over the whole ``builtin_interfaces/Time`` range) through what
the policy node runs per message: ``stamp_nanoseconds``, ``decode_joint_state``, then
:func:`rl_hil.runtime.policy_step.policy_step` with a :class:`SafetyMonitor` and the shipped policy
(``models/ddpg_qube/policy.npz``) with exploration noise on. The host clock is simulated (one
control period per message), so the counts are reproducible. After a cutoff the supervisor's
``rearm`` is tried on every message, so the actor keeps seeing new states. Checked: every command
is finite and within ±saturation, and 0 V while latched.

``commands``: ``voltage_command`` messages (genuine ones signed with the run's key, with odd
voltages, old/future/negative stamps, duplicates, replays, forged or altered tags, near-valid tag
texts, wrong shapes, random everything) through what the plant node runs: ``decode_command``,
:meth:`CommandVerifier.verify`, then :meth:`CommandGate.on_command` (a supervisor that re-arms
whenever the gate disarmed); and the same messages through a plant without a key
(``parse_tag`` for the cutoff flag, then a second gate). Checked: every voltage a gate returns is
finite and within ±limit; a command the verifier calls authentic is one the signer made, taken
once (so no forged, altered or replayed tag is ever accepted).

Measured on the development host (2 cores, shared): see the JSON's ``wall_s``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import random
import re
import select
import string
import struct
import sys
import time
import tty
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

try:  # run as `python bench/fuzz_decoders.py` from the repo root without an install
    import rl_hil  # noqa: F401
except ImportError:  # pragma: no cover
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from rl_hil.hal.device import create_device
from rl_hil.hal.errors import DeviceFaultError, DeviceTimeoutError
from rl_hil.hal.slcan_host import MAX_PENDING_BYTES, SLCAN_BUS_KWARGS
from rl_hil.runtime.exploration import ExplorationNoise
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.runtime.policy_step import policy_step
from rl_hil.safety.command_auth import FLAG_CUTOFF, CommandSigner, CommandVerifier, parse_tag
from rl_hil.safety.command_gate import CommandGate, CommandGateConfig
from rl_hil.safety.cutoffs import SafetyLimits, SafetyMonitor
from rl_hil.wire import protocol
from rl_hil.wire.protocol import EncoderState, Heartbeat, StatusState
from rl_hil.wire.slcan import encode_frame
from rl_hil_nodes.messages import (
    ARM_JOINT,
    JOINT_NAMES,
    PENDULUM_JOINT,
    decode_command,
    decode_joint_state,
    stamp_nanoseconds,
    voltage_command,
)

REPO = Path(__file__).resolve().parent.parent
DEFAULT_JSON = Path("out/bench/fuzz_decoders.json")
POLICY = REPO / "models/ddpg_qube/policy.npz"
CONTROL_RATE_HZ = 100.0
MAX_CRASH_EXAMPLES = 10

SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 2.2250738585072014e-308, 0.0, -0.0)
INT32_MIN, INT32_MAX, UINT32_MAX = -(2**31), 2**31 - 1, 2**32 - 1
STREAM_HEADROOM_S = 10**6
"""Random joint-state stamps stay this far below the largest ``sec``: the valid stream resumes after
the newest stamp the monitor saw, and must still fit the type for 10^8 messages after it."""


def _record_crash(report: dict[str, Any], where: str, error: BaseException, case: object) -> None:
    report["crashes"] += 1
    examples = report["crash_examples"]
    if len(examples) < MAX_CRASH_EXAMPLES:
        examples.append({"where": where, "error": f"{type(error).__name__}: {error}", "case": repr(case)[:300]})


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
            bus = device.bus
            # The host clock the HAL times samples on, simulated as the sim backend's is: the board's
            # own time of the newest frame sent, so a sample's age (and "late") does not depend on how
            # fast this machine runs the cases.
            device._clock = stream.host_time_s
            tracker = _LineTracker(bus, device.counters)
            port = bus.fileno()

            def poll_once() -> None:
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

            for _ in range(n_cases):
                kind, data = _slcan_case(rng, stream)
                kinds[kind] += 1
                tracker.kind = kind
                try:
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
                                report["stuck"] += 1  # bytes written never reached the host
                                break
                        poll_once()
                    written += sent
                    tracker.settle()
                except Exception as error:  # noqa: BLE001 - a crash of the host's parsing path, counted
                    _record_crash(report, "device.poll", error, data)
                    written = tracker.removed_bytes + len(bus._buffer)
            c = device.counters
            counters = {k: v for k, v in c.as_dict().items() if k != "last_error"}
            leftover = len(bus._buffer)
    finally:
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass
    report["wall_s"] = time.perf_counter() - t0
    outcomes = tracker.outcomes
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
    report.update(
        bytes_written=written,
        host_lines=tracker.lines,
        line_outcomes=dict(sorted(outcomes.items())),
        cases_by_kind=dict(sorted(kinds.items())),
        outcomes_by_kind={f"{k} -> {o}": v for (k, o), v in sorted(tracker.by_kind.items())},
        counters=counters,
        halves_waiting=halves,
        poll_outcomes=dict(sorted(polls.items())),
        checks=checks,
    )
    return report


# -- joint states through the policy node's chain -----------------------------------------------


def _random_text(rng: random.Random, max_len: int = 40) -> str:
    pools = (string.printable, "rlhil1:0123456789abcdef", "arm_jointpendulum_joint", "é²١٢３𝟘\u200b\x00")
    pool = rng.choice(pools)
    return "".join(rng.choices(pool, k=rng.randint(0, max_len)))


def _random_float(rng: random.Random) -> float:
    roll = rng.random()
    if roll < 0.4:
        return rng.choice(SPECIAL_FLOATS)
    if roll < 0.7:
        return rng.gauss(0.0, 3.0)
    return rng.uniform(-1.0, 1.0) * 10.0 ** rng.randint(-320, 308)


def _random_floats(rng: random.Random, n: int) -> list[float]:
    if n <= 8:
        return [_random_float(rng) for _ in range(n)]
    pool = [_random_float(rng) for _ in range(8)]  # long arrays: a few drawn values, repeated at random
    return rng.choices(pool, k=n)


def _random_time(rng: random.Random, headroom_s: int = 0) -> Time:
    """Any stamp the type holds (nanosec up to 2^32 - 1 too), the seconds ``headroom_s`` below the top."""
    return Time(sec=rng.randint(INT32_MIN, INT32_MAX - headroom_s), nanosec=rng.randint(0, UINT32_MAX))


def _time_of(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def _joint_state_case(rng: random.Random, stamp_ns: int, state: list[float]) -> tuple[str, JointState]:
    msg = JointState()
    msg.header.stamp = _time_of(stamp_ns)
    msg.header.frame_id = str(stamp_ns // 10_000_000)
    names, position, velocity = list(JOINT_NAMES), state[:2], state[2:]
    effort = [rng.uniform(-2.0, 2.0), 0.0]
    roll = rng.random()
    kind = "valid"
    if roll < 0.45:
        pass
    elif roll < 0.52:
        kind, names, position, velocity = "swapped names", names[::-1], position[::-1], velocity[::-1]
    elif roll < 0.60:
        kind = "wrong names"
        wrong = ([], [ARM_JOINT], [PENDULUM_JOINT] * 2, [ARM_JOINT] * 2, ["a", "b"], [_random_text(rng)] * 2)
        names = rng.choice(wrong)
    elif roll < 0.64:
        kind = "huge name list"
        size = rng.randint(3, 3000)
        names = rng.choices([_random_text(rng, 12) for _ in range(8)], k=size)
        position, velocity = _random_floats(rng, size), _random_floats(rng, size)
        if rng.random() < 0.7:  # both joints somewhere in it: a message that still decodes
            arm, pendulum = rng.sample(range(size), 2)
            names[arm], names[pendulum] = ARM_JOINT, PENDULUM_JOINT
    elif roll < 0.72:
        kind = "arrays of random length"
        position, velocity = _random_floats(rng, rng.randint(0, 5)), _random_floats(rng, rng.randint(0, 5))
        effort = _random_floats(rng, rng.randint(0, 5))
    elif roll < 0.84:
        kind = "special values"
        position, velocity = _random_floats(rng, 2), _random_floats(rng, 2)
    elif roll < 0.90:
        kind = "random stamp"
        msg.header.stamp = _random_time(rng, STREAM_HEADROOM_S)
    elif roll < 0.93:
        kind = "repeated or older stamp"
        msg.header.stamp = _time_of(max(0, stamp_ns - rng.choice((0, 0, 10_000_000, 10**9))))
    elif roll < 0.96:
        kind = "random frame_id"
        msg.header.frame_id = _random_text(rng, 300)
    else:
        kind = "random everything"
        msg.header.stamp = _random_time(rng, STREAM_HEADROOM_S)
        msg.header.frame_id = _random_text(rng)
        names = [_random_text(rng, 12) for _ in range(rng.randint(0, 4))]
        position, velocity = _random_floats(rng, rng.randint(0, 4)), _random_floats(rng, rng.randint(0, 4))
        effort = _random_floats(rng, rng.randint(0, 4))
    msg.name, msg.position, msg.velocity, msg.effort = names, position, velocity, effort
    return kind, msg


def fuzz_joint_states(n_messages: int, seed: int) -> dict[str, Any]:
    """``n_messages`` joint states through decode → policy_step (module docstring)."""
    rng = random.Random(seed)
    runtime = PolicyRuntime.load(POLICY, control_rate_hz=CONTROL_RATE_HZ, joint_names=JOINT_NAMES)
    limits = SafetyLimits(saturation_v=min(protocol.VOLTAGE_LIMIT_V, runtime.voltage_limit_v))
    monitor = SafetyMonitor(limits)
    exploration = ExplorationNoise(0.5, 2.0, 0.05, runtime.sample_time_s, np.random.default_rng(seed))
    period_ns = round(runtime.sample_time_s * 1e9)
    host_s = 1000.0
    monitor.start(host_s)
    stream_ns = 1_000_000_000
    state = [0.0, math.pi, 0.0, 0.0]
    report: dict[str, Any] = {"messages": n_messages, "crashes": 0, "crash_examples": [], "violations": 0}
    kinds: Counter[str] = Counter()
    decoded: Counter[str] = Counter()
    decisions: Counter[str] = Counter()
    rearms: Counter[str] = Counter()
    max_abs_v = 0.0
    t0 = time.perf_counter()
    for _ in range(n_messages):
        host_s += runtime.sample_time_s
        # The valid stream goes on after the newest stamp the monitor saw (a random stamp may be far ahead).
        stream_ns = max(stream_ns, monitor.last_stamp_ns or 0) + period_ns
        state = [
            max(-2.5, min(2.5, state[0] + rng.gauss(0.0, 0.05))),
            (state[1] + rng.gauss(0.0, 0.1)) % (2 * math.pi),
            rng.gauss(0.0, 2.0),
            rng.gauss(0.0, 5.0),
        ]
        kind, msg = _joint_state_case(rng, stream_ns, state)
        kinds[kind] += 1
        try:
            stamp_ns = stamp_nanoseconds(msg.header.stamp)  # the node's own conversion, before decode
            observed = decode_joint_state(msg, JOINT_NAMES)
            decoded["decoded" if observed is not None else "malformed (None: a non-finite observation)"] += 1
            outcome = policy_step(monitor, runtime, exploration, stamp_ns, host_s, observed, lambda: host_s + 0.0005)
            decision = outcome.decision
        except Exception as error:  # noqa: BLE001 - a crash of the node's chain, counted
            _record_crash(report, "decode_joint_state/policy_step", error, msg)
            continue
        v = decision.command_v
        if not (isinstance(v, float) and math.isfinite(v) and abs(v) <= limits.saturation_v):
            report["violations"] += 1
        elif decision.cutoff is not None and v != 0.0:
            report["violations"] += 1
        else:
            max_abs_v = max(max_abs_v, abs(v))
        if decision.cutoff is None:
            decisions["commanded"] += 1
        elif decision.newly_latched:
            decisions[f"cutoff latched: {decision.cutoff}"] += 1
        else:
            decisions["0 V while latched"] += 1
        if outcome.action_failed:
            decisions["actor raised (answered 0 V)"] += 1
        if monitor.latched is not None:
            ok, _ = monitor.rearm(host_s + 0.001)
            rearms["rearmed" if ok else "rearm refused"] += 1
    report["wall_s"] = time.perf_counter() - t0
    report.update(
        cases_by_kind=dict(sorted(kinds.items())),
        decode=dict(sorted(decoded.items())),
        decisions=dict(sorted(decisions.items())),
        supervisor=dict(sorted(rearms.items())),
        monitor_counters=monitor.counters(),
        max_abs_command_v=max_abs_v,
        saturation_v=limits.saturation_v,
        checks={
            "every command finite and within ±saturation, 0 V while latched": report["violations"] == 0,
            "decoded + malformed == messages - crashes": sum(decoded.values()) == n_messages - report["crashes"],
            "no crash": report["crashes"] == 0,
        },
    )
    return report


# -- voltage commands through the plant node's chain --------------------------------------------


OTHER_PREFIXES = ("rlhil2", "RLHIL1", "rlhil", "rlhil1 ", "")
ARABIC_INDIC_DIGITS = str.maketrans("0123456789", "٠١٢٣٤٥٦٧٨٩")
FORGERIES = ("random mac", "other key", "volts altered", "stamp altered", "flags altered", "sequence altered")


def _near_valid_tag(rng: random.Random, tag: str) -> tuple[str, str]:
    """A text close to the genuine ``tag`` (``rlhil1:<seq>:<flags>:<mac>``); (name, text)."""
    prefix, sequence, flags, mac = tag.split(":")
    choices = {
        "other prefix": lambda: ":".join((rng.choice(OTHER_PREFIXES), sequence, flags, mac)),
        "upper-case mac": lambda: ":".join((prefix, sequence, flags, mac.upper())),
        "leading zeros": lambda: ":".join((prefix, "000" + sequence, flags, mac)),
        "non-ASCII digits": lambda: ":".join((prefix, sequence.translate(ARABIC_INDIC_DIGITS), flags, mac)),
        "superscript digit": lambda: ":".join((prefix, "²", flags, mac)),
        "extra field": lambda: tag + ":0",
        "missing field": lambda: ":".join((prefix, sequence, mac)),
        "short mac": lambda: tag[:-1],
        "long mac": lambda: tag + "0",
        "spaces in mac": lambda: ":".join((prefix, sequence, flags, mac[:-2] + " 0")),
        "unknown flag": lambda: ":".join((prefix, sequence, "2", mac)),
        "huge sequence": lambda: ":".join((prefix, "9" * rng.randint(19, 25), flags, mac)),
        "negative sequence": lambda: ":".join((prefix, "-" + sequence, flags, mac)),
        "too long": lambda: tag + "0" * rng.randint(100, 1000),
        "empty": lambda: "",
    }
    name = rng.choice(tuple(choices))
    return name, choices[name]()


def signed_fields(stamp_ns: int, volts: float, tag: Any) -> tuple[int, bytes, int, int, bytes]:
    """What a command's MAC covers, and the MAC: one tuple per command the signer made."""
    return stamp_ns, struct.pack(">d", volts), tag.sequence, tag.flags, tag.mac


class _CommandFuzzer:
    """Builds voltage_command messages for the newest sample; remembers what the signer signed."""

    def __init__(self, rng: random.Random, key: bytes, other_key: bytes) -> None:
        self.rng = rng
        sequence_clock = itertools.count(10**15)
        self.signer = CommandSigner(key, clock_ns=lambda: next(sequence_clock))
        self.forger = CommandSigner(other_key, clock_ns=lambda: next(sequence_clock))
        self.signed: set[tuple[int, bytes, int, int, bytes]] = set()
        """(stamp ns, volts as IEEE-754 bytes, sequence, flags, MAC) of every command the signer made."""
        self.genuine: list[JointState] = []

    def sign(self, stamp_ns: int, volts: float, flags: int = 0) -> str:
        tag = self.signer.sign(stamp_ns, volts, flags)
        self.signed.add(signed_fields(stamp_ns, volts, parse_tag(tag)))
        return tag

    def genuine_message(self, stamp_ns: int, volts: float, flags: int = 0) -> JointState:
        msg = voltage_command(_time_of(stamp_ns), volts, tag=self.sign(stamp_ns, volts, flags))
        self.genuine.append(msg)
        if len(self.genuine) > 1000:
            del self.genuine[:500]
        return msg

    def case(self, newest_ns: int) -> tuple[str, JointState]:
        rng = self.rng
        volts = rng.uniform(-protocol.VOLTAGE_LIMIT_V, protocol.VOLTAGE_LIMIT_V)
        roll = rng.random()
        if roll < 0.30:
            return "genuine", self.genuine_message(newest_ns, volts)
        if roll < 0.36:
            return "genuine, odd voltage", self.genuine_message(newest_ns, _random_float(rng) * rng.choice((1, 1e3)))
        if roll < 0.37:
            return "genuine, cutoff flag", self.genuine_message(newest_ns, 0.0, FLAG_CUTOFF)
        if roll < 0.43:
            offset = rng.choice((-30_000_000, -10**9, -(10**12), 10_000_000, 10**9))
            stamp = max(0, newest_ns + offset)
            return "genuine, old or future stamp", self.genuine_message(stamp, volts)
        if roll < 0.46:
            return "genuine, again for the newest sample", self.genuine_message(newest_ns, volts)
        if roll < 0.50 and self.genuine:
            return "replayed", rng.choice(self.genuine)
        if roll < 0.62:
            msg = self.genuine_message(newest_ns, volts)
            self.genuine.pop()  # altered below: not a genuine message any more
            how = rng.choice(FORGERIES)
            prefix, sequence, flags, mac = msg.header.frame_id.split(":")
            if how == "random mac":
                msg.header.frame_id = ":".join((prefix, sequence, flags, "%032x" % rng.getrandbits(128)))
            elif how == "other key":
                msg.header.frame_id = self.forger.sign(newest_ns, volts)
            elif how == "volts altered":
                msg.effort = [rng.choice((volts + 1e-9, -volts, protocol.VOLTAGE_LIMIT_V, 0.0, math.nan))]
            elif how == "stamp altered":
                msg.header.stamp = _time_of(newest_ns + rng.choice((1, -1, 10_000_000)))
            elif how == "flags altered":
                msg.header.frame_id = ":".join((prefix, sequence, str(int(flags) ^ FLAG_CUTOFF), mac))
            else:
                msg.header.frame_id = ":".join((prefix, str(int(sequence) + rng.choice((1, -1, 10**6))), flags, mac))
            return f"forged: {how}", msg
        if roll < 0.75:
            msg = self.genuine_message(newest_ns, volts)
            self.genuine.pop()
            how, msg.header.frame_id = _near_valid_tag(rng, msg.header.frame_id)
            return f"near-valid tag: {how}", msg
        if roll < 0.85:
            msg = self.genuine_message(newest_ns, volts)
            self.genuine.pop()
            how = rng.choice(("no effort", "two efforts", "huge effort", "other joint", "two names", "random name"))
            if how == "no effort":
                msg.effort = []
            elif how == "two efforts":
                msg.effort = [volts, 0.0]
            elif how == "huge effort":
                msg.effort = _random_floats(rng, rng.randint(2, 5000))
            elif how == "other joint":
                msg.name = [PENDULUM_JOINT]
            elif how == "two names":
                msg.name = [ARM_JOINT, ARM_JOINT]
            else:
                msg.name = [_random_text(rng, 20)]
            return f"wrong shape: {how}", msg
        if roll < 0.92:
            msg = voltage_command(_random_time(rng), _random_float(rng), tag=_random_text(rng, 60))
            return "random stamp, volts and frame_id", msg
        msg = JointState()
        msg.header.stamp = _random_time(rng)
        msg.header.frame_id = _random_text(rng, 200)
        msg.name = [_random_text(rng, 12) for _ in range(rng.randint(0, 3))]
        msg.position = _random_floats(rng, rng.randint(0, 3))
        msg.effort = _random_floats(rng, rng.randint(0, 3))
        return "random everything", msg


def _gate_volts_ok(volts: object, limit: float, accepted: bool) -> bool:
    return isinstance(volts, float) and math.isfinite(volts) and abs(volts) <= limit and (accepted or volts == 0.0)


def fuzz_commands(n_messages: int, seed: int) -> dict[str, Any]:
    """``n_messages`` voltage commands through decode → verify → gate (module docstring)."""
    rng = random.Random(seed)
    key = rng.randbytes(32)
    other_key = rng.randbytes(32)
    fuzzer = _CommandFuzzer(rng, key, other_key)
    verifier = CommandVerifier(key)
    config = CommandGateConfig()
    gate, unsigned_gate = CommandGate(config), CommandGate(config)
    report: dict[str, Any] = {"messages": n_messages, "crashes": 0, "crash_examples": [], "violations": 0}
    violations: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    keyed: Counter[str] = Counter()
    unsigned: Counter[str] = Counter()
    supervisor: Counter[str] = Counter()
    accepted_by_kind: Counter[str] = Counter()
    authentic_taken: set[int] = set()
    newest_ns = 1_000_000_000
    t0 = time.perf_counter()
    sent = 0
    while sent < n_messages:
        newest_ns += 10_000_000
        for g in (gate, unsigned_gate):
            g.on_sample(newest_ns)
            if g.disarmed is not None:  # a supervisor that re-arms at once (refused while latched)
                ok, _ = g.arm()
                supervisor[("keyed" if g is gate else "unsigned") + (": armed" if ok else ": arm refused")] += 1
        for _ in range(min(rng.choice((1, 1, 2, 3)), n_messages - sent)):
            sent += 1
            kind, msg = fuzzer.case(newest_ns)
            kinds[kind] += 1
            try:
                # The plant node with the run's key (nodes/plant_node.py, _on_command).
                command = decode_command(msg, ARM_JOINT)
                if command is None:
                    keyed["malformed (decode None; counted unauthenticated)"] += 1
                else:
                    stamp_ns, volts, tag = command
                    outcome, flags = verifier.verify(stamp_ns, volts, tag)
                    if outcome == "authentic":
                        parsed = parse_tag(tag)
                        mine = parsed is not None and signed_fields(stamp_ns, volts, parsed) in fuzzer.signed
                        if not mine or parsed.sequence in authentic_taken:
                            violations["authentic but not a fresh command of the signer's"] += 1
                        else:
                            authentic_taken.add(parsed.sequence)
                        decision = gate.on_command(stamp_ns, volts, sender_cutoff=bool(flags & FLAG_CUTOFF))
                        keyed[f"gate: {decision.reason}"] += 1
                        if decision.accepted:
                            accepted_by_kind[kind] += 1
                        if not _gate_volts_ok(decision.volts, config.voltage_limit_v, decision.accepted):
                            violations["keyed gate returned a bad voltage"] += 1
                    else:
                        keyed[f"verify: {outcome}"] += 1
                # The plant node without a key: the tag's cutoff flag only.
                if command is None:
                    decision = unsigned_gate.on_malformed()
                else:
                    stamp_ns, volts, tag = command
                    parsed = parse_tag(tag)
                    flags = parsed.flags if parsed is not None else 0
                    decision = unsigned_gate.on_command(stamp_ns, volts, sender_cutoff=bool(flags & FLAG_CUTOFF))
                unsigned[f"gate: {decision.reason}"] += 1
                if not _gate_volts_ok(decision.volts, config.voltage_limit_v, decision.accepted):
                    violations["unsigned gate returned a bad voltage"] += 1
            except Exception as error:  # noqa: BLE001 - a crash of the node's chain, counted
                _record_crash(report, "decode_command/verify/gate", error, msg)
    report["wall_s"] = time.perf_counter() - t0
    report["violations"] = sum(violations.values())
    forged_accepted = sum(v for k, v in accepted_by_kind.items() if k.startswith(("forged", "replayed")))
    report.update(
        cases_by_kind=dict(sorted(kinds.items())),
        keyed_plant=dict(sorted(keyed.items())),
        verifier_counts=dict(verifier.counts),
        keyed_gate_counters=gate.counters.as_dict(),
        accepted_by_kind=dict(sorted(accepted_by_kind.items())),
        unsigned_plant=dict(sorted(unsigned.items())),
        supervisor=dict(sorted(supervisor.items())),
        violation_kinds=dict(violations),
        checks={
            "every gate voltage finite, within ±limit, 0 V unless accepted": not any("gate" in k for k in violations),
            "every authentic command was signed by the key's holder and taken once": not any(
                "authentic" in k for k in violations
            ),
            "no forged, altered or replayed command accepted": forged_accepted == 0,
            "keyed outcomes add up to messages - crashes": sum(keyed.values()) == n_messages - report["crashes"],
            "no crash": report["crashes"] == 0,
        },
    )
    return report


# -- command line -------------------------------------------------------------------------------


def _print_counts(title: str, counts: dict[str, Any]) -> None:
    print(f"  {title}")
    for name, value in counts.items():
        print(f"    {value:>9}  {name}")


def print_report(payload: dict[str, Any]) -> None:
    parts = payload["parts"]
    if "slcan" in parts:
        r = parts["slcan"]
        print(f"\nslcan lines into the HAL: {r['cases']} cases, {r['host_lines']} host lines, "
              f"{r['bytes_written']} bytes, {r['wall_s']:.1f} s")  # fmt: skip
        _print_counts("line outcomes", r["line_outcomes"])
        _print_counts("poll()", r["poll_outcomes"])
        counters = r["counters"]
        keys = ("frames_received", "samples", "rejected", "stale", "unpaired", "heartbeats", "late", "lost")
        _print_counts("HAL counters", {k: counters[k] for k in keys})
    if "joint_states" in parts:
        r = parts["joint_states"]
        print(f"\njoint_states through decode -> policy_step: {r['messages']} messages, {r['wall_s']:.1f} s")
        _print_counts("decode", r["decode"])
        _print_counts("decisions", r["decisions"])
        _print_counts("supervisor", r["supervisor"])
        print(f"    max |command| {r['max_abs_command_v']:.3f} V (saturation {r['saturation_v']} V)")
    if "commands" in parts:
        r = parts["commands"]
        print(f"\nvoltage_command through decode -> verify -> gate: {r['messages']} messages, {r['wall_s']:.1f} s")
        _print_counts("plant with the key", r["keyed_plant"])
        _print_counts("plant without a key", r["unsigned_plant"])
    print("\nchecks")
    for part, r in parts.items():
        print(f"  {part}: crashes {r['crashes']}")
        for name, ok in r["checks"].items():
            print(f"    {'ok  ' if ok else 'FAIL'}  {name}")
        for example in r["crash_examples"]:
            print(f"    crash: {example}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lines", type=int, default=100_000, help="slcan cases into the HAL (0: skip)")
    parser.add_argument("--messages", type=int, default=100_000, help="joint states and commands, each (0: skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    if args.lines < 0 or args.messages < 0 or args.seed < 0:
        parser.error("--lines, --messages and --seed must be >= 0")
    t0 = time.perf_counter()
    parts: dict[str, Any] = {}
    if args.lines:
        parts["slcan"] = fuzz_slcan(args.lines, args.seed)
    if args.messages:
        parts["joint_states"] = fuzz_joint_states(args.messages, args.seed)
        parts["commands"] = fuzz_commands(args.messages, args.seed)
    payload = {
        "command": " ".join(["python", "bench/fuzz_decoders.py", *(sys.argv[1:] if argv is None else argv)]),
        "seed": args.seed,
        "wall_s": time.perf_counter() - t0,
        "parts": parts,
        "passed": all(all(r["checks"].values()) for r in parts.values()),
    }
    print_report(payload)
    print(f"\ntotal {payload['wall_s']:.1f} s; {'all checks passed' if payload['passed'] else 'CHECKS FAILED'}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
