"""The transitions of logged runs as arrays, and their ``.npz`` file (``rl-hil dataset --out``).

A :class:`TransitionDataset` holds one row per transition (and :class:`DropReport` what did not make one), episodes contiguous (how the rows are
rebuilt from loop bags: :mod:`rl_hil.data.dataset`). :meth:`TransitionDataset.save` writes the arrays
of :data:`ARRAYS` and a JSON header (format, version, bags, env id, observation layout, policy file,
sample time, voltage limit, the policy's resolved env config); :meth:`TransitionDataset.load` reads
that file back and refuses any other with :class:`DatasetError`.

Observations are float32 (N, observation_dim) in the policy's layout (``observation_names``);
actions float32 (N, 1); rewards float32 (N,); stamps int64 ns; states float64 (N, 4) [θ, α, θ̇, α̇]
(rad, rad/s, :mod:`rl_hil.plants.qube` conventions: α = 0 upright).
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rl_hil.atomic_file import write_atomically

DATASET_FORMAT = "rl_hil.transitions"
DATASET_FORMAT_VERSION = 1


class DatasetError(ValueError):
    """The bags or the policy file cannot give a dataset; the message says which and why."""


class EpisodeSpan(NamedTuple):
    """One episode's transitions: ``dataset[start:stop]``."""

    episode_id: int
    start: int
    stop: int
    terminated: bool

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


ARRAYS = {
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
"""The arrays of a dataset (one row per transition) and their dtypes, in file order."""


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
        for name, dtype in ARRAYS.items():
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
        arrays = {name: getattr(self, name) for name in ARRAYS}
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
        missing = sorted(set(ARRAYS) - set(arrays))
        if missing:
            raise DatasetError(f"{path}: dataset file without arrays {missing}")
        extra = {f.name: header[f.name] for f in fields(cls) if f.name not in ARRAYS and f.name in header}
        return cls(**{name: arrays[name] for name in ARRAYS}, **extra)


__all__ = ["ARRAYS", "DATASET_FORMAT", "DATASET_FORMAT_VERSION", "DatasetError", "EpisodeSpan", "TransitionDataset"]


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
