"""The runs of a sweep on Ray: a local Ray on this machine by default, a cluster with ``address``.

Each run is a Ray task of one CPU (:func:`rl_hil.training.sweep.train_one`; the Trainer sets one
torch thread) that reports its episodes to a :class:`~rl_hil.training.sweep.ProgressBoard` actor,
so progress reaches the driver from any node without a shared file system. A task is never retried
(a run trained twice would not be the run its row describes). Ray is imported only here, inside
the functions, so ``import rl_hil.training.sweep`` starts nothing.

The network rule: Ray never contacts another host. Usage statistics are off
(``RAY_USAGE_STATS_ENABLED=0``, set before Ray is imported, inherited by every process it starts);
a local Ray has no dashboard and binds every port to the loopback interface. ``ray.init`` turns a
``_node_ip_address`` of 127.0.0.1 into the machine's routable address (``resolve_ip_for_localhost``),
and then its servers listen on every interface (measured with Ray 2.60: ``gcs_server`` on ``*:port``),
unless Ray's single-machine mode is on, which ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` selects (what
Ray does on macOS and Windows); :func:`start_ray` sets it and checks the node address it got.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rl_hil.training.sweep import (
    PlannedRun,
    ProgressBoard,
    ReportThrottle,
    best_run_files,
    failed_result,
    progress_text,
    train_one,
)

LOOPBACK = "127.0.0.1"
CANCEL_GRACE_S = 30.0
"""After Ctrl-C, how long the driver waits for cancelled runs to save their checkpoint and return."""


def start_ray(address: str | None, workers: int | None) -> None:
    """Connect to the cluster at ``address``, or start a local Ray of ``workers`` CPUs on loopback.

    Raises RuntimeError when a local Ray would not be on loopback (Ray imported before this call
    without the single-machine mode, or a Ray version that binds otherwise).
    """
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    if address is None and "ray" not in sys.modules:  # read once, when Ray is imported
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    import ray
    from ray._private import ray_constants

    quiet = {"log_to_driver": False, "logging_level": logging.ERROR}
    if address is not None:
        ray.init(address=address, **quiet)
        return
    if ray_constants.ENABLE_RAY_CLUSTER:
        raise RuntimeError(
            "ray was imported before the sweep could keep a local Ray on loopback; "
            "set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 before importing ray"
        )
    context = ray.init(address="local", num_cpus=workers, include_dashboard=False, _node_ip_address=LOOPBACK, **quiet)
    node_ip = context.address_info["node_ip_address"]
    if node_ip != LOOPBACK:
        ray.shutdown()
        raise RuntimeError(f"the local Ray took node address {node_ip}, not {LOOPBACK}; stopped it")


def _train_task(planned: PlannedRun, board: Any) -> dict[str, Any]:
    """The body of a run's Ray task: :func:`train_one`, episodes reported to ``board``."""
    import ray

    name = planned.run.name
    throttle = ReportThrottle()

    def report(record: dict[str, Any]) -> None:
        if throttle.due(record, time.monotonic()):
            board.report.remote(name, record)

    return train_one(planned, report, node_id=ray.get_runtime_context().get_node_id())


class ProgressLines:
    """One line per run: a tqdm bar each on a terminal, else a printed line when a run advances."""

    def __init__(self, planned: Sequence[PlannedRun], bars: bool) -> None:
        self.max_episodes = {p.run.name: p.max_episodes for p in planned}
        self.shown: dict[str, Any] = {}
        self.bars: dict[str, Any] = {}
        if bars:
            from tqdm import tqdm

            for position, p in enumerate(planned):
                self.bars[p.run.name] = tqdm(total=p.max_episodes, desc=p.run.name, position=position, unit="episode")

    def update(self, snapshot: dict[str, dict[str, Any]]) -> None:
        for name, record in snapshot.items():
            if self.shown.get(name) == record.get("episode"):
                continue
            self.shown[name] = record.get("episode")
            text = progress_text(record, self.max_episodes.get(name, 0))
            if name in self.bars:
                bar = self.bars[name]
                bar.update(record["episode"] - bar.n)
                bar.set_postfix_str(text.split(", ", 1)[-1])
            else:
                print(f"{name}: {text}", flush=True)

    def finish(self, row: dict[str, Any]) -> None:
        name = row["name"]
        if name in self.bars:
            self.bars[name].set_postfix_str(row["status"])
        else:
            print(f"{name}: {row['status']}", flush=True)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def _collect(ray: Any, ref: Any, planned: PlannedRun, timeout: float | None = None) -> dict[str, Any]:
    """A finished task's row; a task Ray could not run (worker died, cancelled) gives a row too."""
    try:
        return ray.get(ref, timeout=timeout)
    except ray.exceptions.TaskCancelledError:
        return failed_result(planned.run, "cancelled", "cancelled (Ctrl-C)")
    except ray.exceptions.GetTimeoutError:
        return failed_result(planned.run, "cancelled", f"did not stop within {CANCEL_GRACE_S:.0f} s of Ctrl-C")
    except ray.exceptions.RayError as error:
        return failed_result(planned.run, "failed", f"{type(error).__name__}: {error}")


def sweep_on_ray(
    planned: Sequence[PlannedRun],
    choose: Any,
    best_dir: Path,
    *,
    address: str | None = None,
    workers: int | None = None,
    bars: bool = False,
) -> tuple[list[dict[str, Any]], dict[str, Any] | None, dict[str, bytes], bool]:
    """Run every planned run on Ray, then bring back the files of the run ``choose(rows)`` picks
    (:func:`~rl_hil.training.sweep.best_run_files`, its export recording ``best_dir`` as its place).

    Returns (rows in plan order, the chosen row or None, its files by name — read on the node that
    trained it, so it works on a cluster; empty when that node is gone —, whether Ctrl-C interrupted
    the sweep). Ray is started by
    :func:`start_ray` and shut down before returning, also on Ctrl-C (after cancelling the runs and
    waiting up to :data:`CANCEL_GRACE_S` for them to save and return).
    """
    start_ray(address, workers)
    import ray

    try:
        board = ray.remote(num_cpus=0)(ProgressBoard).remote()
        task = ray.remote(num_cpus=1, max_retries=0)(_train_task)
        refs = {task.remote(p, board): p for p in planned}
        rows, interrupted = _gather(ray, refs, board, ProgressLines(planned, bars))
        ordered = [rows[p.run.name] for p in planned]
        chosen = None if interrupted else choose(ordered)
        files = {} if chosen is None else _fetch(ray, chosen, best_dir)
        return ordered, chosen, files, interrupted
    finally:
        ray.shutdown()


def _gather(ray: Any, refs: dict[Any, PlannedRun], board: Any, lines: ProgressLines) -> tuple[dict, bool]:
    """Wait for every task, showing progress; on Ctrl-C cancel what runs and collect what returns."""
    rows: dict[str, dict[str, Any]] = {}
    pending = dict(refs)
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=1.0)
            lines.update(ray.get(board.snapshot.remote()))
            for ref in done:
                planned = pending.pop(ref)
                rows[planned.run.name] = _collect(ray, ref, planned)
                lines.finish(rows[planned.run.name])
        return rows, False
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)
        deadline = time.monotonic() + CANCEL_GRACE_S
        for ref, planned in pending.items():
            rows[planned.run.name] = _collect(ray, ref, planned, timeout=max(0.0, deadline - time.monotonic()))
        for planned in refs.values():
            rows.setdefault(planned.run.name, failed_result(planned.run, "cancelled", "cancelled (Ctrl-C)"))
        return rows, True
    finally:
        lines.close()


def _fetch(ray: Any, row: dict[str, Any], best_dir: Path) -> dict[str, bytes]:
    """The run's files (:func:`best_run_files`), made and read by a task on the node that trained it."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    strategy = NodeAffinitySchedulingStrategy(node_id=row["node_id"], soft=False)
    reader = ray.remote(num_cpus=0, max_retries=0)(best_run_files)
    try:
        return ray.get(
            reader.options(scheduling_strategy=strategy).remote(os.path.dirname(row["checkpoint"]), best_dir)
        )
    except ray.exceptions.RayError:  # the node left, or the export failed: the rows stand, no files
        return {}


__all__ = ["ProgressLines", "start_ray", "sweep_on_ray"]
