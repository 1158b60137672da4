"""What a dataset holds, in numbers: counts, state coverage, signal ranges, cutoffs and drops
(``rl-hil dataset`` prints :func:`format_summary` of :func:`summarize` and writes it with :func:`write_json`).

Coverage and ranges are over the QUBE's states [θ, α, θ̇, α̇]; the rate maxima are the policy's
observation scales and the arm limit and upright band its reward's, read from the dataset's env
config through the env's observation declaration (:data:`rl_hil.envs.qube.QUBE_OBSERVATION`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.atomic_file import write_atomically
from rl_hil.data.transitions import DropReport, TransitionDataset
from rl_hil.envs.qube import QUBE_OBSERVATION
from rl_hil.plants.qube import wrap_angle

COVERAGE_BINS = 20
"""Bins per axis of the state-coverage grids in :func:`summarize`."""


def _range(values: np.ndarray) -> list[float] | None:
    return [float(np.min(values)), float(np.max(values))] if len(values) else None


def _coverage(x: np.ndarray, y: np.ndarray, x_limit: float, y_limit: float) -> float:
    """Fraction of the COVERAGE_BINS² grid over [−x_limit, x_limit] × [−y_limit, y_limit] visited
    (values beyond the grid count in its edge bins)."""
    if len(x) == 0:
        return 0.0
    edges = np.linspace(-1.0, 1.0, COVERAGE_BINS + 1)
    counts, _, _ = np.histogram2d(np.clip(x / x_limit, -1.0, 1.0), np.clip(y / y_limit, -1.0, 1.0), bins=[edges, edges])
    return float(np.count_nonzero(counts)) / counts.size


def summarize(dataset: TransitionDataset, report: DropReport) -> dict[str, Any]:
    """Counts, state coverage, signal ranges, cutoffs and drops of a dataset (JSON-ready).

    Coverage: fraction of a ``COVERAGE_BINS``² grid visited by the transitions' states, over
    (wrap(α) ∈ [−π, π], α̇ ∈ ±α̇_max) and (θ ∈ ±arm limit, θ̇ ∈ ±θ̇_max), the maxima being the
    policy's observation scales and the arm limit its reward's. Upright: |wrap(α)| below the
    reward's upright band (10° by default).
    """
    runtime_scales = _scales(dataset)
    states = dataset.states
    alpha = wrap_angle(states[:, 1]) if len(dataset) else np.zeros(0)
    spans = dataset.episodes()
    lengths = np.array([span.stop - span.start for span in spans])
    returns = np.array([float(np.sum(dataset.rewards[span.slice], dtype=np.float64)) for span in spans])
    band = runtime_scales["upright_band_rad"]
    return {
        "bags": list(dataset.bag_paths),
        "policy_file": dataset.policy_file,
        "env_id": dataset.env_id,
        "counts": {
            "samples_read": report.samples_read,
            "samples_kept": report.samples_kept,
            "transitions": len(dataset),
            "episodes": len(spans),
            "terminated": int(np.count_nonzero(dataset.terminated)),
            "truncated": int(np.count_nonzero(dataset.truncated)),
            "duration_s": float(np.sum(dataset.dt_s)),
        },
        "episodes": {
            "length_steps": {"min": int(lengths.min()), "median": float(np.median(lengths)), "max": int(lengths.max())}
            if len(lengths)
            else None,
            "return": {"min": float(returns.min()), "mean": float(returns.mean()), "max": float(returns.max())}
            if len(returns)
            else None,
        },
        "reward": {
            "min": float(dataset.rewards.min()),
            "mean": float(dataset.rewards.mean()),
            "max": float(dataset.rewards.max()),
        }
        if len(dataset)
        else None,
        "coverage": {
            "bins_per_axis": COVERAGE_BINS,
            "alpha_alpha_dot": _coverage(alpha, states[:, 3], math.pi, runtime_scales["alpha_dot_max_rad_s"]),
            "theta_theta_dot": _coverage(
                states[:, 0], states[:, 2], runtime_scales["arm_limit_rad"], runtime_scales["theta_dot_max_rad_s"]
            ),
            "upright_fraction": float(np.mean(np.abs(alpha) < band)) if len(alpha) else 0.0,
            "upright_band_deg": math.degrees(band),
        },
        "ranges": {
            "theta_rad": _range(states[:, 0]),
            "alpha_wrapped_rad": _range(alpha),
            "theta_dot_rad_s": _range(states[:, 2]),
            "alpha_dot_rad_s": _range(states[:, 3]),
            "command_v": _range(dataset.command_v),
            "raw_action": _range(dataset.raw_actions[np.isfinite(dataset.raw_actions)]),
        },
        "cutoffs": dict(sorted(report.cutoff_events.items())),
        "episode_ends": dict(sorted(report.episode_ends.items())),
        "dropped": dict(sorted(report.dropped.items())),
        "not_controlled": dict(sorted(report.not_controlled.items())),
        "notes": dict(sorted(report.notes.items())),
    }


def _scales(dataset: TransitionDataset) -> dict[str, float]:
    """The policy's observation scales, arm limit and upright band: its env config as the
    observation's declaration reads it (env defaults where the file gives none)."""
    config = QUBE_OBSERVATION.config(dataset.env_config)
    scales = QUBE_OBSERVATION.scales(config)
    return {
        "theta_dot_max_rad_s": float(scales.theta_dot_max_rad_s),
        "alpha_dot_max_rad_s": float(scales.alpha_dot_max_rad_s),
        "arm_limit_rad": float(config.reward.arm_limit_rad),
        "upright_band_rad": float(config.reward.upright_band_rad),
    }


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(item) for item in value]
    return value


def write_json(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` as JSON (NaN and inf as null) atomically: a temporary file, then rename."""
    text = json.dumps(_finite_or_none(payload), indent=2, allow_nan=False) + "\n"
    return write_atomically(path, lambda stream: stream.write(text), text=True)


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as a readable table (what ``rl-hil dataset`` prints)."""
    lines = [f"dataset of {len(summary['bags'])} bag(s) for {summary['policy_file']} ({summary['env_id']})"]

    def row(name: str, value: Any) -> None:
        lines.append(f"  {name:<34} {value}")

    def fmt_range(values: list[float] | None, unit: str) -> str:
        return "-" if values is None else f"{values[0]:+.3f} .. {values[1]:+.3f} {unit}"

    lines.append("counts")
    for key, value in summary["counts"].items():
        row(key, f"{value:.2f}" if isinstance(value, float) else value)
    episodes = summary["episodes"]
    if episodes["length_steps"]:
        lengths, returns = episodes["length_steps"], episodes["return"]
        row("episode length [steps] min/med/max", f"{lengths['min']} / {lengths['median']:g} / {lengths['max']}")
        row("episode return min/mean/max", f"{returns['min']:.2f} / {returns['mean']:.2f} / {returns['max']:.2f}")
    if summary["reward"]:
        reward = summary["reward"]
        row("reward per step min/mean/max", f"{reward['min']:.3f} / {reward['mean']:.3f} / {reward['max']:.3f}")
    coverage = summary["coverage"]
    lines.append(f"coverage ({coverage['bins_per_axis']}×{coverage['bins_per_axis']} bins visited)")
    row("(wrap α, α̇)", f"{coverage['alpha_alpha_dot']:.1%}")
    row("(θ, θ̇)", f"{coverage['theta_theta_dot']:.1%}")
    row(f"upright (|α| < {coverage['upright_band_deg']:g}°)", f"{coverage['upright_fraction']:.1%} of transitions")
    lines.append("ranges")
    units = {
        "theta_rad": "rad",
        "alpha_wrapped_rad": "rad",
        "theta_dot_rad_s": "rad/s",
        "alpha_dot_rad_s": "rad/s",
        "command_v": "V",
        "raw_action": "",
    }
    for key, values in summary["ranges"].items():
        row(key, fmt_range(values, units.get(key, "")))
    for title in ("cutoffs", "episode_ends", "dropped", "not_controlled", "notes"):
        lines.append(title.replace("_", " "))
        counts = summary[title]
        if not counts:
            row("(none)", "")
        for reason, count in counts.items():
            row(reason, count)
    return "\n".join(lines)


__all__ = ["COVERAGE_BINS", "format_summary", "summarize", "write_json"]
