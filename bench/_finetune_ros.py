"""``bench/finetune_loop.py --loop ros``: the workflow's deploy / record / measure steps through the
ROS 2 processes (:class:`rl_hil_nodes.bringup.Bringup`: virtual QUBE over slcan, plant node, policy
node, recorder), in real time.

One bringup per board profile stays up for the whole seed: the plant node, the board and the
recorder are never restarted. Episodes are separated the way they are on a rig: deactivate the
policy node (the plant gate then writes 0 V), wait ``settle_s`` for the pendulum to hang still, re-arm
a latched cutoff, redeploy (policy file and exploration parameters through the policy node's
lifecycle: deactivate, cleanup, configure, activate), run ``episode_s``. Each round's samples are
read back from the recorder's bag; an episode is a run of samples the policy answered.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rl_hil.data.loop_bag import read_loop_bag
from rl_hil.loop.lockstep import episode_metrics
from rl_hil.safety.cutoffs import CUTOFF_REASONS

SETTLE_S = 6.0
"""Motor at 0 V before an episode [s]: the courseware pendulum's swing decays as e^(−1.9 t)."""


def _device_mapping(device) -> dict:
    from dataclasses import asdict

    values = asdict(device)
    values.pop("state_rate_hz", None)  # bringup sets it from the control rate
    values.pop("initial_state", None)
    return values


def episodes_from_log(log) -> list:
    """Episode metrics of a loop bag: each maximal run of samples answered by a policy detail."""
    by_stamp = {int(s): i for i, s in enumerate(log.detail_sample_stamps_ns()) if s >= 0}
    order = np.argsort(log.sample_stamp_ns, kind="stable")
    period_ns = np.median(np.diff(log.sample_stamp_ns[order])) if log.samples > 1 else 1e7
    runs, current, last = [], [], None
    for index in order:
        stamp = int(log.sample_stamp_ns[index])
        if stamp not in by_stamp or log.sample_problem[index]:
            continue
        if last is not None and stamp - last > 5 * period_ns:
            runs.append(current)
            current = []
        current.append(index)
        last = stamp
    if current:
        runs.append(current)
    results = []
    for run in runs:
        details = [by_stamp[int(log.sample_stamp_ns[i])] for i in run]
        codes = log.detail_cutoff_code[details].astype(int)
        first_cut = int(np.argmax(codes > 0)) if np.any(codes > 0) else None
        cutoff = None if first_cut is None else CUTOFF_REASONS[codes[first_cut] - 1]
        stop = len(run) if first_cut is None else first_cut + 1
        results.append(
            episode_metrics(
                log.sample_stamp_ns[run][:stop] * 1e-9,
                log.sample_states[run][:stop],
                log.detail_command_v[details][:stop],
                cutoff=cutoff,
            )
        )
    return results


class _Session:
    """One bringup on one board, up until the bench closes it."""

    def __init__(self, out: Path, device, policy: Path, split_s: float) -> None:
        from rl_hil_nodes.bringup import Bringup, BringupConfig

        config = BringupConfig(
            duration_s=1.0,
            policy_file=str(policy),
            device=_device_mapping(device),
            recorder={"max_split_duration_s": float(split_s)},
            output_dir=str(out),
        )
        self.bringup = Bringup(config)
        self.bringup.start()  # the policy is active from here: deactivate until the first episode
        self.bringup.deactivate_policy()
        # Those first answered samples are no episode: skip them once the recorder has closed the
        # split that holds them.
        self.bringup.supervise(split_s + 1.0)
        self.runs_seen = len(episodes_from_log(read_loop_bag(self.bringup.bag_path)))

    def episodes(self, policy: Path, episodes: int, episode_s: float, settle_s: float, seed: int, std_v: float) -> list:
        b = self.bringup
        for index in range(episodes):
            b.supervise(settle_s)  # motor at 0 V: the pendulum comes to hang still
            # A cutoff of the last episode is re-armed only once the new policy is active and sees
            # samples (nothing re-enables the motor by itself).
            b.redeploy(
                policy, rearm=True, exploration_std_v=float(std_v), exploration_seed=(int(seed) * 1000 + index) % 2**31
            )
            b.supervise(episode_s)
            b.deactivate_policy()
        b.supervise(settle_s)  # the recorder closes the split holding the last episode meanwhile
        log = read_loop_bag(b.bag_path)
        runs = episodes_from_log(log)
        new = runs[self.runs_seen :]
        self.runs_seen = len(runs)
        if len(new) != episodes:
            print(f"  warning: {len(new)} answered runs in the bag for {episodes} episodes", flush=True)
        return new

    def close(self) -> None:
        self.bringup.stop()


class RosLoop:
    """Deploy / record / measure through the ROS processes; one session per board profile."""

    name = "ros"

    def __init__(self, eval_episode_s: float, collect_episode_s: float, out: Path, settle_s: float = SETTLE_S) -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before anything starts rclpy
        self.eval_episode_s, self.collect_episode_s = eval_episode_s, collect_episode_s
        self.out = out
        self.settle_s = settle_s
        self.sessions: dict[str, _Session] = {}
        self.sessions_started = 0

    def _session(self, device, policy: Path) -> _Session:
        key = repr(device)
        if key not in self.sessions:
            # One rclpy context per process: a bringup on another board closes the previous one.
            for other in list(self.sessions):
                self.sessions.pop(other).close()
            split_s = min(self.settle_s - 1.0, self.eval_episode_s, self.collect_episode_s)
            self.sessions[key] = _Session(self.out / f"ros_session{self.sessions_started}", device, policy, split_s)
            self.sessions_started += 1
        return self.sessions[key]

    def evaluate(self, policy: Path, device, starts, seed: int) -> list:
        """Greedy episodes' metrics, one per start (``finetune_loop.summarize`` sums them up). The
        starts are not set on a running board: each episode starts where the pendulum settled."""
        session = self._session(device, policy)
        return session.episodes(policy, len(starts), self.eval_episode_s, self.settle_s, seed, 0.0)

    def collect(self, policy: Path, device, episodes: int, seed: int, bag: Path, std_v: float) -> tuple[list, Path]:
        """Episodes with exploration noise: (their metrics, the session's bag; ``bag`` is not used:
        the session records one bag for all its episodes)."""
        session = self._session(device, policy)
        results = session.episodes(policy, episodes, self.collect_episode_s, self.settle_s, seed, std_v)
        return results, session.bringup.bag_path

    def close(self) -> None:
        for key in list(self.sessions):
            self.sessions.pop(key).close()
