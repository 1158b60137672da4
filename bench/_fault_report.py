"""The fault campaign's judge (``bench/fault_campaign.py``): what the board applied and when, from its
own record; which of its commands the policy did not choose; what the bag lost; one injection's
figures, its verdict, and the table. Pure: no ROS, no processes."""

from __future__ import annotations

import bisect
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

VOLT_TOLERANCE = 0.0015
"""Board vs policy voltage still the same command [V]: the wire carries 1 mV steps."""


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
        candidates = [
            (abs(h - host_s), stamp) for h, stamp in by_counter.get(int(counter), []) if abs(h - host_s) < match_s
        ]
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
