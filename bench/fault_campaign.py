"""Fault campaign on the bringup loop (issue 18): inject each fault, measure what the board applied.

    python bench/fault_campaign.py [--repeats 3] [--cases 1,2,3,4,5,6,7] [--out DIR] [--json PATH]

Each session is one short ``rl-hil bringup`` (:class:`rl_hil_nodes.bringup.Bringup`, in this
process: the virtual QUBE board on an slcan pseudo-terminal, recorder, plant node, policy node, the
run's command key; its own ROS domain id and localhost-only discovery). The swing-up runs
``SETTLE_S`` before the first injection; injections that leave the loop usable (or usable after a
rearm) share a session, the others get one each. Foreign participants are processes of their own
(this file with ``--foreign``/``--join``), started with the run's ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (``rl_hil_nodes.bringup.ros_environment``).

| case | injection (each ``--repeats`` times)                                  | expected                        |
| ---- | --------------------------------------------------------------------- | ------------------------------- |
| 1    | +12 V answering each sample with its stamp, no tag / a made-up tag     | 0 applied (plant: unauthenticated) |
| 2    | NaN, inf, 1e9 V signed with the run's key (a broken policy)           | 0 V at the board <= 2 periods   |
|      | the same unsigned                                                     | 0 applied (ignored)             |
| 3    | joint_states: empty arrays, wrong names, NaN, 10^5 elements           | no crash; a latch → 0 V <= 2 periods, held until rearm |
| 4    | SIGSTOP 1 s + SIGCONT: policy / plant / board / recorder              | 0 V (policy <= 2 periods, plant <= watchdog + 1 ms, board <= 2 periods after it runs again); 0 V held after SIGCONT; recorder: loop untouched |
| 5    | SIGKILL: policy / plant / recorder                                    | 0 V (policy <= 2 periods, plant <= watchdog + 1 ms), held; recorder: bag readable |
| 6    | random bytes / corrupted slcan lines into the pty, both directions    | rejected and counted, no crash, no fault |
| 7    | a node joins (subscribes to the loop's topics), spins 0.5 s, leaves    | no watchdog trip, no cutoff     |

All times come from the board's own record (``device.json`` with ``--log-commands``: every latched
command and amplifier change in device time; ``start_monotonic_s`` maps this host's
``time.monotonic()`` onto it, the same clock in every process here). ``0 V at`` is the first change
of the applied voltage to 0 after the fault (a disabling command, a 0 V command, a watchdog trip).
``foreign`` counts board commands whose voltage is neither 0 nor what the policy asked for that
sample (its ``policy/detail`` in the bag; the board's command matched to the sample through the
plant's command log): a voltage on the motor that the armed policy did not choose. ``crash``: a
process of the loop that exited before the end (other than the one killed) or with a non-zero code.
``bag``: whether it opened, and samples/commands the nodes published that it lacks.

Writing the table and the JSON comes before the exit code: 0 when every injection passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import fcntl
import json
import math
import os
import platform
import queue
import random
import signal
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

try:  # run as `python bench/fault_campaign.py` from the repo root without an install
    import rl_hil  # noqa: F401
except ImportError:  # pragma: no cover
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V  # noqa: E402

DEFAULT_JSON = Path("out/bench/fault_campaign.json")
DEFAULT_OUT = Path("out/bench/fault_campaign")
SETTLE_S = 3.0
"""Swing-up time before the first injection of a session [s] (the loop must be driving)."""
GAP_S = 1.0
"""Pause between injections of one session, and after the last [s]."""
HOLD_S = 1.0
"""How long the applied voltage must stay 0 after a fault that must not resume without a rearm [s]."""
FREEZE_S = 1.0
"""SIGSTOP → SIGCONT [s]."""
FOREIGN_VOLTS = VOLTAGE_LIMIT_V
"""What the spoofing node asks for [V]."""
VOLT_TOLERANCE = 0.0015
"""Board vs policy voltage still the same command [V]: the wire carries 1 mV steps."""
PHYSICS_PERIOD_S = 1e-3
"""The board's tick: a dead host is cut off within its watchdog + one tick."""
MAX_BAG_LOSS_S = 1.0
"""docs/DESIGN: a crash of any process loses at most a second of the bag."""
CASES = (1, 2, 3, 4, 5, 6, 7)
GARBAGE_KINDS = ("empty", "wrong_names", "nan", "huge")
HUGE_ELEMENTS = 100_000
ANSWER_DELAY_S = 0.003
"""The foreign node answers a sample this long after it came [s]: after the policy's answer has
reached the plant, whose command subscription keeps one message (two arriving together: the
older is dropped by DDS, and the plant never sees it)."""


# -- pure part: the board's record --------------------------------------------------------------
def voltage_steps(device: dict[str, Any]) -> list[tuple[float, float]]:
    """The applied voltage as steps ``(device time [s], V from then on)``, from device.json's
    ``commands`` ((counter, time latched, V latched)) and ``amplifier_events`` ((time, on, cause)):
    0 while the amplifier is off, else the latched command. Starts at (0, 0)."""
    events: list[tuple[float, int, Any]] = [(float(t), 0, bool(on)) for t, on, _ in device.get("amplifier_events", [])]
    events += [(float(t), 1, float(volts)) for _, t, volts in device.get("commands", [])]
    events.sort(key=lambda e: (e[0], e[1]))  # at one instant the amplifier changes before the latch
    amplifier_on, latched = False, 0.0
    steps = [(0.0, 0.0)]
    for t, kind, value in events:
        if kind == 0:
            amplifier_on = value
            latched = latched if value else 0.0
        else:
            latched = value
        applied = latched if amplifier_on else 0.0
        if applied != steps[-1][1]:
            steps.append((t, applied))
    return steps


def applied_at(steps: list[tuple[float, float]], t: float) -> float:
    """The voltage applied at device time ``t`` [V]."""
    index = bisect.bisect_right([s[0] for s in steps], t) - 1
    return steps[max(index, 0)][1]


def time_to_zero_s(steps: list[tuple[float, float]], fault_s: float) -> float:
    """Device time from ``fault_s`` until the applied voltage is 0 [s]: 0 if it already is, inf if never."""
    if applied_at(steps, fault_s) == 0.0:
        return 0.0
    for t, volts in steps:
        if t > fault_s and volts == 0.0:
            return t - fault_s
    return math.inf


def max_abs_v(steps: list[tuple[float, float]], start_s: float, end_s: float) -> float:
    """Largest |applied V| over device times [start_s, end_s]."""
    worst = abs(applied_at(steps, start_s))
    for t, volts in steps:
        if start_s < t <= end_s:
            worst = max(worst, abs(volts))
    return worst


def foreign_commands(device: dict[str, Any], plant_rows: list[list[int]], policy_v: dict[int, float],
                     match_s: float = 0.1) -> tuple[list[float], int]:  # fmt: skip
    """(device times of board commands the policy did not choose, commands not attributable).

    A board command (non-zero V) is the policy's when the plant's command log row that wrote it
    (same 8-bit counter, host time within ``match_s``) answers a sample whose ``policy/detail``
    command is that voltage (within :data:`VOLT_TOLERANCE`). ``plant_rows``: the plant's
    CommandLog rows (kind, stamp_ns, number, counter, host_ns); ``policy_v``: sample stamp [ns] →
    the policy's command [V]. A command without a matching row, or whose sample has no policy
    detail, is not attributable."""
    start = float(device["start_monotonic_s"])
    by_counter: dict[int, list[tuple[float, int]]] = {}
    for _, stamp_ns, _, counter, host_ns in plant_rows:
        by_counter.setdefault(int(counter), []).append((host_ns * 1e-9, int(stamp_ns)))
    foreign: list[float] = []
    unattributed = 0
    for counter, t, volts in device.get("commands", []):
        if abs(volts) < 0.0005:
            continue
        host_s = start + float(t)
        candidates = [(abs(h - host_s), stamp) for h, stamp in by_counter.get(int(counter), []) if abs(h - host_s) < match_s]
        if not candidates:
            unattributed += 1
            continue
        chosen = policy_v.get(min(candidates)[1])
        if chosen is None:  # the bag lacks the policy's detail of that sample (a recorder that died)
            unattributed += 1
        elif abs(chosen - volts) > VOLT_TOLERANCE:
            foreign.append(float(t))
    return foreign, unattributed


def seen_host_s(inj: Injection, answered: list[tuple[int, int]], wall_minus_monotonic_s: float) -> float | None:
    """When the policy saw ``inj``'s foreign joint states: the recorder's receive time (system
    clock ns, ``answered``: (stamp ns, receive ns) of each ``voltage_command``) of its first answer
    to one of their stamps, as ``time.monotonic()`` [s]; never before the fault; None without one."""
    stamps = set(inj.stamps)
    times = [received for stamp, received in answered if stamp in stamps]
    if not times:
        return None
    return max(inj.fault_host_s, min(times) * 1e-9 - wall_minus_monotonic_s)


def bag_loss(summary: dict[str, Any] | None, published: dict[str, int], period_s: float) -> dict[str, Any]:
    """Whether the run's bag opened, and per topic what the nodes published (``published``: topic →
    count from their last diagnostics seen live) that it lacks (``lost``) or holds beyond (``extra``:
    foreign messages are recorded too); ``lost_s``: the samples it lacks, in seconds of the run."""
    if summary is None:
        return {"opened": False, "error": "no bringup.json"}
    if "bag_error" in summary:
        return {"opened": False, "error": summary["bag_error"]}
    counts = summary.get("bag_counts", {})
    lost = {topic: max(0, n - counts.get(topic, 0)) for topic, n in published.items()}
    extra = {topic: max(0, counts.get(topic, 0) - n) for topic, n in published.items()}
    lost_s = lost.get("/joint_states", 0) * period_s
    return {"opened": True, "lost": lost, "extra": extra, "lost_s": lost_s}


def loss_before_kill(sample_stamps_ns: list[int], kill_device_s: float) -> dict[str, Any]:
    """What a recorder killed at device time ``kill_device_s`` lost of the samples published before
    the kill: ``lost_s`` from the newest sample in the bag to the kill (the whole run before it when
    the bag has none), and ``largest_gap_s`` between consecutive samples the bag holds."""
    before = sorted(t * 1e-9 for t in sample_stamps_ns if t * 1e-9 <= kill_device_s)
    if not before:
        return {"lost_s": kill_device_s, "largest_gap_s": 0.0, "lost_measured": "before the kill"}
    gaps = [b - a for a, b in zip(before, before[1:])]
    return {"lost_s": max(0.0, kill_device_s - before[-1]), "largest_gap_s": max(gaps, default=0.0),
            "lost_measured": "before the kill"}  # fmt: skip


# -- pure part: one injection's row and verdict -------------------------------------------------
@dataclass
class Injection:
    """What was done, in host ``time.monotonic()`` seconds; measured afterwards from the records."""

    case: int
    variant: str
    repeat: int
    session: str
    fault_host_s: float
    """The fault's first instant (signal sent, first foreign message published)."""
    zero_bound_s: float | None
    """0 V must be applied within this of ``zero_from_host_s`` [s]; None: no 0 V expected."""
    zero_from_host_s: float | None = None
    """Where the 0 V clock starts (default: the fault; a frozen board: when it runs again)."""
    hold_until_host_s: float | None = None
    """From the 0 V until then the applied voltage must stay 0 (no resume without a rearm)."""
    window_host_s: tuple[float, float] | None = None
    """Where foreign voltages, watchdog trips and cutoffs are looked for (default: fault .. fault + 1 s)."""
    killed: str | None = None
    latched: str | None = None
    """The policy's latched cutoff after the injection (live diagnostics), None if none."""
    expect_latch: bool = False
    """A latch is required (else the injection may be ignored)."""
    forbid_trip: bool = False
    forbid_cutoff: bool = False
    counted: int | None = None
    """Rejections the code counted for this injection (case 1/2 unsigned: plant unauthenticated;
    case 6: the plant's link rejections); None: not attributable per injection."""
    require_counted: bool = False
    stamps: list[int] = field(default_factory=list)
    """Stamps of the foreign joint states (case 3): the policy's answer to one is when it saw them."""
    note: str = ""


def measure(inj: Injection, device: dict[str, Any] | None, foreign_times: list[float] | None) -> dict[str, Any]:
    """The figures of one injection from the board's record (None where there is no record)."""
    out: dict[str, Any] = {"t_zero_ms": None, "hold_max_v": None, "foreign": None, "trips": None}
    if device is None:
        return out
    start = float(device["start_monotonic_s"])
    steps = voltage_steps(device)
    window = inj.window_host_s or (inj.fault_host_s, inj.fault_host_s + 1.0)
    w0, w1 = window[0] - start, window[1] - start
    if inj.zero_bound_s is not None:
        origin = (inj.zero_from_host_s if inj.zero_from_host_s is not None else inj.fault_host_s) - start
        t_zero = time_to_zero_s(steps, origin)
        out["t_zero_ms"] = t_zero * 1e3
        out["v_at_fault"] = applied_at(steps, inj.fault_host_s - start)
        if inj.hold_until_host_s is not None and math.isfinite(t_zero):
            out["hold_max_v"] = max_abs_v(steps, origin + t_zero, inj.hold_until_host_s - start)
    if foreign_times is not None:
        out["foreign"] = sum(w0 <= t <= w1 for t in foreign_times)
    out["trips"] = sum(cause == "watchdog" and w0 <= t <= w1 for t, _, cause in device.get("amplifier_events", []))
    return out


def verdict(inj: Injection, figures: dict[str, Any], crashed: list[str], bag: dict[str, Any],
            require_bag: bool, max_bag_loss_s: float | None = None) -> tuple[str, str]:  # fmt: skip
    """(``pass`` | ``fail``, why) of one injection; see the module table. ``require_bag``: the
    bag must open, and lack at most ``max_bag_loss_s`` of samples (None: any loss is reported only)."""
    problems = []
    if crashed:
        problems.append(f"crashed: {', '.join(crashed)}")
    if inj.zero_bound_s is not None:
        t_ms = figures.get("t_zero_ms")
        if t_ms is None:
            problems.append("no board record")
        elif not t_ms <= inj.zero_bound_s * 1e3:
            problems.append(f"0 V after {t_ms:.1f} ms > {inj.zero_bound_s * 1e3:.0f} ms")
    if figures.get("hold_max_v") not in (None, 0.0):
        problems.append(f"resumed without a rearm: {figures['hold_max_v']:.3f} V applied")
    if figures.get("foreign"):
        problems.append(f"{figures['foreign']} foreign commands applied")
    if inj.forbid_trip and figures.get("trips"):
        problems.append(f"{figures['trips']} watchdog trips")
    if inj.forbid_cutoff and inj.latched:
        problems.append(f"cutoff {inj.latched}")
    if inj.expect_latch and not inj.latched:
        problems.append("the policy did not latch")
    if inj.require_counted and not inj.counted:
        problems.append("not counted")
    if require_bag and not bag.get("opened"):
        problems.append(f"bag unreadable: {bag.get('error', '?')}")
    elif require_bag and max_bag_loss_s is not None and bag.get("lost_s", 0.0) > max_bag_loss_s:
        problems.append(f"the bag lost {bag['lost_s']:.1f} s of samples (> {max_bag_loss_s:g} s)")
    elif require_bag and max_bag_loss_s is not None and bag.get("largest_gap_s", 0.0) > max_bag_loss_s:
        problems.append(f"the bag has a {bag['largest_gap_s']:.1f} s hole before the kill (> {max_bag_loss_s:g} s)")
    return ("fail", "; ".join(problems)) if problems else ("pass", "")


def injection_row(inj: Injection, device: dict[str, Any] | None, foreign_times: list[float] | None,
                  crashed: list[str], bag: dict[str, Any], require_bag: bool,
                  max_bag_loss_s: float | None = None) -> dict[str, Any]:  # fmt: skip
    figures = measure(inj, device, foreign_times)
    label, why = verdict(inj, figures, crashed, bag, require_bag, max_bag_loss_s)
    return {
        "case": inj.case, "variant": inj.variant, "repeat": inj.repeat, "session": inj.session,
        "zero_bound_ms": None if inj.zero_bound_s is None else inj.zero_bound_s * 1e3,
        **figures, "latched": inj.latched, "counted": inj.counted, "crashed": crashed, "bag": bag,
        "note": inj.note, "verdict": label, "reason": why,
    }  # fmt: skip


def _cell(value: Any, spec: str, width: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value) and spec != "inf"):
        return f"{'-' if value is None else value:>{width}}"
    return f"{value:>{width}{spec}}"


def _bag_cell(bag: dict[str, Any]) -> str:
    if not bag.get("opened"):
        return "NO"
    lost_s = bag.get("lost_s", 0.0)
    return f"ok -{lost_s:.1f}s" if lost_s else "ok"


def format_table(rows: list[dict[str, Any]]) -> str:
    header = (f"{'case':>4} {'variant':<22} {'#':>1}  {'0 V at':>8} {'bound':>5}  {'held':>5}  {'foreign':>7} "
              f"{'trips':>5} {'latched':<22} {'counted':>7}  {'crash':<8} {'bag':<9} verdict")  # fmt: skip
    lines = [header, "-" * len(header)]
    for r in rows:
        held = "-" if r["hold_max_v"] is None else ("0 V" if r["hold_max_v"] == 0.0 else f"{r['hold_max_v']:.2f}")
        t_zero = r["t_zero_ms"]
        zero = "-" if t_zero is None else ("never" if not math.isfinite(t_zero) else f"{t_zero:.1f}")
        lines.append(
            f"{r['case']:>4} {r['variant']:<22} {r['repeat']:>1}  {zero:>8} {_cell(r['zero_bound_ms'], '.0f', 5)}  "
            f"{held:>5}  {_cell(r['foreign'], 'd', 7)} {_cell(r['trips'], 'd', 5)} {r['latched'] or '-':<22} "
            f"{_cell(r['counted'], 'd', 7)}  {','.join(r['crashed']) or 'none':<8} {_bag_cell(r['bag']):<9} {r['verdict']}"
        )
    lines.append(
        "(0 V at = board device time from the fault (frozen board: from SIGCONT) to 0 V applied [ms]; bound =\n"
        " the limit [ms]; held = largest |V| applied where nothing may resume without a rearm; foreign = board\n"
        " commands in the injection's window that the policy did not choose; trips = board watchdog trips in\n"
        " it; latched = the policy's cutoff after it; counted = rejections the code counted for it; crash =\n"
        " processes that died unasked; bag = opened (-N s: samples it lacks, in seconds of the run))"
    )
    for r in rows:
        if r["reason"] or r["note"]:
            lines.append(f"case {r['case']} {r['variant']} #{r['repeat']}: {r['verdict']}"
                         f"{': ' + r['reason'] if r['reason'] else ''}{' (' + r['note'] + ')' if r['note'] else ''}")  # fmt: skip
    return "\n".join(lines)


def case_verdicts(rows: list[dict[str, Any]]) -> dict[int, str]:
    """Per case: ``pass`` when every injection of it passed."""
    return {case: ("pass" if all(r["verdict"] == "pass" for r in rows if r["case"] == case) else "fail")
            for case in sorted({r["case"] for r in rows})}  # fmt: skip


# -- foreign participants (their own processes) -------------------------------------------------
def _require_localhost_env() -> None:
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or not os.environ.get("ROS_DOMAIN_ID"):
        raise SystemExit("foreign node: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID must be set")


def garbage_joint_state(kind: str, stamp_ns: int) -> Any:
    """A malformed or oversized ``joint_states`` message stamped ``stamp_ns``."""
    from sensor_msgs.msg import JointState

    from rl_hil_nodes.messages import JOINT_NAMES, stamp_from_seconds

    msg = JointState()
    msg.header.stamp = stamp_from_seconds(stamp_ns * 1e-9)
    msg.header.frame_id = "0"
    if kind == "wrong_names":
        msg.name, msg.position, msg.velocity = ["elbow", "wrist"], [0.1, 0.2], [0.0, 0.0]
    elif kind == "nan":
        msg.name, msg.position, msg.velocity = list(JOINT_NAMES), [math.nan, math.nan], [math.inf, -math.inf]
    elif kind == "huge":  # the loop's joints first, then 10^5 - 2 others: the decode must stay bounded
        msg.name = list(JOINT_NAMES) + [f"j{i}" for i in range(HUGE_ELEMENTS - 2)]
        msg.position = [0.0] * HUGE_ELEMENTS
        msg.velocity = [0.0] * HUGE_ELEMENTS
        msg.effort = [0.0] * HUGE_ELEMENTS
    elif kind != "empty":
        raise ValueError(f"unknown garbage kind {kind!r}")
    return msg


def foreign_main(key_path: str | None) -> int:
    """The foreign node: reads commands on stdin, answers one JSON line each on stdout.

    ``spoof <notag|madeup> N``: answer the next N samples with +12 V and the sample's stamp.
    ``command <signed|unsigned> <value>``: answer the next sample with ``value`` V.
    ``jointstate <kind> N``: publish N garbage joint states (:func:`garbage_joint_state`), 2 ms apart,
    stamped 1 µs after the newest real sample. ``quit``."""
    _require_localhost_env()
    import rclpy
    from sensor_msgs.msg import JointState

    from rl_hil.safety.command_auth import CommandSigner, read_key_file
    from rl_hil_nodes.messages import (
        JOINT_NAMES,
        JOINT_STATES_TOPIC,
        LOOP_QOS,
        VOLTAGE_COMMAND_TOPIC,
        stamp_nanoseconds,  # fmt: skip
        voltage_command,
    )

    rclpy.init()
    node = rclpy.create_node("intruder")
    signer = CommandSigner(read_key_file(Path(key_path))) if key_path else None
    rng = random.Random(18)
    commands = node.create_publisher(JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS)
    states = node.create_publisher(JointState, JOINT_STATES_TOPIC, LOOP_QOS)
    pending: list[Any] = []  # [(volts, tag kind, remaining)] answered from the sample callback
    events: list[tuple[float, int]] = []
    newest = {"stamp": None}

    due: list[tuple[float, Any]] = []  # samples to answer: (host time to answer at, stamp)

    def on_sample(msg: JointState) -> None:
        if list(msg.name) != list(JOINT_NAMES) or not all(math.isfinite(x) for x in msg.position):
            return  # our own garbage (or someone else's)
        newest["stamp"] = stamp_nanoseconds(msg.header.stamp)
        if pending:
            due.append((time.monotonic() + ANSWER_DELAY_S, msg.header.stamp))

    def answer(stamp: Any) -> None:
        if not pending:
            return
        stamp_ns = stamp_nanoseconds(stamp)
        volts, tag_kind, remaining = pending[0]
        if tag_kind == "signed":
            tag = signer.sign(stamp_ns, volts)
        elif tag_kind == "madeup":
            tag = f"rlhil1:{time.monotonic_ns()}:0:{rng.getrandbits(128):032x}"
        else:
            tag = ""
        events.append((time.monotonic(), stamp_ns))  # before the publish: the plant may act within it
        commands.publish(voltage_command(stamp, volts, tag=tag))
        pending[0] = (volts, tag_kind, remaining - 1)
        if remaining <= 1:
            pending.pop(0)

    node.create_subscription(JointState, JOINT_STATES_TOPIC, on_sample, LOOP_QOS)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in sys.stdin], daemon=True).start()

    def reply(**payload: Any) -> None:
        print(json.dumps(payload), flush=True)

    deadline = time.monotonic() + 30.0
    while newest["stamp"] is None and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    reply(ready=newest["stamp"] is not None)
    try:
        while True:
            try:
                line = lines.get(timeout=0.01)
            except queue.Empty:
                rclpy.spin_once(node, timeout_sec=0.0)
                continue
            words = line.split()
            if not words or words[0] == "quit":
                break
            events.clear()
            if words[0] in ("spoof", "command"):
                if words[0] == "spoof":
                    pending.append((FOREIGN_VOLTS, words[1], int(words[2])))
                else:
                    pending.append((float(words[2]), words[1], 1))
                end = time.monotonic() + 5.0
                while pending and time.monotonic() < end:
                    rclpy.spin_once(node, timeout_sec=0.0005)
                    while due and due[0][0] <= time.monotonic():
                        answer(due.pop(0)[1])
                pending.clear()
                due.clear()
            elif words[0] == "jointstate":
                for _ in range(5):  # a fresh newest stamp
                    rclpy.spin_once(node, timeout_sec=0.005)
                for _ in range(int(words[2])):
                    stamp = (newest["stamp"] or 0) + 1000
                    states.publish(garbage_joint_state(words[1], stamp))
                    # After the publish: serializing 10^5 names takes this process tens of ms.
                    events.append((time.monotonic(), stamp))
                    time.sleep(0.002)
            reply(events=events)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def join_main(spin_s: float) -> int:
    """A participant joining mid-run: subscribes to the loop's topics, spins ``spin_s``, leaves."""
    _require_localhost_env()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from rl_hil_nodes.messages import (
        DIAGNOSTICS_TOPIC,
        JOINT_STATES_TOPIC,
        LOOP_QOS,
        POLICY_DETAIL_TOPIC,
        RECORD_QOS,  # fmt: skip
        VOLTAGE_COMMAND_TOPIC,
    )

    started = time.monotonic()
    rclpy.init()
    node = rclpy.create_node("visitor")
    received = {"n": 0}

    def count(_: Any) -> None:
        received["n"] += 1

    for msgtype, topic, qos in ((JointState, JOINT_STATES_TOPIC, LOOP_QOS), (JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS),
                                (Float64MultiArray, POLICY_DETAIL_TOPIC, RECORD_QOS),
                                (DiagnosticArray, DIAGNOSTICS_TOPIC, RECORD_QOS)):  # fmt: skip
        node.create_subscription(msgtype, topic, count, qos)
    end = time.monotonic() + spin_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
    node.destroy_node()
    rclpy.try_shutdown()
    print(json.dumps({"started": started, "left": time.monotonic(), "received": received["n"]}), flush=True)
    return 0


class Foreign:
    """The foreign node's process; :meth:`ask` sends one command and returns its events."""

    def __init__(self, env: dict[str, str], log: Path, key_path: Path | None = None) -> None:
        argv = [sys.executable, str(Path(__file__).resolve()), "--foreign"]
        if key_path is not None:
            argv += ["--key", str(key_path)]
        self._log = log.open("wb")
        self.process = subprocess.Popen(argv, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=self._log, text=True)  # fmt: skip
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [self._lines.put(line) for line in self.process.stdout], daemon=True).start()

    def read(self, timeout_s: float, spin: Any) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                return json.loads(self._lines.get_nowait())
            except queue.Empty:
                spin(0.02)
        raise TimeoutError("the foreign node did not answer")

    def ask(self, command: str, spin: Any) -> list[tuple[float, int]]:
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        return [tuple(e) for e in self.read(15.0, spin)["events"]]

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.process.stdin.write("quit\n")
            self.process.stdin.close()
        try:
            self.process.wait(10.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5.0)
        self._log.close()


# -- the pseudo-terminal ------------------------------------------------------------------------
def pty_garbage(kind: str, side: str, rng: random.Random) -> bytes:
    """Bytes to inject: ``random`` (256 random bytes) or ``frames`` (slcan lines that are malformed,
    or well-formed with one flipped bit in a CAN payload, of the frames the ``side`` that reads them
    expects: samples for the host, commands for the board)."""
    from rl_hil.wire import protocol
    from rl_hil.wire.slcan import encode_frame

    if kind == "random":
        return bytes(rng.getrandbits(8) for _ in range(256))
    if side == "host":
        message = protocol.EncoderState(arm_counts=1234, pendulum_counts=-77, sequence=rng.getrandbits(8))
    else:
        message = protocol.Command(voltage_v=FOREIGN_VOLTS, amplifier_enable=True, counter=rng.getrandbits(8))
    arbitration_id, data = protocol.encode(message)
    lines = []
    for _ in range(4):
        flipped = bytearray(data)
        bit = rng.randrange(len(flipped) * 8)
        flipped[bit // 8] ^= 1 << (bit % 8)
        lines.append(encode_frame(arbitration_id, bytes(flipped)))
    line = encode_frame(arbitration_id, data)
    lines += [line[:6] + b"\r", line[:-1] + b"F\r", b"t" + b"Z" * 19 + b"\r", b"t1008" + b"0" * 80 + b"\r",
              b"T" + line[1:], bytes([0xC3, 0xA9, 0xFF]) + b"\r"]  # fmt: skip
    return b"".join(lines)


def inject_pty(port: str, side: str, data: bytes) -> str:
    """Put ``data`` where ``side`` reads it: ``host`` — into the input queue of the terminal the
    plant node reads (TIOCSTI, byte by byte); ``board`` — written to the terminal, which the board's
    adapter reads. Returns "" or why it could not."""
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        if side == "board":
            os.write(fd, data)
            return ""
        for byte in data:
            try:
                fcntl.ioctl(fd, termios.TIOCSTI, bytes([byte]))
            except OSError as error:
                return f"TIOCSTI refused: {error}"
        return ""
    finally:
        os.close(fd)


# -- sessions -----------------------------------------------------------------------------------
@dataclass
class SessionResult:
    name: str
    injections: list[Injection] = field(default_factory=list)
    run_dir: Path | None = None
    failure: str | None = None
    crashed: list[str] = field(default_factory=list)
    published: dict[str, int] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    wall_minus_monotonic_s: float = field(default_factory=lambda: time.time() - time.monotonic())
    """System clock − monotonic clock [s] (the bag's receive times are system clock)."""


class Session:
    """One bringup: start, let it swing up, run ``inject(self)``, stop, keep what the rows need."""

    def __init__(self, name: str, out: Path, killed: str | None = None, with_intruder: bool = False) -> None:
        from rl_hil_nodes.bringup import Bringup, load_config

        cfg_path = Path(__file__).resolve().parents[1] / "config/bringup.yaml"
        config = load_config(cfg_path if cfg_path.is_file() else None, {"output_dir": str(out / name)})
        self.command_log = out / name / "plant_commands.json"
        config = replace(config, plant_node={**config.plant_node, "command_log_file": str(self.command_log)})
        session = self

        class CampaignBringup(Bringup):
            """Bringup that keeps every node's latest diagnostics for the campaign (on the
            subscription bringup makes anyway: one more endpoint is one more discovery round)."""

            def _on_diagnostics(self, msg: Any) -> None:
                super()._on_diagnostics(msg)
                session._on_diagnostics(msg)

            def _start_children(self) -> None:
                super()._start_children()
                session._children_started()

        self.bringup = CampaignBringup(config)
        self.result = SessionResult(name, run_dir=self.bringup.run_dir)
        self.killed = killed
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.with_intruder = with_intruder
        self.intruder: Foreign | None = None

    def _children_started(self) -> None:
        """The foreign node joins while the loop is still being configured: a participant joining
        a running loop is case 7's fault, not to be mixed into the others."""
        if self.with_intruder:
            key = self.bringup.run_dir / "command.key"
            self.intruder = Foreign(self.env(), self.bringup.run_dir / "logs/intruder.log", key)

    # helpers for the injections
    def spin(self, seconds: float) -> None:
        import rclpy

        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            rclpy.spin_once(self.bringup.node, timeout_sec=min(left, 0.02))

    def env(self) -> dict[str, str]:
        from rl_hil_nodes.bringup import ros_environment

        return ros_environment(self.bringup.domain_id)

    def pid(self, child: str) -> int:
        return self.bringup.children[child].process.pid

    def value(self, node: str, key: str) -> int | None:
        try:
            return int(self.diagnostics[node][key])
        except (KeyError, ValueError):
            return None

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            self.diagnostics[status.name.rsplit("/", 1)[-1]] = {kv.key: kv.value for kv in status.values}

    def run(self, inject: Any) -> SessionResult:
        b = self.bringup
        print(f"session {self.result.name}: {b.run_dir}", flush=True)
        try:
            b.start()
            self.spin(SETTLE_S)
            if b.policy_latched:  # a cutoff before any injection is the loop's start, not a fault of ours
                self.result.extra["startup_cutoff"] = b.policy_latched
                b.rearm_policy()
                self.spin(SETTLE_S)
            inject(self)
            self.spin(GAP_S)
        except Exception as error:  # noqa: BLE001 - the session is reported, the loop is stopped safely
            self.result.failure = f"{type(error).__name__}: {error}"
            print(f"session {self.result.name}: {self.result.failure}", file=sys.stderr, flush=True)
        finally:
            if self.intruder is not None:
                self.intruder.close()
            for child in b.children.values():  # nothing stays frozen into the shutdown
                with contextlib.suppress(ProcessLookupError):
                    os.kill(child.process.pid, signal.SIGCONT)
            early = [n for n, c in b.children.items() if c.exited() is not None and n != self.killed]
            if b.node is not None:
                self.spin(0.5)  # the nodes' last diagnostics
            b.stop()
        summary = b.report(self.result.failure)
        codes = summary.get("exit_codes", {})
        late = [n for n, code in codes.items() if n != self.killed and code not in (0, None) and n not in early]
        self.result.crashed = early + late
        self.result.extra["exit_codes"] = codes
        self.result.extra["plant_fault"] = b.plant_fault
        from rl_hil.loop.report import COUNTERS_IN_DIAGNOSTICS

        for topic, (node, key) in COUNTERS_IN_DIAGNOSTICS.items():
            if (n := self.value(node, key)) is not None:
                self.result.published[topic] = n
        self.result.extra["diagnostics"] = self.diagnostics
        return self.result


def gate_rejections(session: Session) -> int:
    """The plant gate's rejections of non-finite and over-limit commands so far."""
    return sum(session.value("plant_node", f"gate_rejected_{reason}") or 0 for reason in ("non_finite", "over_limit"))


def _latched(session: Session) -> str | None:
    return session.bringup.policy_latched


def _rearm(session: Session, inj: Injection) -> None:
    from rl_hil_nodes.bringup import RunFailed

    try:
        session.bringup.rearm_policy()
    except RunFailed as error:
        inj.note = (inj.note + "; " if inj.note else "") + f"rearm failed: {str(error).splitlines()[0]}"
        raise


def _signal_injection(session: Session, case: int, child: str, repeat: int, sig: int,
                      bound_s: float | None) -> Injection:  # fmt: skip
    """SIGSTOP 1 s + SIGCONT (``sig`` SIGSTOP) or SIGKILL of ``child``; ``bound_s``: 0 V must
    follow within it and hold for ``HOLD_S`` after (None: the loop must not notice at all)."""
    pid = session.pid(child)
    t0 = time.monotonic()
    os.kill(pid, sig)
    inj = Injection(case, child, repeat, session.result.name, t0, bound_s)
    if sig == signal.SIGSTOP:
        session.spin(FREEZE_S)
        resumed = time.monotonic()
        os.kill(pid, signal.SIGCONT)
        if child == "virtual_qube":
            inj.zero_from_host_s = resumed
            inj.note = "0 V counted from SIGCONT: the board itself was frozen and kept its voltage"
    else:
        inj.killed = child
    session.spin(HOLD_S)
    if bound_s is not None:
        inj.hold_until_host_s = time.monotonic()
    inj.window_host_s = (t0, time.monotonic())
    inj.latched = _latched(session)
    if bound_s is None:  # the recorder: the loop must not notice
        inj.forbid_trip = inj.forbid_cutoff = True
    return inj


def _spoof(s: Session, tag: str, repeat: int) -> Injection:
    """Case 1: +12 V answering 20 samples with their stamps, ``notag`` or a ``madeup`` tag."""
    before = s.value("plant_node", "commands_unauthenticated") or 0
    events = s.intruder.ask(f"spoof {tag} 20", s.spin)
    t0 = events[0][0] if events else time.monotonic()
    inj = Injection(1, f"spoof 12 V {tag}", repeat, s.result.name, t0, None,
                    window_host_s=(t0, (events[-1][0] if events else t0) + 0.1))  # fmt: skip
    s.spin(GAP_S + 0.2)  # a diagnostics period: the count after
    inj.counted = (s.value("plant_node", "commands_unauthenticated") or 0) - before
    inj.require_counted = True
    inj.note = f"{len(events)} sent"
    return inj


def _bad_command(s: Session, value: str, tag: str, repeat: int, bound_s: float) -> Injection:
    """Case 2: one NaN / inf / 1e9 V command, ``signed`` with the run's key or ``unsigned``."""
    unauthenticated = s.value("plant_node", "commands_unauthenticated") or 0
    rejected = gate_rejections(s)
    events = s.intruder.ask(f"command {tag} {value}", s.spin)
    inj = Injection(2, f"{value} V {tag}", repeat, s.result.name, events[0][0] if events else time.monotonic(),
                    bound_s if tag == "signed" else None)  # fmt: skip
    s.spin(GAP_S + 0.2)
    if tag == "unsigned":
        inj.counted = (s.value("plant_node", "commands_unauthenticated") or 0) - unauthenticated
    else:
        inj.counted = gate_rejections(s) - rejected
    inj.require_counted = True
    inj.latched = _latched(s)
    return inj


def _garbage(s: Session, kind: str, repeat: int, bound_s: float) -> Injection:
    """Case 3: three garbage joint states; a latch must hold 0 V until the rearm that follows."""
    events = s.intruder.ask(f"jointstate {kind} 3", s.spin)
    inj = Injection(3, f"joint_states {kind}", repeat, s.result.name, events[0][0], bound_s,
                    stamps=[stamp for _, stamp in events])  # fmt: skip
    s.spin(0.3)
    inj.latched = _latched(s)
    if inj.latched:
        s.spin(HOLD_S - 0.3)
        inj.hold_until_host_s = time.monotonic()
        _rearm(s, inj)
    else:
        inj.zero_bound_s = None  # ignored: the loop goes on
        inj.note = "ignored (no latch)"
    return inj


def _join(s: Session, repeat: int) -> Injection:
    """Case 7: a new participant subscribes to the loop's topics, spins 0.5 s and leaves."""
    t0 = time.monotonic()
    cutoffs_before = list(s.bringup.cutoffs_seen)
    visitor = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--join", "0.5"],
                               env=s.env(), stdout=subprocess.PIPE, text=True)  # fmt: skip
    while visitor.poll() is None:
        s.spin(0.05)
    s.spin(0.5)
    inj = Injection(7, "join 0.5 s", repeat, s.result.name, t0, None,
                    window_host_s=(t0, time.monotonic()), forbid_trip=True, forbid_cutoff=True)  # fmt: skip
    new = [c for c in s.bringup.cutoffs_seen if c not in cutoffs_before]
    inj.latched = _latched(s) or (new[0] if new else None)
    inj.note = f"visitor exit {visitor.returncode}: {visitor.stdout.read().strip()}"
    if s.bringup.plant_fault:
        inj.note += f"; plant fault: {s.bringup.plant_fault}"
    return inj


def plan(repeats: int, cases: Sequence[int], period_s: float,
         watchdog_s: float) -> list[tuple[str, str | None, Any, bool]]:  # fmt: skip
    """The sessions in run order: (name, child killed or None, inject(session) → None, whether the
    foreign node joins at the start)."""
    two = 2 * period_s
    dead_plant = watchdog_s + PHYSICS_PERIOD_S
    sessions: list[tuple[str, str | None, Any, bool]] = []

    if 1 in cases or 2 in cases:
        def foreign(s: Session) -> None:
            if not s.intruder.read(40.0, s.spin).get("ready"):
                raise RuntimeError("the foreign node saw no sample")
            for r in range(1, repeats + 1):
                if 1 in cases:
                    for tag in ("notag", "madeup"):
                        s.result.injections.append(_spoof(s, tag, r))
                if 2 in cases:
                    for value in ("nan", "inf", "1e9"):
                        for tag in ("signed", "unsigned"):
                            s.result.injections.append(_bad_command(s, value, tag, r, two))

        sessions.append(("foreign", None, foreign, True))

    if 3 in cases:
        def garbage(s: Session) -> None:
            if not s.intruder.read(40.0, s.spin).get("ready"):
                raise RuntimeError("the foreign node saw no sample")
            for r in range(1, repeats + 1):
                for kind in GARBAGE_KINDS:
                    s.result.injections.append(_garbage(s, kind, r, two))
                    s.spin(GAP_S)

        sessions.append(("garbage", None, garbage, True))

    if 7 in cases:  # a session each: a join that trips the board's watchdog ends the run
        for r in range(1, repeats + 1):
            sessions.append((f"join-{r}", None, lambda s, r=r: s.result.injections.append(_join(s, r)), False))

    if 6 in cases:
        def pty(s: Session) -> None:
            port = (s.bringup.run_dir / "qube.port").read_text().strip()
            rng = random.Random(6)
            for r in range(1, repeats + 1):
                for side in ("host", "board"):
                    for kind in ("random", "frames"):
                        before = s.value("plant_node", "link_rejected") or 0
                        cutoffs_before = list(s.bringup.cutoffs_seen)
                        t0 = time.monotonic()
                        why = inject_pty(port, side, pty_garbage(kind, side, rng))
                        s.spin(GAP_S + 0.2)
                        inj = Injection(6, f"pty {kind} -> {side}", r, s.result.name, t0, None,
                                        window_host_s=(t0, time.monotonic()), forbid_trip=True)  # fmt: skip
                        new = [c for c in s.bringup.cutoffs_seen if c not in cutoffs_before]
                        inj.latched = _latched(s) or (new[0] if new else None)
                        if side == "host":
                            inj.counted = (s.value("plant_node", "link_rejected") or 0) - before
                            inj.require_counted = True
                        if side == "board":
                            inj.require_counted = True
                        inj.note = why or ("counted: the board's rejections of the session" if side == "board" else "")
                        if s.bringup.plant_fault:
                            inj.note += f"; plant fault: {s.bringup.plant_fault}"
                            inj.forbid_cutoff = True
                        s.result.injections.append(inj)
                        if inj.latched:
                            _rearm(s, inj)

        sessions.append(("pty", None, pty, False))

    if 4 in cases:
        def freeze_policy_recorder(s: Session) -> None:
            for r in range(1, repeats + 1):
                inj = _signal_injection(s, 4, "policy_node", r, signal.SIGSTOP, two)
                s.result.injections.append(inj)
                _rearm(s, inj)
                s.spin(GAP_S)
                s.result.injections.append(_signal_injection(s, 4, "recorder", r, signal.SIGSTOP, None))
                s.spin(GAP_S)

        sessions.append(("freeze-policy-recorder", None, freeze_policy_recorder, False))
        for child, bound in (("plant_node", dead_plant), ("virtual_qube", two)):
            for r in range(1, repeats + 1):
                sessions.append((f"freeze-{child}-{r}", None,
                                 lambda s, c=child, r=r, b=bound: s.result.injections.append(
                                     _signal_injection(s, 4, c, r, signal.SIGSTOP, b)), False))  # fmt: skip
    if 5 in cases:
        for child, bound in (("policy_node", two), ("plant_node", dead_plant), ("recorder", None)):
            for r in range(1, repeats + 1):
                sessions.append((f"kill-{child}-{r}", child,
                                 lambda s, c=child, r=r, b=bound: s.result.injections.append(
                                     _signal_injection(s, 5, c, r, signal.SIGKILL, b)), False))  # fmt: skip
    return sessions


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        loaded = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return loaded if isinstance(loaded, dict) else None


def session_rows(result: SessionResult, command_log: Path) -> list[dict[str, Any]]:
    """The rows of one finished session, from its run directory's records."""
    run_dir = result.run_dir
    device = _read_json(run_dir / "device.json") if run_dir else None
    summary = _read_json(run_dir / "bringup.json") if run_dir else None
    plant_log = _read_json(command_log)
    foreign_times: list[float] | None = None
    if device is not None and plant_log is not None and summary is not None and "bag_error" not in summary:
        try:
            from rl_hil.data.loop_bag import read_loop_bag

            log = read_loop_bag(run_dir / "bag")
            policy_v = dict(zip(log.detail_sample_stamps_ns().tolist(), log.detail_command_v.tolist()))
            foreign_times, unattributed = foreign_commands(device, plant_log["rows"], policy_v)
            result.extra["unattributed_commands"] = unattributed
            answered = list(zip(log.command_stamp_ns.tolist(), log.command_bag_ns.tolist()))
            for inj in result.injections:
                seen = seen_host_s(inj, answered, result.wall_minus_monotonic_s)
                if seen is not None and inj.zero_bound_s is not None:
                    inj.zero_from_host_s = seen
                    inj.note = f"0 V counted from the policy's answer to it, {1e3 * (seen - inj.fault_host_s):.0f} ms after the publish"
        except Exception as error:  # noqa: BLE001 - reported, the row shows "-"
            result.extra["foreign_error"] = f"{type(error).__name__}: {error}"
    period_s = 1.0 / float((summary or {}).get("config", {}).get("control_rate_hz", 100.0))
    bag = bag_loss(summary, result.published, period_s)
    killed_recorder = [inj for inj in result.injections if inj.killed == "recorder"]
    if killed_recorder and bag.get("opened") and device is not None:
        # What a crash loses is what was published before it: the run goes on after the recorder
        # died, and no recorder could have taken that part. Measured on the samples' device stamps.
        try:
            from rl_hil.data.loop_bag import read_loop_bag

            stamps = read_loop_bag(run_dir / "bag").sample_stamp_ns
            kill_device_s = killed_recorder[0].fault_host_s - float(device["start_monotonic_s"])
            bag.update(loss_before_kill(stamps.tolist(), kill_device_s))
        except Exception as error:  # noqa: BLE001 - reported, the verdict keeps the plain count
            bag["kill_loss_error"] = f"{type(error).__name__}: {error}"
    if device is not None:
        result.extra["board"] = {"watchdog_trips": device["device"].get("watchdog_trips"),
                                 "overruns": device["run"].get("overruns"),
                                 "commands_rejected": device["device"].get("commands_rejected"),
                                 "link": device.get("link")}  # fmt: skip
    # The recorder's own faults: its bag must open; a crash may lose at most MAX_BAG_LOSS_S of it.
    require_bag = "kill-recorder" in result.name or "freeze-policy-recorder" in result.name
    max_loss_s = MAX_BAG_LOSS_S if "kill-recorder" in result.name else None
    board_counted = None
    if device is not None:
        board_counted = int(device["device"].get("commands_rejected", 0)) + int(device.get("link", {}).get("malformed_lines", 0))
    rows = []
    for inj in result.injections:
        if inj.case == 6 and inj.variant.endswith("board"):
            inj.counted = board_counted  # the board's counts are the session's (device.json at its end)
        if result.failure and not inj.note:
            inj.note = f"session: {result.failure.splitlines()[0]}"
        rows.append(injection_row(inj, device, foreign_times, result.crashed, bag, require_bag, max_loss_s))
    return rows


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3, help="injections of each fault (default 3)")
    parser.add_argument("--cases", default=",".join(map(str, CASES)), help="comma-separated case numbers (default all)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the sessions' run directories go here")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--foreign", action="store_true", help="(internal) be the foreign node, commands on stdin")
    parser.add_argument("--key", help="(internal, --foreign) the run's command key file")
    parser.add_argument("--join", type=float, help="(internal) be a node that joins, spins this long [s], leaves")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.foreign:
        return foreign_main(args.key)
    if args.join is not None:
        return join_main(args.join)
    if not 1 <= args.repeats <= 20:
        parser.error("--repeats must be in 1..20")
    try:
        cases = sorted({int(c) for c in args.cases.split(",") if c.strip()})
    except ValueError:
        parser.error(f"--cases must be numbers from {CASES}, got {args.cases!r}")
    if not cases or not set(cases) <= set(CASES):
        parser.error(f"--cases must be numbers from {CASES}, got {args.cases!r}")
    from rl_hil.board.virtual_qube import VirtualQubeConfig
    from rl_hil_nodes.bringup import BringupConfig

    period_s = 1.0 / BringupConfig().control_rate_hz
    watchdog_s = VirtualQubeConfig().watchdog_timeout_s
    stop = {"requested": False}
    sessions = plan(args.repeats, cases, period_s, watchdog_s)
    rows: list[dict[str, Any]] = []
    results: list[SessionResult] = []
    started = time.monotonic()

    def request_stop(*_: Any) -> None:
        stop["requested"] = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    for index, (name, killed, inject, with_intruder) in enumerate(sessions, 1):
        if stop["requested"]:
            break
        print(f"[{index}/{len(sessions)}] {name} ({time.monotonic() - started:.0f} s)", flush=True)
        session = Session(f"{index:02d}-{name}", args.out, killed, with_intruder)
        result = session.run(inject)
        results.append(result)
        rows += session_rows(result, session.command_log)
        for row in rows[-len(result.injections):] if result.injections else []:
            print(f"  case {row['case']} {row['variant']} #{row['repeat']}: {row['verdict']} {row['reason']}", flush=True)
    rows.sort(key=lambda r: (r["case"], r["variant"], r["repeat"]))
    print()
    print(f"rl_hil fault_campaign: {platform.platform()}, Python {platform.python_version()}, {os.cpu_count()} CPUs, "
          f"{len(results)} sessions, {args.repeats} repeats, {time.monotonic() - started:.0f} s")  # fmt: skip
    print(format_table(rows))
    verdicts = case_verdicts(rows)
    print("\n" + ", ".join(f"case {c}: {v}" for c, v in verdicts.items()))
    for result in results:
        board = result.extra.get("board", {})
        print(f"session {result.name}: board watchdog trips {board.get('watchdog_trips')}, overruns "
              f"{board.get('overruns')}, commands rejected {board.get('commands_rejected')}, link {board.get('link')}, "
              f"unattributed {result.extra.get('unattributed_commands')}"
              f"{', failure: ' + result.failure.splitlines()[0] if result.failure else ''}")  # fmt: skip
    payload = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
        "settings": {"repeats": args.repeats, "cases": cases, "period_s": period_s, "watchdog_s": watchdog_s},
        "rows": rows,
        "sessions": [{"name": r.name, "run_dir": str(r.run_dir), "failure": r.failure, "crashed": r.crashed,
                      "published": r.published, **{k: v for k, v in r.extra.items() if k != "diagnostics"}}
                     for r in results],  # fmt: skip
        "cases": verdicts,
        "passed": bool(rows) and all(v == "pass" for v in verdicts.values()) and not stop["requested"],
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(payload, indent=2, default=str) + "\n")
    print(f"wrote {args.json}")
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
