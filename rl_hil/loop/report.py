"""What a closed-loop run did, from its log: the swing-up metrics and the figure of ``rl-hil bringup``.

Input is plain arrays (read from the rosbag2 bag by the caller), all on the device clock:

| array              | shape   | content                                                             |
| ------------------ | ------- | ------------------------------------------------------------------- |
| ``sample_time_s``  | (N,)    | stamp of each ``joint_states`` sample [s], increasing                |
| ``states``         | (N, 4)  | [θ, α, θ̇, α̇] of each sample (rad, rad/s; α = 0 upright)            |
| ``command_time_s`` | (M,)    | stamp of the sample each ``voltage_command`` answers [s]             |
| ``command_v``      | (M,)    | the commanded voltage [V]                                           |
| ``cutoff_time_s``  | (K,)    | sample stamps at which the policy reported a cutoff [s]             |
| ``cutoff_reasons`` | (K,)    | the cutoff names (``rl_hil.safety.CUTOFF_REASONS``)                  |

The metrics are :func:`rl_hil.evaluation.response.pendulum_metrics` (the ones simulation validation reports),
on the samples from the first one the policy answered, with time counted from it; each sample's
voltage is the command that answered it (0 V for a sample no command answered).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.evaluation.response import Trajectory, pendulum_metrics


@dataclass
class LoopRecord:
    sample_time_s: np.ndarray
    states: np.ndarray
    command_time_s: np.ndarray
    command_v: np.ndarray
    cutoff_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cutoff_reasons: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sample_time_s = np.asarray(self.sample_time_s, dtype=float).reshape(-1)
        self.states = np.asarray(self.states, dtype=float).reshape(-1, 4)
        self.command_time_s = np.asarray(self.command_time_s, dtype=float).reshape(-1)
        self.command_v = np.asarray(self.command_v, dtype=float).reshape(-1)
        self.cutoff_time_s = np.asarray(self.cutoff_time_s, dtype=float).reshape(-1)
        if len(self.states) != len(self.sample_time_s):
            raise ValueError(f"{len(self.sample_time_s)} sample stamps but {len(self.states)} states")
        if len(self.command_v) != len(self.command_time_s):
            raise ValueError(f"{len(self.command_time_s)} command stamps but {len(self.command_v)} voltages")
        if len(self.cutoff_reasons) != len(self.cutoff_time_s):
            raise ValueError(f"{len(self.cutoff_time_s)} cutoff stamps but {len(self.cutoff_reasons)} reasons")

    def voltage_per_sample(self) -> np.ndarray:
        """The voltage commanded for each sample (the last command stamped with it; 0 V if none)."""
        volts = np.zeros(len(self.sample_time_s))
        if len(self.command_time_s) == 0 or len(self.sample_time_s) == 0:
            return volts
        index = np.searchsorted(self.sample_time_s, self.command_time_s)
        # a command answers the sample with exactly its stamp; anything else answers no sample
        hit = (index < len(self.sample_time_s)) & (
            np.abs(self.sample_time_s[np.minimum(index, len(self.sample_time_s) - 1)] - self.command_time_s) < 1e-6
        )
        volts[index[hit]] = self.command_v[hit]
        return volts

    def answered_from_s(self) -> float:
        """Stamp of the first sample a command answered (the start of the controlled run) [s]."""
        return float(self.command_time_s.min()) if len(self.command_time_s) else math.inf


def loop_trajectory(record: LoopRecord, start_s: float | None = None) -> Trajectory:
    """The run as a :class:`rl_hil.evaluation.response.Trajectory` from ``start_s`` (default: the first answered sample)."""
    start = record.answered_from_s() if start_s is None else start_s
    keep = record.sample_time_s >= start - 1e-9
    t = record.sample_time_s[keep] - start
    volts = record.voltage_per_sample()[keep]
    n = len(t)
    return Trajectory(
        time_s=t,
        observations=np.zeros((n, 0)),
        actions=volts[:, None],
        rewards=np.zeros(n),
        costs=np.zeros(n),
        voltages=volts,
        signals={"state": record.states[keep]},
    )


def loop_metrics(record: LoopRecord, hold_s: float = 1.0) -> dict[str, Any]:
    """pendulum_metrics of the controlled part of the run, plus its counts and cutoffs."""
    traj = loop_trajectory(record)
    metrics: dict[str, Any] = {"samples": int(len(record.sample_time_s)), "commands": int(len(record.command_v))}
    if len(traj.time_s) < 2:
        return {**metrics, "controlled_s": 0.0, "time_to_upright_s": math.inf, "held_to_end": False}
    metrics["controlled_s"] = float(traj.time_s[-1])
    metrics |= pendulum_metrics(traj, hold_s=hold_s)
    for key in ("cumulative_cost", "episode_return"):  # no reward model on the rig
        metrics.pop(key, None)
    metrics["cutoffs"] = sorted(set(record.cutoff_reasons))
    return metrics


def plot_loop(record: LoopRecord, path: Path, title: str = "closed loop") -> Path:
    """θ and α [deg], the commanded voltage [V] and cutoff marks against device time; PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    start = record.answered_from_s()
    origin = start if math.isfinite(start) else (record.sample_time_s[0] if len(record.sample_time_s) else 0.0)
    t = record.sample_time_s - origin
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    theta, alpha = np.degrees(record.states[:, 0]), np.degrees(np.angle(np.exp(1j * record.states[:, 1])))
    axes[0].plot(t, theta, lw=1)
    axes[0].axhline(150, color="r", ls=":", lw=0.8)
    axes[0].axhline(-150, color="r", ls=":", lw=0.8)
    axes[0].set_ylabel("arm θ [deg]")
    axes[1].plot(t, alpha, lw=1)
    for y in (-10, 10):
        axes[1].axhline(y, color="g", ls=":", lw=0.8)
    axes[1].set_ylabel("pendulum α [deg]\n(0 upright)")
    axes[2].step(record.command_time_s - origin, record.command_v, where="post", lw=1)
    axes[2].set_ylabel("command [V]")
    axes[2].set_xlabel("time from the first answered sample [s] (device clock)")
    for ct, reason in zip(record.cutoff_time_s, record.cutoff_reasons):
        for ax in axes:
            ax.axvline(ct - origin, color="r", lw=1)
        axes[2].annotate(reason, (ct - origin, 0), color="r", fontsize=8, rotation=90, va="bottom")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- from a bag ----------------------------------------------------------------------------------

COUNTERS_IN_DIAGNOSTICS = {
    "/joint_states": ("plant_node", "samples_published"),
    "/voltage_command": ("policy_node", "commands_published"),
    "/policy/detail": ("policy_node", "details_published"),
}
"""Topic → (node, diagnostics key) of the counter the node keeps of what it published there."""


USABLE_SAMPLE_PROBLEMS = ("", "malformed_sequence")
"""Sample problems (:class:`rl_hil.data.loop_bag.LoopLog` ``sample_problem``) that leave its state
usable: a ``frame_id`` that is no integer says nothing about θ and α."""


def record_from_bag(path: Path) -> tuple[LoopRecord, dict[str, dict[str, str]], dict[str, int]]:
    """The run in a bag (docs/ros2.md topics), the last diagnostics values of each node, and the
    messages left out per topic because they are malformed (or, for samples, not usable: no
    decodable message, joints not the loop's, arrays of the wrong length, a non-finite state).

    The loop topics are read by :func:`rl_hil.data.loop_bag.read_loop_bag`, which refuses a bag
    that is not one (:class:`rl_hil.data.loop_bag.LoopBagError`, a ValueError) and counts single
    malformed messages; a malformed diagnostics message is counted here. Samples are put in stamp
    order (the recorder takes them in arrival order)."""
    from rl_hil.data.loop_bag import read_loop_bag
    from rl_hil.safety import CUTOFF_REASONS

    log = read_loop_bag(path)
    malformed = dict(log.malformed)
    usable = np.array([problem in USABLE_SAMPLE_PROBLEMS for problem in log.sample_problem], dtype=bool)
    malformed["/joint_states"] = int(np.count_nonzero(~usable))
    sample_t = log.sample_stamp_ns[usable] * 1e-9
    order = np.argsort(sample_t, kind="stable")
    cutoff_t: list[float] = []
    cutoff_names: list[str] = []
    for stamp_s, code in zip(log.detail_stamp_s, log.detail_cutoff_code):
        if 1 <= code <= len(CUTOFF_REASONS) and (not cutoff_names or cutoff_names[-1] != CUTOFF_REASONS[code - 1]):
            cutoff_t.append(float(stamp_s))
            cutoff_names.append(CUTOFF_REASONS[code - 1])
    record = LoopRecord(
        sample_time_s=sample_t[order],
        states=log.sample_states[usable][order],
        command_time_s=log.command_stamp_ns * 1e-9,
        command_v=log.command_v,
        cutoff_time_s=np.asarray(cutoff_t),
        cutoff_reasons=cutoff_names,
    )
    diagnostics, malformed["/diagnostics"] = _last_diagnostics(path)
    return record, diagnostics, malformed


def _last_diagnostics(path: Path) -> tuple[dict[str, dict[str, str]], int]:
    """The last key/values of each status name on ``/diagnostics`` (none if the topic is absent),
    and how many of its messages were malformed (left out)."""
    from rosbags.typesys import Stores, get_typestore

    from rl_hil.bag.reader import deserialize, read_raw

    typestore = get_typestore(Stores.ROS2_JAZZY)
    last: dict[str, dict[str, str]] = {}
    malformed = 0
    try:
        messages = list(read_raw(path, ["/diagnostics"]))
    except KeyError:  # no such topic in the bag
        return last, 0
    for message in messages:
        try:
            msg = deserialize(typestore, message.message, "diagnostic_msgs/msg/DiagnosticArray")
            statuses = {str(status.name): {str(kv.key): str(kv.value) for kv in status.values} for status in msg.status}
        except Exception:  # noqa: BLE001 - one bad message is counted, not fatal
            malformed += 1
            continue
        last |= statuses
    return last, malformed


def count_checks(counts: dict[str, int], diagnostics: dict[str, dict[str, str]]) -> tuple[bool, list[str]]:
    """Does the bag hold every message the nodes say they published? (all checks, and a line each)"""
    ok, lines = True, []
    for topic, (node, key) in COUNTERS_IN_DIAGNOSTICS.items():
        status = next((values for name, values in diagnostics.items() if name.split("/")[-1].endswith(node)), None)
        if status is None or key not in status:
            ok = False
            lines.append(f"{topic}: {node} reported no '{key}' on /diagnostics")
            continue
        published = int(status[key])
        in_bag = counts.get(topic, 0)
        ok &= in_bag == published
        lines.append(f"{topic}: {in_bag} in the bag, {published} published by {node}: {'match' if in_bag == published else 'MISMATCH'}")
    return ok, lines


def read_run(bag_path: Path, figure_path: Path, title: str = "rl-hil bringup") -> dict[str, Any]:
    """Metrics, count checks and the figure of the run in ``bag_path``; ``malformed``: messages
    left out per topic (:func:`record_from_bag`)."""
    from rl_hil.bag.reader import message_counts

    record, diagnostics, malformed = record_from_bag(bag_path)
    counts = message_counts(bag_path)
    ok, lines = count_checks(counts, diagnostics)
    plot_loop(record, figure_path, title)
    return {
        "metrics": loop_metrics(record),
        "bag_counts": counts,
        "counts_match": ok,
        "count_checks": lines,
        "node_diagnostics": diagnostics,
        "malformed": malformed,
        "figure": str(figure_path),
    }


# -- the machine's share ---------------------------------------------------------------------------

LATE_TICKS_LIMIT = 0.05
"""Fraction of the board's ticks served late (more than one physics period) above which the machine
did not hold the board's rate. A healthy 20 s bringup on the 2-core VM: 24 of 26,467 (0.09 %);
the runs that failed there: 40–60 %."""


def machine_stalls(board_stalls: dict[str, Any]) -> dict[str, Any]:
    """Did the machine hold the virtual board's real-time rate? From ``device.json``'s
    ``board_stalls`` (``rl_hil_sim_bridge.runner.board_stalls``): it did not when more than
    :data:`LATE_TICKS_LIMIT` of the ticks were served late, or one stall outlasted the board's
    watchdog timeout. Returns the figures, ``held_rate`` and a ``message`` that says by how much."""
    rate_hz = float(board_stalls["rate_hz"])
    late = float(board_stalls["late_fraction"])
    longest_ms = float(board_stalls["longest_stall_ms"])
    watchdog_ms = float(board_stalls["watchdog_timeout_ms"])
    reasons = []
    if late > LATE_TICKS_LIMIT:
        reasons.append("late")
    if longest_ms > watchdog_ms:
        reasons.append("longest_stall")
    rate = f"{rate_hz / 1000:g} kHz" if rate_hz >= 1000 else f"{rate_hz:g} Hz"
    figures = (
        f"{100 * late:.3g} % of the board's ticks were late (> {float(board_stalls['late_threshold_ms']):g} ms), "
        f"longest stall {longest_ms:.0f} ms"
    )
    if reasons:
        watchdog = f" (> the {watchdog_ms:g} ms watchdog)" if "longest_stall" in reasons else ""
        message = f"the machine could not hold {rate}: {figures}{watchdog}"
    else:
        message = f"the machine held {rate}: {figures}"
    return {
        "held_rate": not reasons,
        "exceeded": reasons,
        "message": message,
        "late_fraction": late,
        "late_ticks": int(board_stalls["late_ticks"]),
        "ticks": int(board_stalls["ticks"]),
        "late_p99_ms": float(board_stalls["late_p99_ms"]),
        "longest_stall_ms": longest_ms,
        "watchdog_timeout_ms": watchdog_ms,
        "watchdog_checks_excused": int(board_stalls["watchdog_checks_excused"]),
    }
