"""Offline replay: what a candidate policy would have done on a logged run, sample by sample.

:func:`replay` feeds every logged sample of one or more loop bags, in the order the recorder took
them, through a candidate export, exactly as the policy node would have: the observation from the
candidate file's own observation function and scales (:class:`rl_hil.runtime.policy_runtime.PolicyRuntime`,
numpy float64), the actor, the action → volts map, and :class:`rl_hil.safety.cutoffs.SafetyMonitor`
with the candidate's actions. It reports, next to what the logged run did (``policy/detail``):

- the candidate's raw action against the logged ``raw_action`` (max |Δ|, p99): replaying the export
  that produced the bag gives exactly the logged values (≤ 1e-6 is the test's bound);
- the requested voltage after clamping to ±``saturation_v``, candidate against logged, and the
  command each would have sent (0 V while its cutoff is latched);
- where the candidate's cutoffs would latch next to where the logged run's did;
- with a training ``checkpoint`` (torch, imported only then): the critic's Q(s, a_logged) and
  Q(s, π_candidate(s)) per sample, a_logged being the command sent in the env's action units
  (as :mod:`rl_hil.data.dataset` defines it) and π_candidate(s) the candidate's action clipped to
  [−1, 1]. For TD3, the first critic.

How the safety monitor is replayed, per bag (one bag is one run of the node; a new monitor each):

- feeding starts at the first sample the logged policy answered (a detail); samples before it
  were not seen by an active policy node. Malformed and non-finite samples are fed as the node
  feeds them (a non-finite observation); duplicates and out-of-order stamps are fed too, so
  ``repeated_sample`` and ``out_of_order_sample`` fire where they fired on the rig.
- arrival time = the sample's bag time (the recorder's receive time) [s]; just before each
  arrival the stale check runs (the node's timer), so a gap of more than ``max_sample_gap_s``
  between bag times latches ``stale_sample``.
- the candidate answers at its arrival time: ``missed_deadline`` never fires in replay (its
  compute time on the rig is unknown); the logged run's deadline misses stay in the logged column.
- where the logged run was re-armed (its cutoff code back to 0), the candidate's monitor is asked
  to re-arm at that sample's arrival too; a refusal is reported.
- where the logged run resumes after more than ``max_sample_gap_s`` of bag time showing neither
  ``stale_sample`` nor the cutoff it had latched before (a new lockstep episode, a re-activated
  node: a monitor that went on would show one of them), the candidate gets a new monitor too.

The logged value of a sample is its detail (and its ``voltage_command``); a stamp that appears
twice takes the second detail and command with that stamp for its second occurrence. Samples the
logged policy did not answer have NaN logged values and code −1.

Bad bags and policy files raise :class:`rl_hil.data.transitions.DatasetError` (the dataset's checks);
a checkpoint that cannot score the actions raises :class:`ReplayError`. :meth:`ReplayReport.write`
writes ``replay.json`` (summary, cutoff events) and ``replay.png`` (angles, voltages, cutoffs, Q)
into a directory, each atomically (temporary file, then rename).
"""

from __future__ import annotations

import math
import os
from collections import defaultdict, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.atomic_file import write_atomically
from rl_hil.data.dataset import cutoff_reason, load_runtime, read_bag
from rl_hil.data.loop_bag import LoopLog
from rl_hil.data.summary import write_json
from rl_hil.data.transitions import DatasetError
from rl_hil.plants.qube import wrap_angle
from rl_hil.runtime.exploration import ExplorationNoise
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.runtime.policy_step import policy_step
from rl_hil.safety.cutoffs import SafetyLimits, SafetyMonitor, check_saturation, cutoff_code

REPORT_JSON = "replay.json"
REPORT_PNG = "replay.png"
_STALE = cutoff_code("stale_sample")


class ReplayError(ValueError):
    """A replay input other than a bag or policy file (the checkpoint) is unusable; says why."""


@dataclass
class ReplayReport:
    """Per fed sample (module docstring), over all bags in order; summary in :meth:`summary`.

    Arrays have one row per fed sample. Voltages [V], stamps [ns of device time], arrivals [s of
    bag time], states [θ, α, θ̇, α̇] (rad, rad/s; NaN for a malformed sample). Cutoff codes are
    :func:`rl_hil.safety.cutoffs.cutoff_code` values (0 = none; −1 = no logged detail).
    """

    policy_file: str
    bag_paths: tuple[str, ...]
    limits: SafetyLimits
    bag_index: np.ndarray
    stamps_ns: np.ndarray
    arrival_s: np.ndarray
    states: np.ndarray
    logged_raw_action: np.ndarray
    logged_requested_v: np.ndarray
    logged_command_v: np.ndarray
    logged_cutoff_code: np.ndarray
    candidate_raw_action: np.ndarray
    candidate_requested_v: np.ndarray
    candidate_command_v: np.ndarray
    candidate_cutoff_code: np.ndarray
    checkpoint: str | None = None
    q_logged: np.ndarray | None = None
    q_candidate: np.ndarray | None = None
    rearms: list[dict[str, Any]] = field(default_factory=list)
    """Re-arms asked of the candidate's monitor: bag, stamp, accepted, message."""

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def time_s(self) -> np.ndarray:
        """Plot time [s]: each bag's stamps from its first fed sample, bags laid end to end."""
        out = np.zeros(len(self))
        offset = 0.0
        for index in range(len(self.bag_paths)):
            rows = self.bag_index == index
            if not rows.any():
                continue
            stamps = self.stamps_ns[rows]
            out[rows] = offset + (stamps - stamps[0]) * 1e-9
            offset = float(out[rows].max()) + 0.5  # half a second between bags on the plot
        return out

    def cutoff_events(self, which: str) -> list[dict[str, Any]]:
        """Latches of the ``logged`` or ``candidate`` run: bag, stamp [s], plot time [s], reason."""
        codes = self.logged_cutoff_code if which == "logged" else self.candidate_cutoff_code
        times = self.time_s()
        events, previous, bag = [], 0, -1
        for row, code in enumerate(codes.tolist()):
            if self.bag_index[row] != bag:
                bag, previous = int(self.bag_index[row]), 0
            if code > 0 and code != previous:
                events.append(
                    {
                        "bag": self.bag_paths[bag],
                        "stamp_s": float(self.stamps_ns[row] * 1e-9),
                        "time_s": float(times[row]),
                        "reason": cutoff_reason(code),
                    }
                )
            if code >= 0:
                previous = code
        return events

    def summary(self) -> dict[str, Any]:
        """Differences, cutoffs and critic values as a JSON-ready mapping."""
        compared = np.isfinite(self.logged_raw_action) & np.isfinite(self.candidate_raw_action)
        limit = self.limits.saturation_v
        logged_v = np.clip(self.logged_requested_v, -limit, limit)
        candidate_v = np.clip(self.candidate_requested_v, -limit, limit)
        both_v = np.isfinite(logged_v) & np.isfinite(candidate_v)
        answered = np.isfinite(self.logged_command_v)
        logged_events, candidate_events = self.cutoff_events("logged"), self.cutoff_events("candidate")
        summary: dict[str, Any] = {
            "policy_file": self.policy_file,
            "bags": list(self.bag_paths),
            "checkpoint": self.checkpoint,
            "samples_fed": len(self),
            "samples_compared": int(np.count_nonzero(compared)),
            "raw_action_abs_diff": _stats(np.abs(self.candidate_raw_action - self.logged_raw_action)[compared]),
            "clamped_requested_v_abs_diff": _stats(np.abs(candidate_v - logged_v)[both_v]),
            "command_v_abs_diff": _stats(np.abs(self.candidate_command_v - self.logged_command_v)[answered]),
            "safety_limits": {key: float(value) for key, value in vars(self.limits).items()},
            "logged_cutoffs": logged_events,
            "candidate_cutoffs": candidate_events,
            "same_cutoffs": [(e["stamp_s"], e["reason"]) for e in logged_events]
            == [(e["stamp_s"], e["reason"]) for e in candidate_events],
            "rearms": list(self.rearms),
        }
        if self.q_logged is not None and self.q_candidate is not None:
            scored = np.isfinite(self.q_logged) & np.isfinite(self.q_candidate)
            gain = (self.q_candidate - self.q_logged)[scored]
            summary["critic"] = {
                "samples": int(np.count_nonzero(scored)),
                "q_logged_mean": float(np.mean(self.q_logged[scored])) if scored.any() else None,
                "q_candidate_mean": float(np.mean(self.q_candidate[scored])) if scored.any() else None,
                "q_gain_mean": float(np.mean(gain)) if scored.any() else None,
                "candidate_better_fraction": float(np.mean(gain > 0)) if scored.any() else None,
            }
        return summary

    def write(self, out_dir: str | os.PathLike) -> tuple[Path, Path]:
        """Write ``replay.json`` and ``replay.png`` into ``out_dir`` (created), each atomically."""
        out = Path(out_dir)
        # The figure first: if plotting fails, no new report sits next to an old figure.
        png_path = plot_replay(self, out / REPORT_PNG)
        json_path = write_json(out / REPORT_JSON, self.summary())
        return json_path, png_path


def _stats(values: np.ndarray) -> dict[str, Any]:
    if len(values) == 0:
        return {"count": 0, "max": None, "p99": None, "mean": None}
    return {
        "count": int(len(values)),
        "max": float(np.max(values)),
        "p99": float(np.percentile(values, 99)),
        "mean": float(np.mean(values)),
    }


# -- the replay ---------------------------------------------------------------------------------------


NO_EXPLORATION = ExplorationNoise(0.0, 0.0, 0.0, 1.0, 0)
"""Replay judges the policy's own actions: no noise (off: it draws nothing and returns 0.0)."""


def _queues(stamps: np.ndarray) -> dict[int, deque[int]]:
    """stamp → rows with that stamp, in bag order (the n-th sample of a stamp takes the n-th)."""
    queues: dict[int, deque[int]] = defaultdict(deque)
    for row, stamp in enumerate(stamps.tolist()):
        if stamp >= 0:
            queues[stamp].append(row)
    return queues


def _replay_bag(
    log: LoopLog, runtime: PolicyRuntime, limits: SafetyLimits, bag_index: int, rearms: list[dict[str, Any]]
) -> dict[str, list]:
    details = _queues(log.detail_sample_stamps_ns())
    commands = _queues(log.command_stamp_ns)
    detailed = set(details)
    start = next((row for row, stamp in enumerate(log.sample_stamp_ns.tolist()) if stamp in detailed), log.samples)
    out: dict[str, list] = defaultdict(list)
    monitor: SafetyMonitor | None = None
    previous_logged = 0
    last_arrival = -math.inf
    for row in range(start, log.samples):
        stamp = int(log.sample_stamp_ns[row])
        arrival = int(log.sample_bag_ns[row]) * 1e-9
        detail = details[stamp].popleft() if details.get(stamp) else -1
        command = commands[stamp].popleft() if commands.get(stamp) else -1
        logged_code = int(log.detail_cutoff_code[detail]) if detail >= 0 else -1
        # After a gap, a monitor that went on would show stale_sample or its old latch; anything
        # else means the logged loop (re)started here with a new monitor.
        resumed = (
            arrival - last_arrival > limits.max_sample_gap_s
            and logged_code >= 0
            and logged_code != _STALE
            and (logged_code == 0 or logged_code != previous_logged)
        )
        if monitor is None or resumed:
            monitor = SafetyMonitor(limits, judge_deadlines=False)
            monitor.start(arrival)
        elif logged_code == 0 and previous_logged > 0:  # the operator re-armed the logged run here
            accepted, message = monitor.rearm(arrival)
            rearms.append({"bag": str(log.path), "stamp_s": stamp * 1e-9, "accepted": accepted, "message": message})
        if logged_code >= 0:
            previous_logged = logged_code
        last_arrival = arrival
        monitor.check_stale(arrival)
        state = tuple(float(x) for x in log.sample_states[row])
        # The node's own per-sample step, answering at arrival (so missed_deadline cannot fire
        # offline); a malformed sample's NaN state fails its state check, as in the node.
        outcome = policy_step(monitor, runtime, NO_EXPLORATION, stamp, arrival, state, lambda t=arrival: t)
        raw, requested, decision = outcome.raw_action, outcome.requested_v, outcome.decision
        out["bag_index"].append(bag_index)
        out["stamps_ns"].append(stamp)
        out["arrival_s"].append(arrival)
        out["states"].append(state)
        out["logged_raw_action"].append(float(log.detail_raw_action[detail]) if detail >= 0 else math.nan)
        out["logged_requested_v"].append(float(log.detail_requested_v[detail]) if detail >= 0 else math.nan)
        out["logged_command_v"].append(float(log.command_v[command]) if command >= 0 else math.nan)
        out["logged_cutoff_code"].append(logged_code)
        out["candidate_raw_action"].append(raw)
        out["candidate_requested_v"].append(requested)
        out["candidate_command_v"].append(decision.command_v)
        out["candidate_cutoff_code"].append(cutoff_code(decision.cutoff))
    return out


def _critic_values(
    checkpoint: Path, runtime: PolicyRuntime, states: np.ndarray, logged_v: np.ndarray, candidate_raw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Q(s, a_logged) and Q(s, clip(π_candidate(s))) from the checkpoint's critic (NaN where undefined)."""
    import torch

    from rl_hil.training.deploy import agent_from_checkpoint

    if not checkpoint.is_file():
        raise ReplayError(f"checkpoint {checkpoint} does not exist or is not a file")
    try:
        agent, config, env, _ = agent_from_checkpoint(checkpoint)
    except (ValueError, OSError, KeyError, RuntimeError) as error:
        raise ReplayError(f"checkpoint {checkpoint} cannot be loaded: {error}") from None
    if config.env_id != runtime.env_id:
        raise ReplayError(
            f"checkpoint {checkpoint} trained on {config.env_id}, the policy {runtime.path} on {runtime.env_id}"
        )
    if tuple(env.observation_names) != runtime.observation_names:
        raise ReplayError(
            f"checkpoint {checkpoint} observes {list(env.observation_names)}, the policy {list(runtime.observation_names)}"
        )
    if env.config.observation != runtime.env_config.observation:
        raise ReplayError(
            f"checkpoint {checkpoint} scales observations by {env.config.observation}, the policy by "
            f"{runtime.env_config.observation}: its critic would score other observations"
        )
    if config.agent not in ("ddpg", "td3", "sac") or not hasattr(agent, "critic"):
        raise ReplayError(
            f"checkpoint {checkpoint} is a {config.agent} agent; Q(s, a) needs an actor-critic (ddpg, td3, sac)"
        )
    finite = np.all(np.isfinite(states), axis=1)
    observations = np.zeros((len(states), len(runtime.observation_names)), dtype=np.float32)
    for row in np.flatnonzero(finite):
        observations[row] = runtime.observation(*states[row])
    logged_action = runtime.action_from_voltage(logged_v)
    candidate_action = np.clip(candidate_raw, -1.0, 1.0)
    critic = agent.critic.eval()
    values = []
    with torch.no_grad():
        obs = torch.as_tensor(observations)
        for actions in (logged_action, candidate_action):
            usable = finite & np.isfinite(actions)
            act = torch.as_tensor(np.where(usable, actions, 0.0).astype(np.float32).reshape(-1, 1))
            q = critic(obs, act).numpy().astype(np.float64).reshape(-1)
            values.append(np.where(usable, q, np.nan))
    return values[0], values[1]


def replay(
    bags: Sequence[str | os.PathLike],
    policy_file: str | os.PathLike,
    *,
    checkpoint: str | os.PathLike | None = None,
    safety_limits: SafetyLimits | None = None,
) -> ReplayReport:
    """Replay ``bags`` through the candidate ``policy_file`` (module docstring).

    ``safety_limits``: the candidate's cutoffs (default :class:`SafetyLimits`, the policy node's
    defaults); ``saturation_v`` above the policy's plant limit is refused.
    """
    if isinstance(bags, (str, os.PathLike)):
        bags = [bags]
    if not bags:
        raise DatasetError("no bags given")
    runtime = load_runtime(policy_file)
    limits = safety_limits if safety_limits is not None else SafetyLimits()
    check_saturation(limits, runtime.voltage_limit_v, "safety_limits.saturation_v", ReplayError)
    logs = [read_bag(bag, runtime) for bag in bags]
    columns: dict[str, list] = defaultdict(list)
    rearms: list[dict[str, Any]] = []
    for index, log in enumerate(logs):
        for name, values in _replay_bag(log, runtime, limits, index, rearms).items():
            columns[name].extend(values)
    if not columns["stamps_ns"]:
        raise DatasetError(
            f"nothing to replay in {', '.join(str(log.path) for log in logs)}: the logged policy answered no sample "
            "(no policy/detail matches a joint_states stamp)"
        )
    report = ReplayReport(
        policy_file=str(runtime.path),
        bag_paths=tuple(str(log.path) for log in logs),
        limits=limits,
        bag_index=np.asarray(columns["bag_index"], dtype=np.int64),
        stamps_ns=np.asarray(columns["stamps_ns"], dtype=np.int64),
        arrival_s=np.asarray(columns["arrival_s"], dtype=np.float64),
        states=np.asarray(columns["states"], dtype=np.float64).reshape(-1, 4),
        logged_raw_action=np.asarray(columns["logged_raw_action"], dtype=np.float64),
        logged_requested_v=np.asarray(columns["logged_requested_v"], dtype=np.float64),
        logged_command_v=np.asarray(columns["logged_command_v"], dtype=np.float64),
        logged_cutoff_code=np.asarray(columns["logged_cutoff_code"], dtype=np.int64),
        candidate_raw_action=np.asarray(columns["candidate_raw_action"], dtype=np.float64),
        candidate_requested_v=np.asarray(columns["candidate_requested_v"], dtype=np.float64),
        candidate_command_v=np.asarray(columns["candidate_command_v"], dtype=np.float64),
        candidate_cutoff_code=np.asarray(columns["candidate_cutoff_code"], dtype=np.int64),
        rearms=rearms,
    )
    if checkpoint is not None:
        report.checkpoint = str(checkpoint)
        report.q_logged, report.q_candidate = _critic_values(
            Path(checkpoint), runtime, report.states, report.logged_command_v, report.candidate_raw_action
        )
    return report


# -- output ---------------------------------------------------------------------------------------


def plot_replay(report: ReplayReport, path: str | os.PathLike) -> Path:
    """Angles, logged vs candidate voltage, cutoff codes and (with a checkpoint) Q values; PNG, atomic."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    target = Path(path)
    has_q = report.q_logged is not None and report.q_candidate is not None
    rows = 4 if has_q else 3
    time_s = report.time_s()
    # No line across a gap (between lockstep episodes, a lost stretch): a NaN breaks it.
    steps = np.diff(time_s)
    typical = float(np.median(steps)) if len(steps) else 0.0
    gaps = np.flatnonzero(steps > 3.0 * typical) + 1 if typical > 0 else np.zeros(0, dtype=np.int64)
    t = np.insert(time_s, gaps, np.nan)

    def broken(values: Any) -> np.ndarray:
        return np.insert(np.asarray(values, dtype=np.float64), gaps, np.nan)

    logged_codes = np.where(report.logged_cutoff_code >= 0, report.logged_cutoff_code, np.nan)
    panels = [
        ("angle [deg]", "plot", [
            (np.degrees(report.states[:, 0]), "θ arm", "-"),
            (np.degrees(wrap_angle(report.states[:, 1])), "α pendulum (0 upright)", "-"),
        ]),
        ("voltage [V]", "plot", [
            (report.logged_command_v, "logged command", "-"),
            (report.candidate_command_v, "candidate command", "--"),
        ]),
        ("cutoff", "step", [(logged_codes, "logged", "-"), (report.candidate_cutoff_code, "candidate", "--")]),
    ]  # fmt: skip
    if has_q:
        panels.append(
            (
                "critic Q",
                "plot",
                [(report.q_logged, "Q(s, a logged)", "-"), (report.q_candidate, "Q(s, π candidate(s))", "--")],
            )
        )
    fig, axes = plt.subplots(rows, 1, figsize=(10, 2.3 * rows), sharex=True)
    try:
        for ax, (label, kind, lines) in zip(axes, panels):
            for values, name, style in lines:
                if kind == "step":
                    ax.step(t, broken(values), where="post", label=name, ls=style)
                else:
                    ax.plot(t, broken(values), label=name, ls=style, lw=1)
            ax.set_ylabel(label)
            ax.legend(loc="upper right", fontsize=8)
        codes = sorted({int(c) for c in np.r_[report.logged_cutoff_code, report.candidate_cutoff_code] if c >= 0} | {0})
        axes[2].set_yticks(codes, ["none" if c == 0 else cutoff_reason(c) for c in codes], fontsize=7)
        for boundary in np.flatnonzero(np.diff(report.bag_index)) + 1:
            for ax in axes:
                ax.axvline(time_s[boundary], color="grey", ls=":", lw=1)
        axes[-1].set_xlabel("time from the first replayed sample of each bag [s] (bags end to end)")
        fig.suptitle(f"replay of {Path(report.policy_file).name} on {len(report.bag_paths)} bag(s)")
        fig.tight_layout()
        write_atomically(target, lambda stream: fig.savefig(stream, format="png", dpi=100))
    finally:
        plt.close(fig)
    return target


def format_replay_summary(summary: dict[str, Any]) -> str:
    """The summary as a readable table (what ``rl-hil replay`` prints)."""

    def stats(values: dict[str, Any]) -> str:
        if not values["count"]:
            return "-"
        return f"max {values['max']:.3g}  p99 {values['p99']:.3g}  mean {values['mean']:.3g}  (n {values['count']})"

    def events(items: list[dict[str, Any]]) -> str:
        return ", ".join(f"{e['reason']} @ {e['time_s']:.2f} s" for e in items) or "none"

    lines = [
        f"replay of {summary['policy_file']} on {len(summary['bags'])} bag(s): {summary['samples_fed']} samples fed, "
        f"{summary['samples_compared']} compared",
        f"  {'|Δ raw action|':<28} {stats(summary['raw_action_abs_diff'])}",
        f"  {'|Δ clamped requested V|':<28} {stats(summary['clamped_requested_v_abs_diff'])}",
        f"  {'|Δ command V|':<28} {stats(summary['command_v_abs_diff'])}",
        f"  {'logged cutoffs':<28} {events(summary['logged_cutoffs'])}",
        f"  {'candidate cutoffs':<28} {events(summary['candidate_cutoffs'])}",
        f"  {'same cutoffs':<28} {'yes' if summary['same_cutoffs'] else 'no'}",
    ]
    refused = [r for r in summary["rearms"] if not r["accepted"]]
    if summary["rearms"]:
        lines.append(f"  {'re-arms (refused)':<28} {len(summary['rearms'])} ({len(refused)})")
    critic = summary.get("critic")
    if critic and critic["samples"]:
        lines.append(
            f"  {'critic Q mean':<28} logged {critic['q_logged_mean']:.3f}  candidate {critic['q_candidate_mean']:.3f}  "
            f"candidate better on {critic['candidate_better_fraction']:.1%}"
        )
    return "\n".join(lines)


__all__ = ["REPORT_JSON", "REPORT_PNG", "ReplayError", "ReplayReport", "format_replay_summary", "plot_replay", "replay"]
