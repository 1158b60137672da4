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

Observations are float32 (N, 6) in the file's layout (``observation_names``); actions float32
(N, 1); rewards float32 (N,); stamps int64 ns; states float64 (N, 4) [θ, α, θ̇, α̇] (rad, rad/s,
:mod:`rl_hil.plants.qube` conventions: α = 0 upright).
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rl_hil.agents.export import load_policy
from rl_hil.atomic_file import write_atomically
from rl_hil.data.loop_bag import LoopBagError, LoopLog, read_loop_bag
from rl_hil.data.loop_topics import POLICY_DETAIL_TOPIC, VOLTAGE_COMMAND_TOPIC
from rl_hil.envs.qube import qube_reward
from rl_hil.plants.qube import wrap_angle
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.safety.cutoffs import CUTOFF_REASONS

SAMPLE_STEP_RTOL = 0.25
"""Consecutive samples' stamps differ by the policy's sample time within this fraction of it."""
COVERAGE_BINS = 20
"""Bins per axis of the state-coverage grids in :func:`summarize`."""
DATASET_FORMAT = "rl_hil.transitions"
DATASET_FORMAT_VERSION = 1


class DatasetError(ValueError):
    """The bags or the policy file cannot give a dataset; the message says which and why."""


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


@dataclass
class DropReport:
    """What went into the transitions and what did not, counted by reason (module docstring)."""

    bags: list[str] = field(default_factory=list)
    samples_read: int = 0
    """``joint_states`` messages in the bags."""
    samples_kept: int = 0
    """Samples left after the drops (controlled or not)."""
    dropped: Counter = field(default_factory=Counter)
    """Messages removed before pairing: samples (malformed_*, undecodable, non_finite_state,
    duplicate_stamp, out_of_order_stamp, before_first_command), commands and details
    (malformed_command, malformed_detail, duplicate_command, duplicate_detail,
    command_without_sample, detail_without_sample)."""
    not_controlled: Counter = field(default_factory=Counter)
    """Kept samples the policy's action did not drive: no_command, no_detail, non_finite_command,
    cutoff_<reason> (while latched)."""
    cutoff_events: Counter = field(default_factory=Counter)
    """Latch events in the details by reason (cutoff code 0 → reason; one per latch)."""
    episode_ends: Counter = field(default_factory=Counter)
    """Why episodes ended: arm_limit (terminated), cutoff_<reason>, no_command, no_detail,
    non_finite_command, gap, end_of_bag."""
    notes: Counter = field(default_factory=Counter)
    """Not errors: controlled_without_next_sample (a controlled sample whose next sample is missing
    or not consecutive: no transition), command_differs_from_detail (the voltage_command and the
    detail's command_v differ)."""

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "bags": list(self.bags),
            "samples_read": self.samples_read,
            "samples_kept": self.samples_kept,
            "dropped": dict(sorted(self.dropped.items())),
            "not_controlled": dict(sorted(self.not_controlled.items())),
            "cutoff_events": dict(sorted(self.cutoff_events.items())),
            "episode_ends": dict(sorted(self.episode_ends.items())),
            "notes": dict(sorted(self.notes.items())),
        }

    def describe(self) -> str:
        """One paragraph: what was read and where it went (the empty-dataset error uses it)."""

        def listing(counts: Counter) -> str:
            return ", ".join(f"{reason} {count}" for reason, count in sorted(counts.items())) or "none"

        return (
            f"{self.samples_read} samples read, {self.samples_kept} kept; dropped: {listing(self.dropped)}; "
            f"not controlled: {listing(self.not_controlled)}; cutoffs: {listing(self.cutoff_events)}"
        )


class EpisodeSpan(NamedTuple):
    """One episode's transitions: ``dataset[start:stop]``."""

    episode_id: int
    start: int
    stop: int
    terminated: bool

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


_ARRAYS = {
    "observations": np.float32,
    "actions": np.float32,
    "rewards": np.float32,
    "next_observations": np.float32,
    "terminated": np.bool_,
    "truncated": np.bool_,
    "episode_ids": np.int64,
    "stamps_ns": np.int64,
    "dt_s": np.float64,
    "raw_actions": np.float64,
    "requested_v": np.float64,
    "command_v": np.float64,
    "states": np.float64,
    "next_states": np.float64,
    "bag_index": np.int64,
}


@dataclass
class TransitionDataset:
    """Transitions of logged runs (module docstring), one row per transition, episodes contiguous."""

    observations: np.ndarray
    """obs_k, float32 (N, observation_dim)."""
    actions: np.ndarray
    """a_k ∈ [−1, 1], float32 (N, 1): the command sent, in the env's action units."""
    rewards: np.ndarray
    """r_{k+1}, float32 (N,)."""
    next_observations: np.ndarray
    """obs_{k+1}, float32 (N, observation_dim)."""
    terminated: np.ndarray
    """bool (N,): the episode ended on the arm limit after this transition (no bootstrap)."""
    truncated: np.ndarray
    """bool (N,): the episode ended otherwise after this transition (bootstrap from obs_{k+1})."""
    episode_ids: np.ndarray
    """int64 (N,), 0, 1, … across all bags."""
    stamps_ns: np.ndarray
    """Stamp of sample k [ns of device time], int64 (N,)."""
    dt_s: np.ndarray
    """Stamp of sample k+1 minus that of sample k [s], float64 (N,)."""
    raw_actions: np.ndarray
    """The actor's output at sample k (detail ``raw_action``), float64 (N,)."""
    requested_v: np.ndarray
    """Requested voltage at sample k (detail; actor + exploration noise) [V], float64 (N,)."""
    command_v: np.ndarray
    """V_k, the voltage applied over the step [V], float64 (N,)."""
    states: np.ndarray
    """[θ, α, θ̇, α̇] of sample k (rad, rad/s), float64 (N, 4)."""
    next_states: np.ndarray
    """[θ, α, θ̇, α̇] of sample k+1, float64 (N, 4)."""
    bag_index: np.ndarray
    """Index into ``bag_paths`` of each transition's bag, int64 (N,)."""
    bag_paths: tuple[str, ...] = ()
    env_id: str = ""
    observation_names: tuple[str, ...] = ()
    policy_file: str = ""
    sample_time_s: float = math.nan
    voltage_limit_v: float = math.nan
    env_config: dict[str, Any] = field(default_factory=dict)
    """The policy file's ``env_config_resolved`` (observation scales, reward weights, plant)."""

    def __post_init__(self) -> None:
        n = len(self.rewards)
        for name, dtype in _ARRAYS.items():
            array = np.asarray(getattr(self, name), dtype=dtype)
            if len(array) != n:
                raise DatasetError(f"TransitionDataset.{name} has {len(array)} rows, rewards has {n}")
            setattr(self, name, array)
        self.bag_paths = tuple(self.bag_paths)
        self.observation_names = tuple(self.observation_names)

    def __len__(self) -> int:
        return len(self.rewards)

    def episodes(self) -> list[EpisodeSpan]:
        """The episodes in order, each a contiguous run of rows."""
        if len(self) == 0:
            return []
        starts = np.flatnonzero(np.r_[True, self.episode_ids[1:] != self.episode_ids[:-1]])
        stops = np.r_[starts[1:], len(self)]
        return [
            EpisodeSpan(int(self.episode_ids[a]), int(a), int(b), bool(self.terminated[b - 1]))
            for a, b in zip(starts, stops)
        ]

    def save(self, path: str | os.PathLike) -> Path:
        """Write the dataset as ``.npz`` (arrays + a JSON header), atomically; returns the path."""
        target = Path(path)
        header = {
            "format": DATASET_FORMAT,
            "format_version": DATASET_FORMAT_VERSION,
            "bag_paths": list(self.bag_paths),
            "env_id": self.env_id,
            "observation_names": list(self.observation_names),
            "policy_file": self.policy_file,
            "sample_time_s": self.sample_time_s,
            "voltage_limit_v": self.voltage_limit_v,
            "env_config": self.env_config,
        }
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays["header"] = np.array(json.dumps(header))
        return write_atomically(target, lambda stream: np.savez(stream, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike) -> TransitionDataset:
        """Read a file written by :meth:`save`; DatasetError says what is wrong with another file."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
            header = json.loads(str(arrays.pop("header")[()]))
        except FileNotFoundError:
            raise DatasetError(f"dataset file {path} does not exist") from None
        except Exception as error:  # noqa: BLE001 - zip, npy and JSON errors all mean "not a dataset"
            raise DatasetError(f"{path} is not a dataset file ({type(error).__name__}: {error})") from None
        if not isinstance(header, dict) or header.get("format") != DATASET_FORMAT:
            raise DatasetError(f"{path} is not a dataset file (format {header.get('format')!r})")
        if header.get("format_version") != DATASET_FORMAT_VERSION:
            raise DatasetError(
                f"{path}: dataset format version {header.get('format_version')!r}, expected {DATASET_FORMAT_VERSION}"
            )
        missing = sorted(set(_ARRAYS) - set(arrays))
        if missing:
            raise DatasetError(f"{path}: dataset file without arrays {missing}")
        extra = {f.name: header[f.name] for f in fields(cls) if f.name not in _ARRAYS and f.name in header}
        return cls(**{name: arrays[name] for name in _ARRAYS}, **extra)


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


def _bag_transitions(
    log: LoopLog, runtime: PolicyRuntime, report: DropReport, bag_index: int, first_episode: int
) -> dict[str, list]:
    pairing = _pair(log, report)
    rows, n = pairing.rows, len(pairing.rows)
    report.samples_read += log.samples
    report.samples_kept += n
    config = runtime.env_config
    sample_time_ns = runtime.sample_time_s * 1e9

    why_not: list[str | None] = []  # None: controlled
    if len(log.detail_cutoff_code):
        codes = np.where(pairing.detail >= 0, log.detail_cutoff_code[np.maximum(pairing.detail, 0)], 0)
    else:  # the topic is there but holds no usable detail: every sample is then "no_detail"
        codes = np.zeros(len(pairing.detail), dtype=int)
    for index in range(n):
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

    sequence = log.sample_sequence[rows]
    stamps = log.sample_stamp_ns[rows]
    consecutive = (np.diff(sequence) == 1) & (
        np.abs(np.diff(stamps) - sample_time_ns) <= SAMPLE_STEP_RTOL * sample_time_ns
    )
    has_transition = [why_not[k] is None and k + 1 < n and bool(consecutive[k]) for k in range(n)]
    for k in range(n):
        if why_not[k] is None and not has_transition[k]:
            report.notes["controlled_without_next_sample"] += 1

    out: dict[str, list] = {name: [] for name in _ARRAYS}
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
    columns: dict[str, list] = {name: [] for name in _ARRAYS}
    episodes = 0
    for index, log in enumerate(logs):
        part = _bag_transitions(log, runtime, report, index, episodes)
        for name in _ARRAYS:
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
        name: np.asarray(columns[name], dtype=dtype).reshape(dims.get(name, (-1,))) for name, dtype in _ARRAYS.items()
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


# -- summary ----------------------------------------------------------------------------------------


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
    """The policy's observation scales, arm limit and upright band (env defaults where not given)."""
    from rl_hil.envs.qube import QubeObservationScales, QubeRewardWeights

    observation = {**vars(QubeObservationScales()), **dict(dataset.env_config.get("observation") or {})}
    reward = {**vars(QubeRewardWeights()), **dict(dataset.env_config.get("reward") or {})}
    return {
        "theta_dot_max_rad_s": float(observation["theta_dot_max_rad_s"]),
        "alpha_dot_max_rad_s": float(observation["alpha_dot_max_rad_s"]),
        "arm_limit_rad": float(reward["arm_limit_rad"]),
        "upright_band_rad": float(reward["upright_band_rad"]),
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


__all__ = [
    "COVERAGE_BINS",
    "SAMPLE_STEP_RTOL",
    "DatasetError",
    "DropReport",
    "EpisodeSpan",
    "TransitionDataset",
    "build_dataset",
    "cutoff_reason",
    "format_summary",
    "load_runtime",
    "read_bag",
    "summarize",
    "write_json",
]
