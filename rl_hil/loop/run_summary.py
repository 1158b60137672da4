"""The record and the verdict of one ``rl-hil bringup`` run, without ROS.

After the run, :func:`summarize_run` reads the bag back (:func:`rl_hil.loop.report.read_run`: the
swing-up metrics, the count checks, the figure ``run.png``) and the board's record (whether the
machine held its rate: :func:`rl_hil.loop.report.machine_stalls`), and writes ``bringup.json`` in
the run directory whatever failed. :func:`judge` turns that summary into the exit status of
``rl-hil bringup``; :func:`print_summary` is what it prints. Each run has a directory of its own
(:func:`make_run_dir`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

EXIT_MACHINE_STALLED = 3
"""Exit status of a run that failed while the machine could not hold the board's rate (``machine_stalls``)."""


def make_run_dir(output_dir: Path, stamp: str | None = None) -> Path:
    """Create and return a new ``output_dir/run-<stamp>`` (default stamp: local time to the second);
    ``run-<stamp>-2``, ``-3``, … when taken. The create is atomic (mkdir without exist_ok), so two
    bringups started in the same second never share a directory (nor a board's terminal)."""
    stamp = stamp or time.strftime("%Y%m%d-%H%M%S")
    output_dir.mkdir(parents=True, exist_ok=True)
    for attempt in range(1, 1000):  # bounded: a thousand runs in one second is a bug elsewhere
        path = output_dir / (f"run-{stamp}" if attempt == 1 else f"run-{stamp}-{attempt}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"no free run directory run-{stamp}[-N] in {output_dir}")


def summarize_run(run_dir: Path, bag_path: Path, device_json: Path | None, head: dict[str, Any]) -> dict[str, Any]:
    """``head`` (what the supervisor knows: run directory, config, failure, exit codes) with the
    bag's metrics and count checks (``bag_error`` if it could not be read) and ``machine_stalls``
    (from the virtual board's ``device_json``; ``{"error": …}`` without one; None for a real board,
    which keeps no such record); written to ``run_dir/bringup.json`` even when reading fails, and
    returned."""
    from rl_hil.loop.report import machine_stalls, read_run

    summary = dict(head)
    try:
        if bag_path.is_dir():
            try:
                summary |= read_run(bag_path, run_dir / "run.png")
            except Exception as error:  # noqa: BLE001 - the record of the run is written whatever the bag holds
                summary["bag_error"] = f"{type(error).__name__}: {error}"
        else:
            summary["bag_error"] = "no bag was written"
        try:
            if device_json is None:
                summary["machine_stalls"] = {"board": "a real board: it keeps no record of its own ticks"}
            else:
                summary["machine_stalls"] = machine_stalls(json.loads(device_json.read_text())["board_stalls"])
        except Exception as error:  # noqa: BLE001 - no device record (the board never ran) is no report failure
            summary["machine_stalls"] = {"error": f"{device_json}: {type(error).__name__}: {error}"}
    finally:
        (run_dir / "bringup.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def judge(summary: dict[str, Any], expect_upright: bool) -> tuple[int, str]:
    """(exit status, message) of a finished run: 0 when it did what was asked (the loop ran, its bag
    is complete, and with ``expect_upright`` the pendulum was swung up and held with no cutoff);
    1 when it did not; :data:`EXIT_MACHINE_STALLED` when only the control failed (not upright, not
    held, a cutoff) and the board's record shows the machine could not hold the rate, so the failure
    says nothing about the policy. A failed process or a wrong record is 1 whatever the machine did."""
    metrics = summary.get("metrics", {})
    # What a slow machine can explain (the control itself) and what it cannot (a process that
    # failed, a record that is wrong): only the former is excused.
    broken, problems = [], []
    if summary.get("failure"):
        broken.append(f"the run failed: {summary['failure']}")
    if "bag_error" in summary:
        broken.append("the bag could not be read")
    elif not summary.get("counts_match", False):
        broken.append("the bag's counts do not match what the nodes published")
    if expect_upright:
        upright = metrics.get("time_to_upright_s", math.inf)
        if not math.isfinite(upright):
            problems.append("the pendulum never reached upright")
        elif not metrics.get("held_to_end"):
            problems.append(f"upright at {upright:.2f} s but not held to the end")
        if metrics.get("cutoffs"):
            problems.append(f"cutoffs: {', '.join(metrics['cutoffs'])}")
    if not problems and not broken:
        return 0, "bringup: ok"
    stalls = summary.get("machine_stalls", {})
    if not broken and stalls.get("held_rate") is False:
        return EXIT_MACHINE_STALLED, (
            f"bringup: {'; '.join(problems)} — and {stalls['message']}: this machine could not run the loop in "
            "real time during the run, so the run says nothing about the policy (try again on a quieter machine)"
        )
    return 1, f"bringup: FAILED: {'; '.join(broken + problems)}"


def print_summary(summary: dict[str, Any]) -> None:
    metrics = summary.get("metrics", {})
    if metrics:
        upright = metrics.get("time_to_upright_s", math.inf)
        print(
            f"bringup: upright at {upright:.2f} s, held to the end: {metrics.get('held_to_end')}, "
            f"max |theta| {metrics.get('max_abs_theta_deg', math.nan):.1f} deg, "
            f"cutoffs: {', '.join(metrics.get('cutoffs', [])) or 'none'}"
        )
    for line in summary.get("count_checks", []):
        print(f"  {line}")
    if "bag_error" in summary:
        print(f"bringup: the bag could not be read: {summary['bag_error']}", file=sys.stderr)
    stalls = summary.get("machine_stalls", {})
    if stalls.get("held_rate") is False:
        excused = stalls["watchdog_checks_excused"]
        print(
            f"bringup: {stalls['message']}"
            + (f"; the board's watchdog excused {excused} checks for its own stalls" if excused else ""),
            file=sys.stderr,
        )
    elif "message" in stalls:
        print(f"bringup: {stalls['message']}")
    print(f"bag: {summary['bag']}")
    if summary.get("figure"):
        print(f"figure: {summary['figure']}")
    print(f"summary: {summary['run_dir']}/bringup.json")
