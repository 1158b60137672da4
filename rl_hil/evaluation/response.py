"""Validation: run any policy (``obs -> action``) on an env and measure the response.

An RL policy and a classical baseline (through :mod:`rl_hil.control.adapters`) are simulated by the
same :func:`simulate`, scored by the same metrics and drawn by the same plots, so their numbers are
comparable.

Tracking metrics (motor, step reference from y₀ to r):
| metric                 | definition                                                           |
| ---------------------- | -------------------------------------------------------------------- |
| rise_time_s            | time from 10 % to 90 % of the step y₀ → r                            |
| overshoot_pct          | max(y − r) / |r − y₀| · 100, floored at 0                            |
| settling_time_s        | last time y is outside r ± 2 % of |r − y₀|, from the start           |
| steady_state_error     | |r − mean y| over the last 10 % of the run [rad/s]                   |
| max_hold_sse           | step references: the largest |mean(r − y)| over the last 0.5 s of a hold of ≥ 2 s |
| holds_within_0.02      | the fraction of those holds within ±0.02 rad/s (``holds``: how many) |
| cumulative_cost        | Σ of the env's quadratic cost (the reward without its flag)          |
| episode_return         | Σ of the env's reward (cost and flag)                                |

Pendulum metrics:
| metric                 | definition                                                           |
| ---------------------- | -------------------------------------------------------------------- |
| time_to_upright_s      | first time from which |α| < 10° holds for ``hold_s`` (1 s) or to the end |
| upright_fraction       | fraction of samples with |α| < 10°                                   |
| held_to_end            | the final upright stretch reaches the end of the run                 |
| max_abs_theta_deg      | max |θ| [deg]; the arm limit is 150°                                 |
| max_abs_voltage_v      | max |V| applied                                                      |
| cumulative_cost, episode_return | as above                                                    |
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.plants.qube import ARM_TRAVEL_DEG, wrap_angle

UPRIGHT_ANGLE_RAD = math.radians(10.0)


@dataclass
class Trajectory:
    """One simulated run; arrays indexed by control step (``time_s[0]`` is the reset sample)."""

    time_s: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    voltages: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    """Physical signals: ``state`` (N+1, 4) for the QUBE; ``speed`` and ``reference`` for the motor."""
    terminated: bool = False


def simulate(
    env: Any,
    policy: Callable[[np.ndarray], Any],
    *,
    seed: int | None = 0,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
) -> Trajectory:
    """Reset ``env`` (seed, options), then step ``policy`` until the episode ends or ``max_steps``."""
    if hasattr(policy, "reset"):
        policy.reset()
    obs, info = env.reset(seed=seed, options=options)
    observations, actions, rewards, costs, voltages = [obs], [], [], [], []
    states = [info["state"]] if "state" in info else []
    speeds = [info["speed_rad_s"]] if "speed_rad_s" in info else []
    refs = [info["reference_rad_s"]] if "reference_rad_s" in info else []
    terminated = truncated = False
    steps = 0
    limit = max_steps if max_steps is not None else 10**7
    while not (terminated or truncated) and steps < limit:
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(np.asarray(action))
        rewards.append(reward)
        voltages.append(info["voltage_v"])
        costs.append(info["cost"])
        if "state" in info:
            states.append(info["state"])
        if "speed_rad_s" in info:
            speeds.append(info["speed_rad_s"])
            refs.append(info["reference_rad_s"])
        steps += 1
    ts = env.unwrapped.config.sample_time_s
    signals: dict[str, np.ndarray] = {}
    if states:
        signals["state"] = np.array(states)
    if speeds:
        signals["speed"] = np.array(speeds)
        signals["reference"] = np.array(refs)
    return Trajectory(
        time_s=np.arange(steps + 1) * ts,
        observations=np.array(observations),
        actions=np.array(actions),
        rewards=np.array(rewards, dtype=float),
        costs=np.array(costs, dtype=float),
        voltages=np.array(voltages, dtype=float),
        signals=signals,
        terminated=bool(terminated),
    )


def tracking_metrics(traj: Trajectory, band_fraction: float = 0.02) -> dict[str, float]:
    """Step-response metrics of a motor run (see module docstring)."""
    t = traj.time_s
    y = traj.signals["speed"]
    r = traj.signals["reference"]
    y0, target = float(y[0]), float(r[-1])
    span = target - y0
    metrics: dict[str, float] = {}
    if abs(span) > 1e-12:
        progress = (y - y0) / span
        above10 = np.nonzero(progress >= 0.1)[0]
        above90 = np.nonzero(progress >= 0.9)[0]
        metrics["rise_time_s"] = float(t[above90[0]] - t[above10[0]]) if len(above90) else math.inf
        metrics["overshoot_pct"] = max(0.0, float(np.max((y - target) * np.sign(span)) / abs(span) * 100.0))
        outside = np.nonzero(np.abs(y - target) > band_fraction * abs(span))[0]
        metrics["settling_time_s"] = (
            float(t[outside[-1] + 1])
            if len(outside) and outside[-1] + 1 < len(t)
            else (0.0 if not len(outside) else math.inf)
        )
    tail = max(1, len(y) // 10)
    metrics["steady_state_error"] = abs(target - float(np.mean(y[-tail:])))
    holds = hold_steady_state_errors(t, r, y)
    if len(holds) > 1:  # a reference with steps: the per-hold figures say more than the last one
        metrics["holds"] = float(len(holds))
        metrics["max_hold_sse"] = float(np.max(holds))
        metrics["holds_within_0.02"] = float(np.mean(holds <= 0.02))
    metrics["cumulative_cost"] = float(np.sum(traj.costs))
    metrics["episode_return"] = float(np.sum(traj.rewards))
    metrics["max_voltage_v"] = float(np.max(traj.voltages)) if len(traj.voltages) else 0.0
    return metrics


def hold_steady_state_errors(
    t: np.ndarray, reference: np.ndarray, output: np.ndarray, min_hold_s: float = 2.0, window_s: float = 0.5
) -> np.ndarray:
    """|mean(r − y)| over the last ``window_s`` of every stretch where the reference holds still for
    at least ``min_hold_s`` (a step reference's steady states; 2 s leaves the motor's 1 s settling
    time behind). Empty for a reference that never holds that long (a sine)."""
    if len(t) < 2:
        return np.zeros(0)
    dt = float(t[1] - t[0])
    changes = np.flatnonzero(np.diff(reference) != 0.0) + 1
    starts = np.concatenate([[0], changes])
    ends = np.concatenate([changes, [len(reference)]])
    window = max(1, int(round(window_s / dt)))
    errors = [
        abs(float(np.mean(reference[end - window : end] - output[end - window : end])))
        for start, end in zip(starts, ends, strict=True)
        if (end - start) * dt >= min_hold_s
    ]
    return np.array(errors)


def pendulum_metrics(traj: Trajectory, hold_s: float = 1.0) -> dict[str, float]:
    """Swing-up / balance metrics of a QUBE run (see module docstring)."""
    t = traj.time_s
    state = traj.signals["state"]
    upright = np.abs(wrap_angle(state[:, 1])) < UPRIGHT_ANGLE_RAD
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    hold = max(1, int(round(hold_s / dt))) if dt else 1
    time_to_upright = math.inf
    run = 0
    # Scan backwards keeping the length of the upright stretch that starts at i; the last
    # assignment is the earliest instant that qualifies.
    for i in range(len(upright) - 1, -1, -1):
        run = run + 1 if upright[i] else 0
        if upright[i] and (run >= hold or i + run == len(upright)):
            time_to_upright = float(t[i])
    final_stretch = 0
    for flag in upright[::-1]:
        if not flag:
            break
        final_stretch += 1
    return {
        "time_to_upright_s": time_to_upright,
        "upright_fraction": float(np.mean(upright)),
        "held_to_end": bool(final_stretch >= min(hold, len(upright)) and upright[-1]),
        "upright_from_s": float(t[len(upright) - final_stretch]) if final_stretch else math.inf,
        "max_abs_theta_deg": float(np.degrees(np.max(np.abs(state[:, 0])))),
        "max_abs_voltage_v": float(np.max(np.abs(traj.voltages))) if len(traj.voltages) else 0.0,
        "cumulative_cost": float(np.sum(traj.costs)),
        "episode_return": float(np.sum(traj.rewards)),
    }


def format_metrics(title: str, metrics: dict[str, Any]) -> str:
    width = max(len(k) for k in metrics)
    lines = [title, "-" * len(title)]
    for key, value in metrics.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"{key:<{width}}  {shown}")
    return "\n".join(lines)


def write_metrics_json(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)

    def clean(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        return value

    path.write_text(json.dumps(clean(payload), indent=2) + "\n")


def _figure(rows: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(rows, 1, figsize=(9, 2.4 * rows), sharex=True)


def plot_motor(runs: dict[str, Trajectory], path: Path, title: str = "DC motor speed") -> Path:
    """Speed vs reference and voltage for one or more runs (e.g. RL policy next to LQT)."""
    plt, fig, axes = _figure(2)
    first = next(iter(runs.values()))
    axes[0].plot(first.time_s, first.signals["reference"], "k--", lw=1, label="reference")
    for name, traj in runs.items():
        axes[0].plot(traj.time_s, traj.signals["speed"], lw=1.2, label=name)
        axes[1].step(traj.time_s[1:], traj.voltages, where="pre", lw=1, label=name)
    axes[0].set_ylabel("ω [rad/s]")
    axes[1].set_ylabel("V [V]")
    axes[1].set_xlabel("time [s]")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def plot_qube(runs: dict[str, Trajectory], path: Path, title: str = "QUBE-Servo 2") -> Path:
    """Arm and pendulum angles, voltage, with the ±10° upright band and the ±150° arm limit."""
    plt, fig, axes = _figure(3)
    for name, traj in runs.items():
        state = traj.signals["state"]
        axes[0].plot(traj.time_s, np.degrees(wrap_angle(state[:, 1])), lw=1.1, label=name)
        axes[1].plot(traj.time_s, np.degrees(state[:, 0]), lw=1.1, label=name)
        axes[2].step(traj.time_s[1:], traj.voltages, where="pre", lw=0.8, label=name)
    axes[0].axhspan(-10, 10, color="g", alpha=0.12, label="upright ±10°")
    axes[0].set_ylabel("α [deg] (0 upright)")
    axes[1].axhline(ARM_TRAVEL_DEG, color="r", ls=":", lw=1)
    axes[1].axhline(-ARM_TRAVEL_DEG, color="r", ls=":", lw=1, label="arm limit")
    axes[1].set_ylabel("θ [deg]")
    axes[2].set_ylabel("V [V]")
    axes[2].set_xlabel("time [s]")
    axes[0].legend(loc="best", fontsize=8)
    axes[1].legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(plt, fig, path)


def _save(plt: Any, fig: Any, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
