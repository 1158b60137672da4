"""Closed-loop latency of the ROS 2 loop: device sample → that sample's command applied at the device.

    python bench/loop_latency.py [--seconds 60] [--rates 100 500 1000] [--json PATH] [--keep-runs DIR]

For each rate the whole loop runs as ``rl-hil bringup`` runs it (``rl_hil_nodes.bringup.Bringup``):
the virtual QUBE as its own process behind an emulated USB–CAN adapter on a pseudo-terminal, with
its sample rate (``state_rate_hz``) = the control rate; the plant node on that terminal (slcan);
the policy node running the shipped swing-up actor; the recorder writing the bag (it is part of
bringup, so it is part of the measurement: it takes every message of the loop). For 500 and
1000 Hz the actor file is copied with ``sample_time_s`` = 1 / rate (the policy node checks it);
the pendulum then does what a 100 Hz actor does at that rate, which does not matter here. The
policy node's cutoffs are widened (``BENCH_POLICY_PARAMETERS``) so the actor keeps running on a
loaded machine: a latched cutoff would still answer every sample, with 0 V, and the JSON says
which cutoffs (if any) latched. The plant node keeps its shipped parameters.

Measured, all in device time (the board's clock; the sample stamp is the board's sample time):

| figure          | definition                                                                      |
| --------------- | ------------------------------------------------------------------------------- |
| latency         | the board took the sample (its stamp, ``DeviceSample.device_time_s``) → the     |
|                 | board latched the policy command answering it (the board's command log)        |
| missed periods  | samples in the window whose policy command the board never applied (lost     |
|                 | samples, lost commands, commands the plant gate refused as stale, only the     |
|                 | plant's own 0 V): control periods the policy did not control                   |
| late            | answered samples whose command was applied after the next sample was taken    |
|                 | (latency > period): pipelined, not missed; reported next to the latency        |
| board-stalled   | missed samples the board itself sent only together with the next one: its     |
| (``brd``)       | real-time thread was held up a sample period (``board_stalled``; the board     |
|                 | logs every tick it served over a step late). The host answers the newest       |
|                 | sample it has, so such a period is lost before the loop sees it               |

The join: the plant node's ``command_log_file`` has one row per write (kind, answered stamp, HAL
command number, 8-bit counter, host time); the board's ``--log-commands`` log has (8-bit counter,
latch time, volts) per valid command, in order. Unwrapping the board's counters from its first
command gives the HAL's command number, so rows and latches meet by number (the 8-bit counter is
checked too). The window runs from the first answered sample to the end of the supervised run
(before shutdown starts); latencies are of samples in that window.

The machine's floor, measured in the same run (``rl_hil.loop.timing_floor``): a thread of this bench at
the policy node's SCHED_FIFO priority (the lowest of the loop's real-time threads) sleeps to
deadlines at the loop's period for ``FLOOR_ALONE_S`` right before each rate's loop starts, and
records how late it woke (``floor``); with ``--floor-during`` the same probe runs through the
supervised run too (``floor_during``, the ``during`` column), where it shows the machine and the
loop's own load together (the board, plant and policy threads run at and above its priority on two
cores) and adds load of its own at the policy's priority (a Python thread waking every period),
so it is off by default. On this
VM an idle machine already wakes such a thread p99 ≈ 3 ms late at 1 ms in its slow phases, so each
target is stated against the floor measured alone in its own run: 500 Hz latency p99 ≤ floor p99 + 1.5 ms and no missed period
beyond the floor's; 1000 Hz p99 ≤ floor p99 + 2 ms and ≤ 0.1 % missed beyond the floor's, where
the floor's missed share is its share of periods woken more than a period late (a thread at the
loop's priority could not have answered those in time). On a machine with no floor the targets are
the original absolute ones. The missed-period targets are judged on the loop's misses (all missed −
board-stalled, board-stalled only when the board ran at its real-time priority, above the loop's
threads; the pass line prints both). A board-stalled sample has no latency; its successor's, from its stamp, carries
the rest of the stall. The table is printed and the JSON written before the exit code (1 if a target
fails, or a run failed). The load average (``os.getloadavg``) before and after each run is in
both: other work on the machine is the first suspect of a miss. So is the host: ``cpu spread``
(``cpu_speed``) is the slowest CPU's time for one fixed workload over the fastest's, before and
after each run; on this VM one virtual CPU sometimes runs about 1.5× slower for minutes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import numpy as np

from bench._harness import (
    REPO,
    all_passed,
    check_lines,
    checks_json,
    load_average,
    machine_info,
    machine_line,
    percentiles,
    write_json,
)
from rl_hil.loop.timing_floor import TimingFloor
from rl_hil.wire.protocol import TIMESTAMP_WRAP_US

DEFAULT_JSON = Path("out/bench/loop_latency.json")
DEFAULT_POLICY = REPO / "models/ddpg_qube/policy.npz"
DEFAULT_DOMAIN_ID = 190
"""First ROS_DOMAIN_ID of the runs; rate i runs in this + i (this bench's range is 190-199)."""
MAX_DOMAIN_ID = 232
"""Largest ROS_DOMAIN_ID DDS's port mapping allows."""

FLOOR_ALONE_S = 5.0
"""How long the machine's floor is measured alone before each rate's run [s]."""

TARGETS = {500.0: (1.5, 0.0), 1000.0: (2.0, 0.001)}
"""rate [Hz] → (p99 latency limit above the floor's p99 [ms], largest fraction of missed periods
above the floor's share of periods woken more than a period late)."""

BENCH_POLICY_PARAMETERS = {
    "arm_limit_deg": 180.0,
    "voltage_band_v": 24.0,
    "max_sample_gap_s": 1.0,
    "deadline_s": 1.0,
    "hard_deadline_s": 1.0,
}
"""Policy-node cutoffs widened for the bench: the actor keeps running (the bench measures the
latency and the missed periods itself; a deadline or stale cutoff would only hide them behind 0 V)."""

WRAP_S = TIMESTAMP_WRAP_US * 1e-6
"""The 24-bit device time stamp wraps every 16.8 s; the host unwraps it from its first sample, so
a stamp and the board's own time may differ by a multiple of this."""

ACCEPTED = 0
"""``CommandLog.KINDS`` index of a policy command the plant's gate accepted (nodes/plant_node.py)."""


# -- pure parts: the join, the missed periods ---------------------------------------
def board_latches(board_log: Sequence[Sequence[float]]) -> dict[int, tuple[float, float]]:
    """Command number → (latch time [s, board clock], volts) from the board's log.

    The log has one entry per valid command, in order: (8-bit counter, latch time, volts, ...);
    only the first three fields are read. Numbers are the counters unwrapped from 0, so the
    device's first command (counter 1) is number 1, as the HAL counts ``commands_sent``; a gap of
    lost or rejected commands (fewer than 256 in a row) is skipped over correctly.
    """
    latches: dict[int, tuple[float, float]] = {}
    number, previous = 0, 0
    for entry in board_log:
        counter, latch_s, volts = int(entry[0]), float(entry[1]), float(entry[2])
        number += (counter - previous) % 256
        previous = counter
        latches[number] = (latch_s, volts)
    return latches


def _unwrap_latency(latch_s: float, stamp_s: float) -> float:
    """latch − stamp with the stamp's multiple of the 24-bit wrap removed (latencies are ≪ 8 s)."""
    delta = latch_s - stamp_s
    return delta - WRAP_S * round(delta / WRAP_S)


def join_commands(plant_rows: Sequence[Sequence[int]], board_log: Sequence[Sequence[float]]) -> dict[str, Any]:
    """Meet the plant's writes with the board's latches by command number.

    ``plant_rows``: (kind, stamp_ns, number, counter, host_ns) per write (``CommandLog``).
    Returns ``answers``: stamp_ns → (latency [s], volts) of the first accepted policy command
    latched for that sample; ``offset_s``: board time − stamp time (a multiple of the wrap, from
    the first pair); and counts: ``accepted``, ``rejected``, ``zeros`` written by the plant,
    ``unlatched`` accepted writes the board never logged (lost or refused), ``counter_mismatch``
    rows whose 8-bit counter is not their number's (the join would be wrong: must be 0).
    """
    latches = board_latches(board_log)
    answers: dict[int, tuple[float, float]] = {}
    counts = {"accepted": 0, "rejected": 0, "zeros": 0, "unlatched": 0, "counter_mismatch": 0}
    offset_s = math.nan
    for row in plant_rows:
        kind, stamp_ns, number, counter = row[:4]
        if number & 0xFF != counter:
            counts["counter_mismatch"] += 1
        if kind != ACCEPTED:
            counts["rejected" if kind == 1 else "zeros"] += 1
            continue
        counts["accepted"] += 1
        latch = latches.get(number)
        if latch is None:
            counts["unlatched"] += 1
            continue
        latch_s, volts = latch
        stamp_s = stamp_ns * 1e-9
        latency = _unwrap_latency(latch_s, stamp_s)
        if math.isnan(offset_s):
            offset_s = latch_s - stamp_s - latency
        if stamp_ns not in answers:  # the gate refuses a second answer; keep the first anyway
            answers[stamp_ns] = (latency, volts)
    return {"answers": answers, "offset_s": offset_s, **counts}


def missed_periods(
    answers: dict[int, tuple[float, float]], period_s: float, window_end_stamp_s: float
) -> dict[str, Any]:
    """Samples in the window whose policy command the board never applied.

    The board takes a sample every ``period_s`` on a fixed grid; the window holds the grid's
    samples from the first answered one up to the last one whose whole period ends by
    ``window_end_stamp_s`` (in stamp time). Every sample in the window without an applied answer
    (lost sample, lost command, refused by the plant's gate, only the plant's own 0 V) is a missed
    period: the issue's targets allow a 2 ms p99 at 1 kHz with 0.1 % missed, so a command may be
    applied after the next sample was taken (``late``, counted apart) without missing its period.
    Returns the window's ``samples``, ``answered``, ``on_time`` (latency < period), ``late``,
    ``missed``, ``missed_fraction``, ``latencies_s`` (answered samples in the window) and
    ``missed_stamps_s`` (the stamps the missed samples had or would have had).
    """
    if not answers:
        return {"samples": 0, "answered": 0, "on_time": 0, "late": 0, "missed": 0, "missed_fraction": math.nan,
                "latencies_s": [], "missed_stamps_s": []}  # fmt: skip
    first_ns = min(answers)
    first_s = first_ns * 1e-9
    # Stamps are whole µs (k·period rounded), so a grid index is the rounded quotient.
    samples = max(0, math.floor((window_end_stamp_s - period_s - first_s) / period_s + 1e-6) + 1)
    latencies, on_time, answered_indices = [], 0, set()
    for stamp_ns, (latency, _volts) in answers.items():
        index = round((stamp_ns - first_ns) * 1e-9 / period_s)
        if index >= samples:
            continue
        latencies.append(latency)
        answered_indices.add(index)
        on_time += latency < period_s
    missed = samples - len(latencies)
    missed_stamps = [first_s + k * period_s for k in range(samples) if k not in answered_indices] if missed else []
    return {
        "samples": samples,
        "answered": len(latencies),
        "on_time": on_time,
        "late": len(latencies) - on_time,
        "missed": missed,
        "missed_fraction": missed / samples if samples else math.nan,
        "latencies_s": latencies,
        "missed_stamps_s": missed_stamps,
    }


def board_stalled(missed_board_s: Sequence[float], overrun_ticks: Sequence[Sequence[float]], period_s: float) -> int:
    """How many missed samples (board times [s]) the board itself sent only with the next one.

    ``overrun_ticks``: the board's (due time [s], lateness [s]) of each tick it served more than
    one physics step late (``RunStats.overrun_ticks``). Serving a tick due at d at d + late, it
    takes every sample due in [d, d + late] at once and writes them in one go; a sample due at s
    with s + period ≤ d + late left together with its successor, and the host, which answers the
    newest sample it has, had no way to answer it. Such a period is the board's (the stand-in for
    hardware was not running), not the loop's: counted apart, never hidden. Only meaningful when the
    board ran at its real-time priority, above every thread of the loop (``analyse`` checks):
    under normal scheduling the loop itself can hold the board up.
    """
    tolerance = 1e-6  # a stamp is its tick's time rounded to whole µs; none where it would excuse more
    return sum(
        any(due - tolerance <= s and s + period_s <= due + late for due, late in overrun_ticks) for s in missed_board_s
    )


def analyse(
    plant_log: dict[str, Any], device_stats: dict[str, Any], rate_hz: float, window_end_monotonic_s: float
) -> dict[str, Any]:
    """Latency and missed periods of one run from the plant's command log (``rows``, ``dropped``)
    and the board's stats (``commands``, ``start_monotonic_s``); the window ends at
    ``window_end_monotonic_s`` (time.monotonic, the same clock as the board's start)."""
    joined = join_commands(plant_log["rows"], device_stats["commands"])
    period = 1.0 / rate_hz
    end_board_s = window_end_monotonic_s - device_stats["start_monotonic_s"]
    offset = joined["offset_s"] if math.isfinite(joined["offset_s"]) else 0.0
    missed = missed_periods(joined["answers"], period, end_board_s - offset)
    latencies = missed.pop("latencies_s")
    missed_board_s = [stamp + offset for stamp in missed.pop("missed_stamps_s")]
    # A board without its SCHED_FIFO (refused) can be held up by the loop's own threads: then
    # every miss is the loop's.
    board_realtime = bool(device_stats.get("realtime_scheduling", False))
    stalled = board_stalled(missed_board_s, device_stats.get("overrun_ticks", []), period) if board_realtime else 0
    volts = [v for _, v in joined["answers"].values()]
    return {
        "latency": percentiles(latencies),
        **missed,
        "missed_board_stalled": stalled,
        "missed_by_loop": missed["missed"] - stalled,
        "missed_board_times_s": missed_board_s[:100],
        "board_overrun_ticks": len(device_stats.get("overrun_ticks", [])),
        "board_realtime": board_realtime,
        "answered_nonzero_fraction": float(np.mean(np.abs(volts) > 0.0)) if volts else math.nan,
        "join": {k: v for k, v in joined.items() if k not in ("answers",)},
        "plant_log_rows": len(plant_log["rows"]),
        "plant_log_dropped": plant_log.get("dropped", 0),
    }


# -- running the loop ----------------------------------------------------------------------------
def policy_for_rate(source: Path, rate_hz: float, directory: Path) -> Path:
    """``source`` if its sample time is 1 / ``rate_hz``, else a copy in ``directory`` with
    ``sample_time_s`` (and ``env_config_resolved.sample_time_s``) set to it."""
    with np.load(source, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    header = json.loads(str(arrays["header"][()]))
    period = 1.0 / rate_hz
    if math.isclose(float(header["sample_time_s"]), period, rel_tol=1e-9):
        return source
    header["sample_time_s"] = period
    header.setdefault("env_config_resolved", {})["sample_time_s"] = period
    arrays["header"] = np.array(json.dumps(header))
    target = directory / f"{source.stem}_{rate_hz:g}hz.npz"
    directory.mkdir(parents=True, exist_ok=True)
    with open(target, "wb") as handle:
        np.savez(handle, **arrays)
    return target


def _fixed_work() -> int:
    total = 0
    for i in range(20_000):  # about 1 ms of pure Python on this machine
        total += i * i
    return total


def cpu_speed(repeats: int = 60, rest_s: float = 0.002) -> dict[str, Any]:
    """Time one fixed pure-Python workload on each CPU this process may use (pinned there in turn).

    A rest between repeats lets the CPU go idle, as it does between the loop's samples. On this VM
    the host sometimes runs one virtual CPU about 1.5× slower than the other for minutes (no steal
    time shows in /proc/stat): seen as a 500 Hz run whose every stage on that CPU took longer. The
    figure says which runs met such a phase; it changes nothing in the run. Returns the p50 time
    [µs] per CPU and the slowest p50 over the fastest.
    """
    allowed = sorted(os.sched_getaffinity(0))
    per_cpu: dict[str, float] = {}
    try:
        for cpu in allowed:
            try:
                os.sched_setaffinity(0, {cpu})
            except OSError:  # the CPU went away (cpuset change, hotplug): no figure for it
                per_cpu[str(cpu)] = math.nan
                continue
            times = []
            for _ in range(repeats):  # bounded: repeats × (≈1 ms + rest)
                start = time.perf_counter()
                _fixed_work()
                times.append(time.perf_counter() - start)
                time.sleep(rest_s)
            per_cpu[str(cpu)] = round(float(np.median(times)) * 1e6, 1)
    finally:
        try:
            os.sched_setaffinity(0, allowed)
        except OSError:  # some CPU went away: every CPU, as the kernel keeps only the usable ones
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))  # (bringup's children inherit it)
    values = [v for v in per_cpu.values() if math.isfinite(v)]
    return {"p50_us": per_cpu, "slowest_over_fastest": round(max(values) / min(values), 3) if values else math.nan}


def run_rate(
    rate_hz: float, seconds: float, domain_id: int, run_root: Path, policy: Path, record: bool = True,
    floor_during: bool = False,
) -> dict[str, Any]:
    """One bringup run at ``rate_hz`` for ``seconds`` of controlled run, with the machine's floor
    (``floor``: a :class:`TimingFloor` at the loop's period and the policy node's priority over the
    supervised run, while this process only waits on rclpy); returns the row."""
    from rl_hil_nodes.bringup import Bringup, BringupConfig, RunFailed
    from rl_hil_nodes.policy_node import EXECUTOR_PRIORITY

    out = run_root / f"{rate_hz:g}hz"
    out.mkdir(parents=True, exist_ok=True)
    plant_log_path = out / "plant_commands.json"
    config = BringupConfig(
        duration_s=seconds,
        control_rate_hz=rate_hz,
        policy_file=str(policy_for_rate(policy, rate_hz, out)),
        plant_node={"command_log_file": str(plant_log_path)},
        policy_node=dict(BENCH_POLICY_PARAMETERS),
        output_dir=str(out),
        domain_id=domain_id,
        record=record,
    )
    bringup = Bringup(config)
    load_before = load_average()
    speed_before = cpu_speed()
    failure: str | None = None
    window_end = math.nan
    # The machine's floor alone, just before the loop: what any thread at the loop's priority gets
    # here now. With ``floor_during`` it is measured through the run as well, where it also shows
    # the loop's own load (the board, plant and policy threads run at and above that priority on two
    # cores) and adds its own: a Python thread at the policy's priority waking every period.
    alone = TimingFloor(period_s=1.0 / rate_hz, priority=EXECUTOR_PRIORITY)
    alone.start()
    time.sleep(FLOOR_ALONE_S)
    floor_alone = alone.stop()
    floor = TimingFloor(period_s=1.0 / rate_hz, priority=EXECUTOR_PRIORITY)
    try:
        bringup.start()
        if floor_during:
            floor.start()
        bringup.supervise(seconds)
    except RunFailed as error:
        failure = str(error)
    finally:
        window_end = time.monotonic()  # shutdown (the policy's last 0 V, the plant's zeros) is outside
        floor_result = floor.stop() if floor.running else None
        bringup.stop()
    load_after = load_average()
    speed_after = cpu_speed()
    row: dict[str, Any] = {
        "rate_hz": rate_hz,
        "recorder": record,
        "seconds": seconds,
        "domain_id": domain_id,
        "failure": failure,
        "load_before": load_before,
        "load_after": load_after,
        "cpu_speed_before": speed_before,
        "cpu_speed_after": speed_after,
        "cutoffs": list(bringup.cutoffs_seen),
        "floor": floor_alone.as_dict(),
        "floor_during": floor_result.as_dict() if floor_result is not None else None,
        "run_dir": str(bringup.run_dir),
        "exit_codes": {name: child.process.returncode for name, child in bringup.children.items()},
    }
    device_path = bringup.run_dir / "device.json"
    try:
        device = json.loads(device_path.read_text())
        plant_log = json.loads(plant_log_path.read_text())
    except (OSError, ValueError) as error:
        row["failure"] = failure or f"no logs to join: {type(error).__name__}: {error}"
        return row
    row |= analyse(plant_log, device, rate_hz, window_end)
    row["device_run"] = device["run"]
    row["device_realtime_scheduling"] = device.get("realtime_scheduling", False)
    row["device_watchdog_tripped"] = device.get("watchdog_tripped")
    row["device_counters"] = device.get("device", {})
    return row


# -- report --------------------------------------------------------------------------------------
def format_table(rows: list[dict[str, Any]]) -> str:
    header = (
        f"{'rate':>5}  {'p50':>7} {'p99':>7} {'max':>8}  {'samples':>7} {'late':>6} {'missed':>6} {'missed%':>7} {'brd':>3}  "
        f"{'lost':>4} {'rej':>4} {'zeros':>5}  {'dev jit p99':>11}  {'floor p99':>9} {'max':>7} {'>T%':>6} {'during':>7}  "
        f"{'load 1m':>11}  {'cpu spread':>10}  cutoffs"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        if "latency" not in r:
            spread = ""
            if "cpu_speed_before" in r:
                before, after = r["cpu_speed_before"], r["cpu_speed_after"]
                spread = f" (cpu spread {before['slowest_over_fastest']:.2f}/{after['slowest_over_fastest']:.2f})"
            lines.append(f"{r['rate_hz']:>5.0f}  run failed: {r['failure']}{spread}")
            continue
        lat, join = r["latency"], r["join"]
        load = f"{r['load_before'][0]:.2f}->{r['load_after'][0]:.2f}"
        spread = "-"
        if "cpu_speed_before" in r:
            spread = f"{r['cpu_speed_before']['slowest_over_fastest']:.2f}/{r['cpu_speed_after']['slowest_over_fastest']:.2f}"
        lines.append(
            f"{r['rate_hz']:>5.0f}  {lat['p50_ms']:>7.3f} {lat['p99_ms']:>7.3f} {lat['max_ms']:>8.3f}  "
            f"{r['samples']:>7d} {r['late']:>6d} {r['missed']:>6d} {100 * r['missed_fraction']:>6.3f}% {r['missed_board_stalled']:>3d}  "
            f"{join['unlatched']:>4d} {join['rejected']:>4d} {join['zeros']:>5d}  "
            f"{r['device_run']['jitter_p99_us'] / 1e3:>8.3f} ms  {_floor_cells(r.get('floor'))} {_during_cell(r.get('floor_during'))}  "
            f"{load:>11}  {spread:>10}  {', '.join(r['cutoffs']) or 'none'}"
            + (f"  (failed: {r['failure']})" if r["failure"] else "")
        )
    lines.append(
        "(ms, device time; latency = board took the sample → board latched the policy command answering it;\n"
        " late = applied after the next sample was taken; missed = a sample whose policy command the board never\n"
        " applied; brd = of those, samples the board itself sent only with the next one (it stalled a period);\n"
        " lost = accepted commands the board never\n"
        " latched; rej = commands the plant gate refused; zeros = the plant's own 0 V writes;\n"
        " floor = this machine's wake-up lateness of a thread at the loop's priority and period, alone just before\n"
        " the run (during = its p99 through the run: the machine with the loop on it)\n"
        " (rl_hil.loop.timing_floor); >T% = its share of periods woken more than a period late;\n"
        " cpu spread = slowest CPU's time for a fixed workload over the fastest's, before/after the run)"
    )
    return "\n".join(lines)


def _during_cell(floor: dict[str, Any] | None) -> str:
    """The floor's p99 during the run [ms] (the machine with the loop on it), or a dash."""
    return f"{floor['p99_ms']:>7.2f}" if floor and floor.get("periods") else f"{'-':>7}"


def _floor_cells(floor: dict[str, Any] | None) -> str:
    """floor p99, max [ms] and share of periods over a period late [%], or dashes (not measured)."""
    if not floor or not floor.get("periods"):
        return f"{'-':>9} {'-':>7} {'-':>6}"
    return f"{floor['p99_ms']:>9.3f} {floor['max_ms']:>7.2f} {100 * floor['late_over_period_fraction']:>5.2f}%"


def floor_allowance(row: dict[str, Any]) -> tuple[float, float, str]:
    """(floor p99 [ms], floor's share of periods woken over a period late, how it reads) of a row;
    (0, 0, ...) when the run has no floor: the targets are then the absolute ones."""
    floor = row.get("floor")
    if not floor or not floor.get("periods") or not math.isfinite(floor.get("p99_ms", math.nan)):
        return 0.0, 0.0, "floor (not measured)"
    return float(floor["p99_ms"]), float(floor["late_over_period_fraction"]), "floor"


def check_targets(rows: list[dict[str, Any]]) -> list[tuple[str, bool]]:
    results = []
    for r in rows:
        rate = r["rate_hz"]
        if r.get("failure") or "latency" not in r:
            results.append((f"{rate:.0f} Hz run completed ({r.get('failure')})", False))
            continue
        if r["join"]["counter_mismatch"]:
            results.append((f"{rate:.0f} Hz plant/board join consistent", False))
        if rate not in TARGETS:
            continue
        p99_limit, missed_limit = TARGETS[rate]
        floor_p99, floor_missed, floor_name = floor_allowance(r)
        p99 = r["latency"]["p99_ms"]
        results.append(
            (
                f"{rate:.0f} Hz latency p99 {p99:.3f} ms <= {floor_name} p99 {floor_p99:.3f} ms + {p99_limit} ms",
                p99 <= floor_p99 + p99_limit,
            )
        )
        # The target is the loop's: a period the board itself stalled through (it sent that sample
        # only with the next one) is shown next to it, not counted against the loop.
        by_loop = r["missed_by_loop"]
        fraction = by_loop / r["samples"] if r["samples"] else math.nan
        results.append(
            (
                f"{rate:.0f} Hz missed periods by the loop {by_loop} ({100 * fraction:.3f} %) <= {floor_name} "
                f"{100 * floor_missed:.3f} % (woken over a period late) + {100 * missed_limit:g} %"
                f" (all missed {r['missed']}, the board stalled on {r['missed_board_stalled']}"
                f"{'' if r.get('board_realtime', True) else '; the board had no real-time priority: none excused'})",
                fraction <= floor_missed + missed_limit,
            )
        )
    return results


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0, help="controlled run per rate [s]")
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0, 1000.0])
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--policy", type=Path, default=DEFAULT_POLICY, help="exported actor (default: shipped)")
    parser.add_argument("--domain-id", type=int, default=DEFAULT_DOMAIN_ID, help="ROS_DOMAIN_ID of the first run")
    parser.add_argument("--keep-runs", type=Path, help="keep the run directories (bags, logs) here")
    parser.add_argument("--no-recorder", action="store_true", help="the loop alone, without the recorder process")
    parser.add_argument(
        "--floor-during",
        action="store_true",
        help="run the floor probe through each run too (the 'during' column; it loads the loop's priority itself)",
    )
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 600:
        parser.error("--seconds must be in (0, 600]")
    for rate in args.rates:
        if not (1.0 <= rate <= 1000.0 and (1000.0 / rate).is_integer()):
            parser.error(f"--rates: {rate:g} Hz must divide the board's 1 kHz physics rate (1..1000 Hz)")
    if not 0 <= args.domain_id <= MAX_DOMAIN_ID - len(args.rates) + 1:
        parser.error(f"--domain-id: the runs use domain-id .. domain-id + len(rates) - 1, within 0..{MAX_DOMAIN_ID}")
    run_root = args.keep_runs or Path(tempfile.mkdtemp(prefix="rl_hil_loop_latency_"))
    rows = []
    try:
        for i, rate in enumerate(args.rates):
            print(f"measuring the loop at {rate:.0f} Hz for {args.seconds:g} s (load {load_average()}) ...", flush=True)
            rows.append(run_rate(rate, args.seconds, args.domain_id + i, run_root, args.policy, not args.no_recorder,
                                 args.floor_during))  # fmt: skip
    finally:
        if args.keep_runs is None:
            shutil.rmtree(run_root, ignore_errors=True)
    print()
    info = machine_info()
    print(machine_line("loop_latency", info))
    print(format_table(rows))
    targets = check_targets(rows)
    print()
    print(check_lines(targets))
    payload = {
        "machine": info,
        "policy_parameters": BENCH_POLICY_PARAMETERS,
        "rows": rows,
        "targets": checks_json(targets),
        "passed": all_passed(targets),
    }
    print()
    write_json(args.json, payload, default=float)
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
