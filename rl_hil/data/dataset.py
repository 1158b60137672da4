"""Transitions rebuilt from loop bags with the observation and reward functions that trained the policy.

:func:`build_dataset` reads one or more loop bags (the recorder's, or a lockstep run's written by
:class:`rl_hil.data.loop_bag.LoopBagWriter`; split or not) and an exported policy file. The policy
file says how its observations were built and what the reward was: its ``env_config_resolved``
(observation scales, reward weights, plant profile, ``terminate_on_safety_limits``) and
``observation_function`` are loaded by :class:`rl_hil.runtime.policy_runtime.PolicyRuntime`, exactly as the
policy node loads them, so an observation here is the one the node fed the actor, bit for bit. The
reward is :func:`rl_hil.envs.qube.qube_reward` with the file's weights, as
:meth:`rl_hil.envs.qube.QubeSwingUpEnv.step` computes it. Nothing is retyped.

Semantics (docs/data.md has the same with examples):

- **Sample**: a ``joint_states`` message; stamp = device time [ns], ``frame_id`` = sequence number.
  Its **command** is the ``voltage_command`` with the same stamp (the first one in bag order: a
  stale check's extra 0 V for the same stamp is a duplicate); its **detail** is the
  ``policy/detail`` whose ``sample_stamp_s`` is that stamp.
- **Action** a_k = MinMax(±voltage_limit_v).normalize(V_k), clipped to [−1, 1], where V_k is the
  voltage command actually sent (clamped, exploration noise included), saturated to the plant
  profile's ``voltage_limit_v`` as the env saturates — the env's own voltage ↔ action map. The
  actor's own output (``raw_actions``) and the requested voltage (``requested_v``) are kept too.
- **Controlled sample**: it has a command and a detail, the detail's cutoff code is 0 and the
  command is finite. (While a cutoff is latched the policy still answers with 0 V and the latched
  code; that 0 V is not the policy's action.)
- **Consecutive samples**: sequence + 1 and a stamp step within ``SAMPLE_STEP_RTOL`` of the
  policy's sample time.
- **Transition k** = (obs_k, a_k, r_{k+1}, obs_{k+1}, terminated, truncated): sample k controlled,
  sample k+1 present and consecutive. r_{k+1} = qube_reward(state_{k+1}, V_k): the reward of the
  state after the step and the voltage applied over it.
- **Episode**: a maximal run of transitions whose samples are consecutive and controlled. It ends
  at the first sample that is not controlled, missing, or not consecutive. Its last transition is
  **terminated** when the next sample's detail shows an ``arm_limit`` cutoff (the rig's isDone);
  ``termination_penalty`` is subtracted from that reward only if the policy's env config has
  ``terminate_on_safety_limits`` (as the env does). Any other end — another cutoff (stale,
  repeated, out of order, missed deadline, voltage band, non-finite), a command or detail missing,
  a gap in sequence or time, the end of the bag — makes the last transition **truncated**. A re-arm
  (cutoff code back to 0) starts a new episode; episodes never span bags. The env's
  ``episode_steps`` limit is not applied: on the rig an episode is as long as the run.
- **Dropped, and counted by reason** (:class:`DropReport`): samples that are malformed (joint names,
  array lengths, ``frame_id``), undecodable or non-finite; a stamp equal to the previous sample's
  (``duplicate_stamp``) or older (``out_of_order_stamp``); samples before the first command of a
  bag (``before_first_command``: the policy was not active yet); commands and details that answer
  no kept sample, or answer one a second time.

The dataset's arrays, dtypes and file are :mod:`rl_hil.data.transitions`'s, its summary
:mod:`rl_hil.data.summary`'s; both are re-exported here.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rl_hil.agents.export import load_policy
from rl_hil.data.loop_bag import LoopBagError, LoopLog, read_loop_bag
from rl_hil.data.loop_topics import POLICY_DETAIL_TOPIC, VOLTAGE_COMMAND_TOPIC
from rl_hil.data.transitions import ARRAYS, DatasetError, DropReport, TransitionDataset
from rl_hil.envs.qube import qube_reward
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.safety.cutoffs import CUTOFF_REASONS

SAMPLE_STEP_RTOL = 0.25
"""Consecutive samples' stamps differ by the policy's sample time within this fraction of it."""


def cutoff_reason(code: int) -> str:
    """The ``CUTOFF_REASONS`` name of a detail's cutoff code (``code_<n>`` for an unknown code)."""
    return CUTOFF_REASONS[code - 1] if 1 <= code <= len(CUTOFF_REASONS) else f"code_{code}"


def load_runtime(policy_file: str | os.PathLike) -> PolicyRuntime:
    """The policy file loaded as the policy node loads it, at its own sample time; DatasetError if not."""
    path = Path(policy_file)
    if not path.is_file():
        raise DatasetError(f"policy file {path} does not exist or is not a file")
    try:
        sample_time_s = load_policy(path).sample_time_s
        return PolicyRuntime.load(path, control_rate_hz=1.0 / sample_time_s)
    except (ValueError, OSError) as error:  # ConfigError is a ValueError
        raise DatasetError(f"policy file {path} cannot be used: {error}") from None


def read_bag(path: str | os.PathLike, runtime: PolicyRuntime) -> LoopLog:
    """One loop bag read and checked against the policy (joint names, sample time); DatasetError if not."""
    try:
        log = read_loop_bag(path, joint_names=runtime.joint_names)
    except LoopBagError as error:
        raise DatasetError(str(error)) from None
    usable = np.array([not problem for problem in log.sample_problem], dtype=bool)
    stamps, sequence = log.sample_stamp_ns[usable], log.sample_sequence[usable]
    steps = np.diff(stamps)[np.diff(sequence) == 1]
    if len(steps):
        step_s = float(np.median(steps)) * 1e-9
        if abs(step_s - runtime.sample_time_s) > SAMPLE_STEP_RTOL * runtime.sample_time_s:
            raise DatasetError(
                f"bag {log.path}: samples come every {step_s * 1e3:.3f} ms, the policy {runtime.path} runs every "
                f"{runtime.sample_time_s * 1e3:.3f} ms"
            )
    return log


# -- building ---------------------------------------------------------------------------------------


@dataclass
class _Pairing:
    """One bag's kept samples (in stamp order) with their command and detail, or NaN / −1."""

    rows: np.ndarray  # index into the log's samples
    has_command: np.ndarray
    command_v: np.ndarray
    detail: np.ndarray  # index into the log's details, -1 = none


def _pair(log: LoopLog, report: DropReport) -> _Pairing:
    """Drops (module docstring) and the command and detail of every kept sample."""
    kept: list[int] = []
    last_stamp: int | None = None
    for row, problem in enumerate(log.sample_problem):
        stamp = int(log.sample_stamp_ns[row])
        if problem:
            report.dropped[problem] += 1
        elif last_stamp is not None and stamp == last_stamp:
            report.dropped["duplicate_stamp"] += 1
        elif last_stamp is not None and stamp < last_stamp:
            report.dropped["out_of_order_stamp"] += 1
        else:
            kept.append(row)
            last_stamp = stamp
    for topic, kind in ((VOLTAGE_COMMAND_TOPIC, "malformed_command"), (POLICY_DETAIL_TOPIC, "malformed_detail")):
        count = log.malformed.get("/" + topic, 0)
        if count:
            report.dropped[kind] += count
    stamps = log.sample_stamp_ns[kept]
    position = {int(stamp): index for index, stamp in enumerate(stamps)}

    command_v = np.full(len(kept), np.nan)
    has_command = np.zeros(len(kept), dtype=bool)
    for stamp, volts in zip(log.command_stamp_ns.tolist(), log.command_v.tolist()):
        index = position.get(stamp)
        if index is None:
            report.dropped["command_without_sample"] += 1
        elif has_command[index]:
            report.dropped["duplicate_command"] += 1  # e.g. a stale check's 0 V for the newest sample
        else:
            has_command[index] = True
            command_v[index] = volts
    detail = np.full(len(kept), -1, dtype=np.int64)
    for row, stamp in enumerate(log.detail_sample_stamps_ns().tolist()):
        index = position.get(stamp)
        if index is None:
            report.dropped["detail_without_sample"] += 1
        elif detail[index] >= 0:
            report.dropped["duplicate_detail"] += 1
        else:
            detail[index] = row

    # Latch events are in the details whatever became of their samples.
    previous = 0
    for code in log.detail_cutoff_code.tolist():
        if code != 0 and code != previous:
            report.cutoff_events[cutoff_reason(code)] += 1
        previous = code

    answered = np.flatnonzero(has_command)
    first = int(answered[0]) if len(answered) else len(kept)
    if first:
        report.dropped["before_first_command"] += first
    return _Pairing(np.asarray(kept[first:], dtype=np.int64), has_command[first:], command_v[first:], detail[first:])


def _cutoff_codes(log: LoopLog, pairing: _Pairing) -> np.ndarray:
    """The cutoff code of each kept sample's detail (0 where it has none)."""
    if len(log.detail_cutoff_code):
        return np.where(pairing.detail >= 0, log.detail_cutoff_code[np.maximum(pairing.detail, 0)], 0)
    # the topic is there but holds no usable detail: every sample is then "no_detail"
    return np.zeros(len(pairing.detail), dtype=int)


def _not_controlled(log: LoopLog, pairing: _Pairing, codes: np.ndarray, report: DropReport) -> list[str | None]:
    """Why each kept sample is not controlled (module docstring), None where it is; counted in ``report``."""
    why_not: list[str | None] = []
    for index in range(len(pairing.rows)):
        detail = pairing.detail[index]
        if not pairing.has_command[index]:
            reason: str | None = "no_command"
        elif detail < 0:
            reason = "no_detail"
        elif codes[index] != 0:
            reason = f"cutoff_{cutoff_reason(int(codes[index]))}"
        elif not math.isfinite(pairing.command_v[index]):
            reason = "non_finite_command"
        else:
            reason = None
            if abs(pairing.command_v[index] - log.detail_command_v[detail]) > 1e-9:
                report.notes["command_differs_from_detail"] += 1
        if reason is not None:
            report.not_controlled[reason] += 1
        why_not.append(reason)
    return why_not


def _with_transition(
    log: LoopLog, pairing: _Pairing, why_not: list[str | None], sample_time_s: float, report: DropReport
) -> list[bool]:
    """Whether each kept sample starts a transition: controlled, and its next sample consecutive."""
    n = len(pairing.rows)
    sample_time_ns = sample_time_s * 1e9
    sequence = log.sample_sequence[pairing.rows]
    stamps = log.sample_stamp_ns[pairing.rows]
    consecutive = (np.diff(sequence) == 1) & (
        np.abs(np.diff(stamps) - sample_time_ns) <= SAMPLE_STEP_RTOL * sample_time_ns
    )
    has_transition = [why_not[k] is None and k + 1 < n and bool(consecutive[k]) for k in range(n)]
    for k in range(n):
        if why_not[k] is None and not has_transition[k]:
            report.notes["controlled_without_next_sample"] += 1
    return has_transition


def _bag_transitions(
    log: LoopLog, runtime: PolicyRuntime, report: DropReport, bag_index: int, first_episode: int
) -> dict[str, list]:
    """One bag's transitions as columns of :data:`ARRAYS`, episodes numbered from ``first_episode``."""
    pairing = _pair(log, report)
    rows, n = pairing.rows, len(pairing.rows)
    report.samples_read += log.samples
    report.samples_kept += n
    codes = _cutoff_codes(log, pairing)
    why_not = _not_controlled(log, pairing, codes, report)
    has_transition = _with_transition(log, pairing, why_not, runtime.sample_time_s, report)
    config = runtime.env_config
    stamps = log.sample_stamp_ns[rows]
    out: dict[str, list] = {name: [] for name in ARRAYS}
    episode = first_episode
    observe = runtime.observation
    for k in range(n):
        if not has_transition[k]:
            continue
        i, j = rows[k], rows[k + 1]
        state, next_state = log.sample_states[i], log.sample_states[j]
        volts = runtime.env_voltage(pairing.command_v[k])
        detail = pairing.detail[k]
        ends = why_not[k + 1] is not None or not has_transition[k + 1]
        # the rig's isDone: the next sample's detail latched the arm limit (whatever became of its command)
        terminated = cutoff_reason(int(codes[k + 1])) == "arm_limit"
        reward = float(qube_reward(*(float(x) for x in next_state), volts, config.reward))
        if terminated and config.terminate_on_safety_limits:
            reward -= config.reward.termination_penalty
        if ends:
            if why_not[k + 1] is not None:
                end_reason = "arm_limit" if terminated else why_not[k + 1]
            else:
                end_reason = "end_of_bag" if k + 2 >= n else "gap"
            report.episode_ends[end_reason] += 1
        out["observations"].append(observe(*state))
        out["actions"].append([float(runtime.action_from_voltage(volts))])
        out["rewards"].append(reward)
        out["next_observations"].append(observe(*next_state))
        out["terminated"].append(terminated)
        out["truncated"].append(ends and not terminated)
        out["episode_ids"].append(episode)
        out["stamps_ns"].append(int(stamps[k]))
        out["dt_s"].append((int(stamps[k + 1]) - int(stamps[k])) * 1e-9)
        out["raw_actions"].append(float(log.detail_raw_action[detail]))
        out["requested_v"].append(float(log.detail_requested_v[detail]))
        out["command_v"].append(volts)
        out["states"].append(state)
        out["next_states"].append(next_state)
        out["bag_index"].append(bag_index)
        if ends:
            episode += 1
    return out


def build_dataset(
    bags: Sequence[str | os.PathLike], policy_file: str | os.PathLike
) -> tuple[TransitionDataset, DropReport]:
    """Transitions of ``bags`` (in the order given) for the policy in ``policy_file`` (module docstring).

    Raises :class:`DatasetError` for a missing or damaged bag, a bag without the loop's topics, joint
    names or a sample rate that are not the policy's, a policy file the loop cannot run, and for a
    dataset without a single transition (the message says what happened to the samples).
    """
    if isinstance(bags, (str, os.PathLike)):
        bags = [bags]
    if not bags:
        raise DatasetError("no bags given")
    runtime = load_runtime(policy_file)
    logs = [read_bag(bag, runtime) for bag in bags]  # every bag checked before any work
    report = DropReport(bags=[str(log.path) for log in logs])
    columns: dict[str, list] = {name: [] for name in ARRAYS}
    episodes = 0
    for index, log in enumerate(logs):
        part = _bag_transitions(log, runtime, report, index, episodes)
        for name in ARRAYS:
            columns[name].extend(part[name])
        if part["episode_ids"]:
            episodes = part["episode_ids"][-1] + 1
    if not columns["rewards"]:
        hint = ""
        if report.samples_kept == 0 and report.dropped.get("before_first_command"):
            hint = " — no voltage_command answered any sample: was the policy node active while recording?"
        raise DatasetError(f"no transitions in {', '.join(report.bags)}: {report.describe()}{hint}")
    dims = {
        "observations": (-1, len(runtime.observation_names)),
        "next_observations": (-1, len(runtime.observation_names)),
    }
    dims |= {"actions": (-1, 1), "states": (-1, 4), "next_states": (-1, 4)}
    arrays = {
        name: np.asarray(columns[name], dtype=dtype).reshape(dims.get(name, (-1,))) for name, dtype in ARRAYS.items()
    }
    dataset = TransitionDataset(
        **arrays,
        bag_paths=tuple(report.bags),
        env_id=runtime.env_id,
        observation_names=runtime.observation_names,
        policy_file=str(runtime.path),
        sample_time_s=runtime.sample_time_s,
        voltage_limit_v=runtime.voltage_limit_v,
        env_config=dict(runtime.policy.metadata["env_config_resolved"]),
    )
    return dataset, report


__all__ = [
    "SAMPLE_STEP_RTOL",
    "DropReport",
    "build_dataset",
    "cutoff_reason",
    "load_runtime",
    "read_bag",
]
