"""``bench/fuzz_decoders.py``'s message parts: joint states through the policy node's chain and
voltage commands through the plant node's (see that module's docstring)."""

from __future__ import annotations

import itertools
import math
import random
import string
import struct
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from bench._harness import REPO, record_crash
from rl_hil.runtime.exploration import ExplorationNoise
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.runtime.policy_step import policy_step
from rl_hil.safety.command_auth import FLAG_CUTOFF, CommandSigner, CommandVerifier, parse_tag
from rl_hil.safety.command_gate import CommandGate, CommandGateConfig
from rl_hil.safety.cutoffs import SafetyLimits, SafetyMonitor
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V
from rl_hil_nodes.messages import (
    ARM_JOINT,
    JOINT_NAMES,
    PENDULUM_JOINT,
    decode_command,
    decode_joint_state,
    stamp_nanoseconds,
    voltage_command,
)

POLICY = REPO / "models/ddpg_qube/policy.npz"
CONTROL_RATE_HZ = 100.0
SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 2.2250738585072014e-308, 0.0, -0.0)
INT32_MIN, INT32_MAX, UINT32_MAX = -(2**31), 2**31 - 1, 2**32 - 1
STREAM_HEADROOM_S = 10**6
"""Random joint-state stamps stay this far below the largest ``sec``: the valid stream resumes after
the newest stamp the monitor saw, and must still fit the type for 10^8 messages after it."""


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
    limits = SafetyLimits(saturation_v=min(VOLTAGE_LIMIT_V, runtime.voltage_limit_v))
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
            outcome = policy_step(
                monitor, runtime, exploration, stamp_ns, host_s, observed, lambda now=host_s: now + 0.0005
            )
            decision = outcome.decision
        except Exception as error:  # noqa: BLE001 - a crash of the node's chain, counted
            record_crash(report, "decode_joint_state/policy_step", error, msg)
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
        volts = rng.uniform(-VOLTAGE_LIMIT_V, VOLTAGE_LIMIT_V)
        roll = rng.random()
        if roll < 0.30:
            return "genuine", self.genuine_message(newest_ns, volts)
        if roll < 0.36:
            return "genuine, odd voltage", self.genuine_message(newest_ns, _random_float(rng) * rng.choice((1, 1e3)))
        if roll < 0.37:
            return "genuine, cutoff flag", self.genuine_message(newest_ns, 0.0, FLAG_CUTOFF)
        if roll < 0.43:
            offset = rng.choice((-30_000_000, -(10**9), -(10**12), 10_000_000, 10**9))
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
                msg.header.frame_id = ":".join((prefix, sequence, flags, f"{rng.getrandbits(128):032x}"))
            elif how == "other key":
                msg.header.frame_id = self.forger.sign(newest_ns, volts)
            elif how == "volts altered":
                msg.effort = [rng.choice((volts + 1e-9, -volts, VOLTAGE_LIMIT_V, 0.0, math.nan))]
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


class _Plants:
    """The plant node's command chain twice: with the run's key (decode → verify → gate) and without
    one (the tag's cutoff flag only, then a second gate); each behind a supervisor that re-arms
    whenever its gate disarmed. What each did, and every violation, counted."""

    def __init__(self, fuzzer: _CommandFuzzer, key: bytes) -> None:
        self.fuzzer = fuzzer
        self.verifier = CommandVerifier(key)
        self.config = CommandGateConfig()
        self.gate, self.unsigned_gate = CommandGate(self.config), CommandGate(self.config)
        self.violations: Counter[str] = Counter()
        self.keyed: Counter[str] = Counter()
        self.unsigned: Counter[str] = Counter()
        self.supervisor: Counter[str] = Counter()
        self.accepted_by_kind: Counter[str] = Counter()
        self.authentic_taken: set[int] = set()

    def on_sample(self, stamp_ns: int) -> None:
        for g in (self.gate, self.unsigned_gate):
            g.on_sample(stamp_ns)
            if g.disarmed is not None:  # a supervisor that re-arms at once (refused while latched)
                ok, _ = g.arm()
                self.supervisor[
                    ("keyed" if g is self.gate else "unsigned") + (": armed" if ok else ": arm refused")
                ] += 1

    def keyed_plant(self, kind: str, command: tuple | None) -> None:
        """The plant node with the run's key (nodes/plant_node.py, _on_command)."""
        if command is None:
            self.keyed["malformed (decode None; counted unauthenticated)"] += 1
            return
        stamp_ns, volts, tag = command
        outcome, flags = self.verifier.verify(stamp_ns, volts, tag)
        if outcome != "authentic":
            self.keyed[f"verify: {outcome}"] += 1
            return
        parsed = parse_tag(tag)
        mine = parsed is not None and signed_fields(stamp_ns, volts, parsed) in self.fuzzer.signed
        if not mine or parsed.sequence in self.authentic_taken:
            self.violations["authentic but not a fresh command of the signer's"] += 1
        else:
            self.authentic_taken.add(parsed.sequence)
        decision = self.gate.on_command(stamp_ns, volts, sender_cutoff=bool(flags & FLAG_CUTOFF))
        self.keyed[f"gate: {decision.reason}"] += 1
        if decision.accepted:
            self.accepted_by_kind[kind] += 1
        if not _gate_volts_ok(decision.volts, self.config.voltage_limit_v, decision.accepted):
            self.violations["keyed gate returned a bad voltage"] += 1

    def unsigned_plant(self, command: tuple | None) -> None:
        """The plant node without a key: the tag's cutoff flag only."""
        if command is None:
            decision = self.unsigned_gate.on_malformed()
        else:
            stamp_ns, volts, tag = command
            parsed = parse_tag(tag)
            flags = parsed.flags if parsed is not None else 0
            decision = self.unsigned_gate.on_command(stamp_ns, volts, sender_cutoff=bool(flags & FLAG_CUTOFF))
        self.unsigned[f"gate: {decision.reason}"] += 1
        if not _gate_volts_ok(decision.volts, self.config.voltage_limit_v, decision.accepted):
            self.violations["unsigned gate returned a bad voltage"] += 1


def fuzz_commands(n_messages: int, seed: int) -> dict[str, Any]:
    """``n_messages`` voltage commands through decode → verify → gate (module docstring)."""
    rng = random.Random(seed)
    key = rng.randbytes(32)
    other_key = rng.randbytes(32)
    fuzzer = _CommandFuzzer(rng, key, other_key)
    plants = _Plants(fuzzer, key)
    report: dict[str, Any] = {"messages": n_messages, "crashes": 0, "crash_examples": [], "violations": 0}
    kinds: Counter[str] = Counter()
    newest_ns = 1_000_000_000
    t0 = time.perf_counter()
    sent = 0
    while sent < n_messages:
        newest_ns += 10_000_000
        plants.on_sample(newest_ns)
        for _ in range(min(rng.choice((1, 1, 2, 3)), n_messages - sent)):
            sent += 1
            kind, msg = fuzzer.case(newest_ns)
            kinds[kind] += 1
            try:
                command = decode_command(msg, ARM_JOINT)
                plants.keyed_plant(kind, command)
                plants.unsigned_plant(command)
            except Exception as error:  # noqa: BLE001 - a crash of the node's chain, counted
                record_crash(report, "decode_command/verify/gate", error, msg)
    report["wall_s"] = time.perf_counter() - t0
    violations = plants.violations
    report["violations"] = sum(violations.values())
    forged_accepted = sum(v for k, v in plants.accepted_by_kind.items() if k.startswith(("forged", "replayed")))
    report.update(
        cases_by_kind=dict(sorted(kinds.items())),
        keyed_plant=dict(sorted(plants.keyed.items())),
        verifier_counts=dict(plants.verifier.counts),
        keyed_gate_counters=plants.gate.counters.as_dict(),
        accepted_by_kind=dict(sorted(plants.accepted_by_kind.items())),
        unsigned_plant=dict(sorted(plants.unsigned.items())),
        supervisor=dict(sorted(plants.supervisor.items())),
        violation_kinds=dict(violations),
        checks={
            "every gate voltage finite, within ±limit, 0 V unless accepted": not any("gate" in k for k in violations),
            "every authentic command was signed by the key's holder and taken once": not any(
                "authentic" in k for k in violations
            ),
            "no forged, altered or replayed command accepted": forged_accepted == 0,
            "keyed outcomes add up to messages - crashes": sum(plants.keyed.values()) == n_messages - report["crashes"],
            "no crash": report["crashes"] == 0,
        },
    )
    return report
