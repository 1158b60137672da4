"""The one harness of the benchmarks: machine info, timing, percentiles, the PASS/FAIL lines, JSON.

Every benchmark in ``bench/`` (and every experiment in ``experiments/``) prints a header line naming
the machine (:func:`machine_line`), a table of its own, its targets as ``PASS``/``FAIL`` lines
(:func:`check_lines`), and writes one JSON file (:func:`write_json`) before it returns its exit code
(0 when every target passed). Timing: :func:`timed_loop` for rates, :func:`load_average` for what else
the machine was doing; latencies are summarized by :func:`percentiles` in milliseconds.

A script imports it as ``bench._harness`` with the repository root on ``sys.path`` (the scripts
put it there first, so they also run without an install).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
"""The repository root (models/, config/ are read from it)."""

Check = tuple[str, "bool | None"]
"""One target: (what was checked, with the figures; passed, or None when it could not be decided)."""


# -- the machine ---------------------------------------------------------------------------------
def machine_info(**versions: str | None) -> dict[str, Any]:
    """What a figure was measured on: platform, Python, CPUs (``cpu_count``; ``cpus`` is the same
    number under the key the latency benches always wrote; ``cpu_usable``: this process's affinity),
    the nice value, and the library ``versions`` the caller names (e.g. ``numpy=np.__version__``)."""
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "cpu_count": os.cpu_count(),
        "cpus": os.cpu_count(),
        "cpu_usable": usable,
        "nice": os.nice(0),
        **versions,
    }


def machine_line(benchmark: str, info: Mapping[str, Any], *details: str, versions: Sequence[str] = ()) -> str:
    """``rl_hil <benchmark>: <platform>, Python <v>[, <lib> <v>...], <n> CPUs[ (<u> usable)][, details]``;
    ``versions``: keys of ``info`` to show (an underscore shows as a hyphen)."""
    cpus = f"{info['cpu_count']} CPUs"
    if info.get("cpu_usable") not in (None, info["cpu_count"]):
        cpus += f" ({info['cpu_usable']} usable)"
    parts = [info["platform"], f"Python {info['python']}"]
    parts += [f"{key.replace('_', '-')} {info.get(key)}" for key in versions]
    return f"rl_hil {benchmark}: " + ", ".join([*parts, cpus, *details])


def load_average() -> list[float]:
    """The 1, 5 and 15 min load averages, to 2 decimals: other work on the machine, the first suspect
    of a slow or missed figure."""
    return [round(x, 2) for x in os.getloadavg()]


def utc_now() -> str:
    """The time of a report, ISO 8601 UTC to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


# -- timing and statistics -------------------------------------------------------------------------
@dataclass
class Run:
    """One timed loop: ``steps`` calls in ``seconds`` of wall time."""

    steps: int
    seconds: float

    @property
    def rate(self) -> float:
        """Calls per second (0 for an empty loop)."""
        return self.steps / self.seconds if self.seconds > 0 else 0.0


def timed_loop(step: Callable[[int], None], seconds: float, max_steps: int, check_every: int = 1) -> Run:
    """Call ``step(i)`` until ``seconds`` of wall time or ``max_steps`` calls, whichever first.

    The clock (``time.perf_counter``) is read every ``check_every`` calls, so the loop overruns its
    budget by at most that many calls.
    """
    if seconds <= 0 or max_steps < 1 or check_every < 1:
        raise ValueError("seconds > 0, max_steps >= 1 and check_every >= 1 are required")
    perf = time.perf_counter
    t0 = perf()
    deadline = t0 + seconds
    i = 0
    while i < max_steps:
        step(i)
        i += 1
        if i % check_every == 0 and perf() >= deadline:
            break
    return Run(steps=i, seconds=perf() - t0)


def percentiles(values_s: Sequence[float]) -> dict[str, float]:
    """n, p50, p99 and max of ``values_s`` [s], in ms (NaN when there are none)."""
    v = np.asarray(values_s, dtype=float) * 1e3
    if v.size == 0:
        return {"n": 0, "p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    return {
        "n": int(v.size),
        "p50_ms": float(np.percentile(v, 50)),
        "p99_ms": float(np.percentile(v, 99)),
        "max_ms": float(v.max()),
    }


# -- targets ---------------------------------------------------------------------------------------
def verdict_word(passed: bool | None) -> str:
    """``PASS``, ``FAIL``, or ``n/a `` for a target that could not be decided (four characters each)."""
    return {True: "PASS", False: "FAIL", None: "n/a "}[passed]


def check_lines(checks: Iterable[Check], indent: str = "") -> str:
    """One ``PASS  what`` / ``FAIL  what`` line per target."""
    return "\n".join(f"{indent}{verdict_word(ok)}  {text}" for text, ok in checks)


def checks_json(checks: Iterable[Check]) -> list[dict[str, Any]]:
    """The targets as the JSON's ``targets``: ``[{"check": what, "pass": passed}, ...]``."""
    return [{"check": text, "pass": ok} for text, ok in checks]


def all_passed(checks: Iterable[Check]) -> bool:
    """Every target passed (an undecided one does not)."""
    return all(ok is True for _, ok in checks)


# -- the report ------------------------------------------------------------------------------------
def write_json(path: Path, payload: Any, *, default: Callable[[Any], Any] | None = None, **dump: Any) -> None:
    """Write ``payload`` (indented, one trailing newline) to ``path``, its folder made, and say so; all
    or nothing (a bench stopped while writing keeps the last whole file)."""
    from rl_hil.atomic_file import write_atomically

    text = json.dumps(payload, indent=2, default=default, **dump) + "\n"
    path = write_atomically(path, lambda stream: stream.write(text), text=True)
    print(f"wrote {path}")


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None when it is missing, unreadable or not an object (a run
    that died before writing it)."""
    try:
        loaded = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return loaded if isinstance(loaded, dict) else None


# -- the command line ------------------------------------------------------------------------------
def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def record_crash(report: dict[str, Any], where: str, error: BaseException, case: object, keep: int = 10) -> None:
    """Count an exception that escaped the code under test in ``report["crashes"]`` and keep the first
    ``keep`` in ``report["crash_examples"]`` (where, the error, the case's repr cut to 300 characters)."""
    report["crashes"] += 1
    examples = report["crash_examples"]
    if len(examples) < keep:
        examples.append({"where": where, "error": f"{type(error).__name__}: {error}", "case": repr(case)[:300]})
