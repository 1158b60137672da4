"""``rl-hil bringup`` run after run, each next to the machine's floor: when a run fails, was it the machine?

    python bench/bringup_repeat.py [--runs 10] [--duration 20] [--busy 0] [--out DIR] [--json PATH]

Runs the project's console script (``rl-hil`` next to this Python: the venv's) as
``rl-hil bringup --duration D --out DIR/run-NN --expect-upright`` (as ``make run``) N times in a row; bringup draws its own ROS domain id
and keeps discovery on this host. ``--busy K`` starts K ``python -c 'while 1: pass'`` processes for
the whole series (competing for the cores with the loop; killed after the last run). During each run
this process runs a :class:`rl_hil.loop.timing_floor.TimingFloor` (1 ms, at the policy node's SCHED_FIFO
priority, the lowest of the loop's real-time threads) and otherwise only waits on the child, so the
probe sees the machine, not this bench.

Per run, the table shows: exit code; upright (the swing-up reached upright at ``t`` s, and held it
to the end or not); the policy's cutoffs; the board's figures from its ``device.json`` when it wrote
one (overruns: ticks served over a physics step late; its tick jitter max; watchdog trips); the floor
over the run (p99 and max wake-up lateness, the longest stall of the whole machine as this thread
saw it, and when, from the run's start); and a verdict:

| verdict | when                                                                                  |
| ------- | ------------------------------------------------------------------------------------- |
| pass    | exit code 0, upright reached and held to the end, no cutoff                          |
| excused | not a pass, but the floor saw the machine stall longer than the board's watchdog     |
|         | (50 ms: longer than that, no host could have kept the board's amplifier on) during   |
|         | the run, and the run's summary (``machine_stalls`` in bringup.json) says the machine  |
|         | could not hold the rate. Both are needed: a stall the loop rode through excuses      |
|         | nothing                                                                               |
| fail    | anything else (also a failing run whose bringup.json has no ``machine_stalls``)      |

The table is printed and the JSON written before the exit code: 0 when no run failed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import yaml

from bench._harness import load_average, machine_info, machine_line, read_json, write_json
from rl_hil.board.virtual_qube import VirtualQubeConfig
from rl_hil.loop.timing_floor import TimingFloor

DEFAULT_JSON = Path("out/bench/bringup_repeat.json")
DEFAULT_OUT = Path("out/bench/bringup_repeat")
FLOOR_PERIOD_S = 1e-3
"""The probe's period [s]: the period the machine's floor is quoted at (issue 18)."""
CHILD_GRACE_S = 240.0
"""How long a run may take beyond its duration (start-up, shutdown, the bag's read-back) before it
is stopped (SIGINT, bringup's own safe shutdown; killed 60 s later) [s]."""
BUSY_CODE = "while 1: pass"


# -- pure parts: one run's row, its verdict, the table ---------------------------------------------
def machine_stalls_reported(summary: dict[str, Any] | None) -> bool | None:
    """Whether the run's summary says the machine could not hold the rate: its ``machine_stalls``
    (``rl_hil.loop.report.machine_stalls``) has ``held_rate`` false. None when the summary has no
    such verdict (no summary, or the board's record was missing): then nothing can be excused."""
    if not summary or not isinstance(summary.get("machine_stalls"), dict):
        return None
    held = summary["machine_stalls"].get("held_rate")
    return None if held is None else not held


def board_figures(device: dict[str, Any] | None) -> dict[str, Any]:
    """The board's overrun figures from its device.json (empty when it wrote none)."""
    if not device:
        return {}
    run = device.get("run", {})
    counters = device.get("device", {})
    return {
        "overruns": run.get("overruns"),
        "jitter_p99_ms": run["jitter_p99_us"] / 1e3 if "jitter_p99_us" in run else None,
        "jitter_max_ms": run["jitter_max_us"] / 1e3 if "jitter_max_us" in run else None,
        "watchdog_trips": counters.get("watchdog_trips"),
        "watchdog_tripped": device.get("watchdog_tripped"),
        "realtime_scheduling": device.get("realtime_scheduling"),
    }


def verdict(exit_code: int | None, summary: dict[str, Any] | None, floor: dict[str, Any] | None,
            watchdog_s: float) -> tuple[str, str]:  # fmt: skip
    """(``pass`` | ``fail`` | ``excused``, why) of one run; see the module table."""
    problems = []
    if exit_code != 0:
        problems.append(f"exit code {exit_code}")
    if summary is None:
        problems.append("no bringup.json")
    else:
        metrics = summary.get("metrics", {})
        if summary.get("failure"):
            problems.append(str(summary["failure"]).splitlines()[0])
        if not math.isfinite(metrics.get("time_to_upright_s", math.inf)):
            problems.append("never upright")
        elif not metrics.get("held_to_end"):
            problems.append("not held to the end")
        if metrics.get("cutoffs"):
            problems.append(f"cutoffs {', '.join(metrics['cutoffs'])}")
    if not problems:
        return "pass", ""
    why = "; ".join(problems)
    longest_ms = (floor or {}).get("longest_stall_ms", math.nan)
    stalled = math.isfinite(longest_ms) and longest_ms > watchdog_s * 1e3
    reported = machine_stalls_reported(summary)
    if stalled and reported:
        return "excused", f"{why}; the machine stalled {longest_ms:.0f} ms (> the {watchdog_s * 1e3:.0f} ms watchdog)"
    if stalled:
        said = "has no machine_stalls" if reported is None else "does not say the machine could not hold the rate"
        return "fail", f"{why}; the machine stalled {longest_ms:.0f} ms, but bringup.json {said}"
    return "fail", why


def run_row(index: int, exit_code: int | None, summary: dict[str, Any] | None, device: dict[str, Any] | None,
            floor: dict[str, Any] | None, watchdog_s: float) -> dict[str, Any]:  # fmt: skip
    """The table's and the JSON's row of run ``index`` (bringup.json ``summary``, device.json
    ``device``, the floor's ``FloorResult.as_dict()``; each None when missing)."""
    metrics = (summary or {}).get("metrics", {})
    label, why = verdict(exit_code, summary, floor, watchdog_s)
    return {
        "run": index,
        "exit_code": exit_code,
        "run_dir": (summary or {}).get("run_dir"),
        "failure": (summary or {}).get("failure"),
        "time_to_upright_s": metrics.get("time_to_upright_s", math.inf),
        "held_to_end": bool(metrics.get("held_to_end", False)),
        "cutoffs": list(metrics.get("cutoffs", [])),
        "counts_match": (summary or {}).get("counts_match"),
        "board": board_figures(device),
        "watchdog_s": watchdog_s,
        "floor": floor,
        "machine_stalls": (summary or {}).get("machine_stalls"),
        "verdict": label,
        "reason": why,
    }


def _cell(value: Any, spec: str, width: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return f"{'-':>{width}}"
    return f"{value:>{width}{spec}}"


def format_table(rows: list[dict[str, Any]]) -> str:
    header = (
        f"{'run':>3} {'exit':>4}  {'upright':>14}  {'cutoffs':<16} {'brd ovr':>7} {'jit max':>7} {'wd':>2}  "
        f"{'floor p99':>9} {'max':>7} {'stall':>7} {'at':>6}  {'stalls?':>7}  verdict"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        upright = "never"
        if math.isfinite(r["time_to_upright_s"]):
            upright = f"{r['time_to_upright_s']:.2f} s / {'held' if r['held_to_end'] else 'lost'}"
        board, floor = r["board"], r["floor"] or {}
        at = math.nan
        if floor.get("periods"):
            at = floor["longest_stall_at_s"] - floor["started_monotonic_s"]
        reported = machine_stalls_reported({"machine_stalls": r["machine_stalls"]})
        lines.append(
            f"{r['run']:>3} {_cell(r['exit_code'], 'd', 4)}  {upright:>14}  {', '.join(r['cutoffs']) or 'none':<16} "
            f"{_cell(board.get('overruns'), 'd', 7)} {_cell(board.get('jitter_max_ms'), '.2f', 7)} "
            f"{_cell(board.get('watchdog_trips'), 'd', 2)}  {_cell(floor.get('p99_ms'), '.3f', 9)} "
            f"{_cell(floor.get('max_ms'), '.2f', 7)} {_cell(floor.get('longest_stall_ms'), '.1f', 7)} "
            f"{_cell(at, '.1f', 6)}  {'-' if reported is None else 'yes' if reported else 'no':>7}  {r['verdict']}"
        )
    lines.append(
        "(upright = time to upright [s] / held to the end or lost; brd ovr = board ticks served over a physics\n"
        " step late, jit max = its worst tick lateness [ms], wd = its watchdog trips (device.json); floor = wake-up\n"
        " lateness [ms] of a 1 ms SCHED_FIFO thread in this process during the run, stall = the longest time it\n"
        " was due and not run [ms], at = when [s from the run's start]; stalls? = bringup.json's machine_stalls\n"
        " says the machine could not hold the rate (- = no such field))"
    )
    for r in rows:
        if r["reason"]:
            lines.append(f"run {r['run']}: {r['verdict']}: {r['reason']}")
        floor = r["floor"] or {}
        for stall in floor.get("stalls", []):
            if stall["duration_ms"] > r["watchdog_s"] * 1e3:
                at = stall["start_monotonic_s"] - floor["started_monotonic_s"]
                lines.append(f"run {r['run']}: the whole machine stalled {stall['duration_ms']:.0f} ms at {at:.1f} s")
    return "\n".join(lines)


def count_verdicts(rows: list[dict[str, Any]]) -> dict[str, int]:
    return {label: sum(r["verdict"] == label for r in rows) for label in ("pass", "fail", "excused")}


# -- the runs --------------------------------------------------------------------------------------
def rl_hil_command() -> Path:
    """The project's console script of this interpreter's environment (the venv's ``rl-hil``)."""
    return Path(sys.executable).parent / "rl-hil"


def start_busy(count: int) -> list[subprocess.Popen]:
    return [
        subprocess.Popen([sys.executable, "-c", BUSY_CODE], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        for _ in range(count)
    ]


def stop_busy(processes: list[subprocess.Popen]) -> None:
    for process in processes:
        process.terminate()
    for process in processes:
        try:
            process.wait(5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5.0)


def watchdog_of(run_dir: Path | None) -> float:
    """The board's watchdog [s]: its device.yaml's ``watchdog_timeout_s`` if set, else the default."""
    default = VirtualQubeConfig().watchdog_timeout_s
    if run_dir is None:
        return default
    try:
        device = yaml.safe_load((run_dir / "device.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return default
    value = device.get("watchdog_timeout_s", default) if isinstance(device, dict) else default
    return float(value) if isinstance(value, (int, float)) and value > 0 else default


def run_once(index: int, duration_s: float, out: Path, floor_priority: int) -> dict[str, Any]:
    """One ``rl-hil bringup`` with the floor probe alongside; returns its row."""
    out.mkdir(parents=True, exist_ok=True)
    argv = [str(rl_hil_command()), "bringup", "--duration", f"{duration_s:g}", "--out", str(out), "--expect-upright"]
    floor = TimingFloor(period_s=FLOOR_PERIOD_S, priority=floor_priority)
    load_before = load_average()
    with (out / "bringup.log").open("wb") as log:
        floor.start()
        child = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            exit_code = child.wait(duration_s + CHILD_GRACE_S)
        except subprocess.TimeoutExpired:
            child.send_signal(signal.SIGINT)  # bringup's own safe shutdown
            try:
                exit_code = child.wait(60.0)
            except subprocess.TimeoutExpired:
                child.kill()
                exit_code = child.wait(5.0)
        finally:
            result = floor.stop()
    runs = sorted(out.glob("run-*/bringup.json"), key=lambda p: p.stat().st_mtime)
    run_dir = runs[-1].parent if runs else None
    summary = read_json(runs[-1]) if runs else None
    device = read_json(run_dir / "device.json") if run_dir else None
    row = run_row(index, exit_code, summary, device, result.as_dict(), watchdog_of(run_dir))
    row["log"] = str(out / "bringup.log")
    row["load_before"], row["load_after"] = load_before, load_average()
    return row


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10, help="how many bringup runs (default 10)")
    parser.add_argument("--duration", type=float, default=20.0, help="controlled run of each [s] (default 20)")
    parser.add_argument("--busy", type=int, default=0, help="busy-loop processes competing for the cores")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the runs' directories go here")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument(
        "--floor-priority", type=int, help="SCHED_FIFO priority of the floor probe (default: the policy node's)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 1 <= args.runs <= 1000:
        parser.error("--runs must be in 1..1000")
    if not (math.isfinite(args.duration) and 0 < args.duration <= 600):
        parser.error("--duration must be in (0, 600] s")
    if not 0 <= args.busy <= 64:
        parser.error("--busy must be in 0..64")
    if args.floor_priority is not None and not 0 <= args.floor_priority <= 99:
        parser.error("--floor-priority must be in 0..99")
    if not rl_hil_command().is_file():
        parser.error(f"{rl_hil_command()} not found: run this with the project's venv Python")
    floor_priority = args.floor_priority
    if floor_priority is None:
        from rl_hil_nodes.policy_node import EXECUTOR_PRIORITY

        floor_priority = EXECUTOR_PRIORITY
    rows = []
    busy = start_busy(args.busy)
    try:
        for index in range(1, args.runs + 1):
            print(f"run {index}/{args.runs}: rl-hil bringup --duration {args.duration:g} "
                  f"(busy {args.busy}, load {load_average()}) ...", flush=True)  # fmt: skip
            rows.append(run_once(index, args.duration, args.out / f"run-{index:02d}", floor_priority))
            print(f"  -> {rows[-1]['verdict']} {rows[-1]['reason']}", flush=True)
    finally:
        stop_busy(busy)
    print()
    info = machine_info()
    print(machine_line("bringup_repeat", info, f"{args.runs} runs of {args.duration:g} s",
                       f"{args.busy} busy processes", f"floor at priority {floor_priority}"))  # fmt: skip
    print(format_table(rows))
    counts = count_verdicts(rows)
    print(f"\n{counts['pass']} pass, {counts['fail']} fail, {counts['excused']} excused")
    payload = {
        "machine": info,
        "settings": {"runs": args.runs, "duration_s": args.duration, "busy": args.busy,
                     "floor_period_s": FLOOR_PERIOD_S, "floor_priority": floor_priority},  # fmt: skip
        "rows": rows,
        "counts": counts,
        "passed": counts["fail"] == 0,
    }
    write_json(args.json, payload, default=float)
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
