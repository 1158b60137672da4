"""The closed loop in one process, in lockstep with the ``sim`` backend: what the ROS loop does per
control period, with the same rl_hil pieces the nodes call, on a simulated clock (an episode of 20 s
runs in well under a second of wall time).

Per control period (:func:`run_episodes`):

    sample = device.read()                                   # HAL: DeviceSample, checked (plant node)
    monitor.begin_sample / check_state                       # SafetyMonitor (policy node)
    raw a, V_actor = runtime.act(θ, α, θ̇, α̇)                  # PolicyRuntime: training's observation
    n = exploration.sample()                                 # ExplorationNoise [V]
    decision = monitor.finish_sample(a, V_actor, now, n)     # band on V_actor; clamp(V_actor + n); latch
    device.write_voltage(decision.command_v)                 # HAL (plant node, behind its gate)
    record sample, command, detail                           # what the recorder would bag

The middle four lines are :func:`rl_hil.runtime.policy_step.policy_step`, which the policy node
(``rl_hil_nodes.policy_node``) calls on every ``joint_states`` message and offline replay on every
logged sample too, so the loops cannot drift apart.

What lockstep leaves out, by design: transport and scheduling. The command is written at the
instant its sample was read (the ROS loop answers 1–3 ms later, so the board applies it a little
later there), host time is the simulated clock, so ``missed_deadline`` and ``stale_sample`` never
trip, and the plant node's command gate has nothing to refuse (every sample is answered at once,
well-formed, within the voltage limit). Everything else — the board model with its watchdog, wire
codec and real-style mismatches, the HAL's checks and velocity estimates, the safety monitor, the
actor — is the code the rig runs.

Episodes: each starts from hanging at rest plus uniform noise of ±``initial_noise`` on every state
entry (rad, rad/s; the env's reset, :class:`rl_hil.envs.qube.QubeSwingUpEnv`) or from the given
``initial_states``, on a fresh sim device (amplifier enabled at 0 V first, as the plant node's
activate does), a fresh :class:`~rl_hil.safety.cutoffs.SafetyMonitor` (an operator re-arms between
episodes) and the exploration noise reset to 0 (its random stream continues). It runs
``episode_s`` of samples, or ends :data:`CUTOFF_TAIL_S` after a cutoff latches (samples still read
and answered with 0 V, as the real loop keeps doing, then the episode ends even if that passes
``episode_s``). The device then closes (0 V, amplifier off). A HAL error (a fault the sim's
:class:`~rl_hil.board.virtual_qube.FaultConfig` injected) ends the episode the same way, 0 V, with
the error in :attr:`EpisodeResult.device_fault`.

The bag (``bag_path``: a :class:`rl_hil.data.loop_bag.LoopBagWriter`; or any ``recorder`` with its
methods) holds one device session as the recorder would have bagged it:

- stamps are device time in integer ns, ``round(seconds · 1e9)`` as ``stamp_from_seconds`` does; each
  episode's device clock is shifted by a whole number of seconds so that time increases
  monotonically across episodes, with a gap of at least :data:`EPISODE_GAP_S` between the last
  sample of one episode and the first of the next (a reader splits episodes there);
- sample sequence numbers **continue**: each episode's are shifted by the previous episode's last
  one, so they increase strictly across the whole bag (within an episode, consecutive);
- per answered sample: ``joint_states``, ``voltage_command`` (the decision's voltage) and
  ``policy/detail`` [stamp, raw a, requested V, command V, cutoff code]; bag time = the wall clock
  at the start of the run plus the sample's stamp (the run laid out as if it ran in real time), the
  command 1 ns and the detail 2 ns after their sample, so every reader sees them in loop order;
- ``diagnostics``: ``lockstep/policy_node`` at each episode's start and end and at once on a cutoff
  (``latched_reason``, the monitor's counters, ``commands_published`` and ``details_published`` over
  the run), and ``lockstep/plant_node`` at each episode's end (``samples_published`` over the run),
  so :func:`rl_hil.loop.report.count_checks` applies to a lockstep bag as to a bringup bag.

Metrics (:func:`episode_metrics`, from arrays; the lead's bench reuses it):

| field               | definition                                                                 |
| ------------------- | -------------------------------------------------------------------------- |
| time_to_upright_s   | time of the first sample with \\|wrap(α)\\| < 10°, from the episode's first sample [s]; None if never |
| upright_fraction    | fraction of the episode's samples with \\|wrap(α)\\| < 10°                   |
| max_abs_theta_deg   | max \\|θ\\| over the episode [deg]                                           |
| held_to_end         | no cutoff, and the last ``hold_s`` (1 s; the whole episode if shorter) is upright with \\|θ\\| < the arm limit (150°) |
| cutoff              | the latched cutoff reason, or None                                          |
| steps               | samples answered in the episode (the 0 V tail after a cutoff included)     |
| episode_return      | Σ_k qube_reward(state_{k+1}, V_k): the env's reward on the logged states (HAL estimates of the rates) and commanded voltages |
| upright_from_s      | start of the final upright stretch within the arm limit, if ``held_to_end``; else None [s] |

A run succeeds (``EpisodeResult.succeeded(upright_within_s)``) as a validation run does: held to the
end, upright from ≤ ``upright_within_s``, \\|θ\\| < 150° throughout.

Sign conventions and units as in :mod:`rl_hil.plants.qube` (θ counter-clockwise from above, α = 0
upright, π hanging).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rl_hil.board.virtual_qube import VirtualQubeConfig
from rl_hil.config.checks import ConfigError, require_non_negative, require_positive
from rl_hil.data.loop_topics import JOINT_NAMES, stamp_ns_from_seconds
from rl_hil.envs.qube import QubeRewardWeights, qube_reward
from rl_hil.hal.device import DeviceConfig, create_device
from rl_hil.hal.errors import HalError
from rl_hil.hal.sample import DeviceSample
from rl_hil.plants.qube import ARM_TRAVEL_DEG, wrap_angle
from rl_hil.runtime.exploration import ExplorationNoise, ExplorationOptions
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.runtime.policy_step import StepOutcome, policy_step
from rl_hil.safety.cutoffs import SafetyLimits, SafetyMonitor, check_saturation, cutoff_code

EPISODE_GAP_S = 1.0
"""Least device-time gap between the last sample of an episode and the first of the next [s]."""
CUTOFF_TAIL_S = 0.2
"""How long an episode goes on after a cutoff latched, answering every sample with 0 V [s]."""
UPRIGHT_ANGLE_RAD = math.radians(10.0)
"""\\|wrap(α)\\| below this counts as upright (the env's flag band, rl_hil.evaluation.response's metric)."""
HOLD_S = 1.0
"""The final stretch that must stay upright for ``held_to_end`` [s] (rl_hil.evaluation.response's ``hold_s``)."""
DIAGNOSTIC_OK, DIAGNOSTIC_WARN, DIAGNOSTIC_ERROR = 0, 1, 2
"""``diagnostic_msgs/DiagnosticStatus`` levels."""


# -- configuration and results -----------------------------------------------------------------------


@dataclass(frozen=True)
class LockstepConfig:
    """What :func:`run_episodes` runs (YAML-friendly: nested mappings for ``device`` and ``safety``)."""

    policy_file: str = "models/ppo_qube/policy.npz"
    """Exported actor (``.npz``); a relative path is taken from the working directory, checked at run."""
    control_rate_hz: float = 100.0
    """Loop rate [Hz]; must equal 1 / the policy's sample time (PolicyRuntime checks)."""
    device: VirtualQubeConfig = field(default_factory=VirtualQubeConfig)
    """The sim board (``profile``, ``real_style``, ``faults``, ``physics_rate_hz``, …). Set per
    episode by the run, whatever is given here: ``state_rate_hz`` (= ``control_rate_hz``),
    ``initial_state`` and ``seed``."""
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    """The policy-side cutoffs (``deadline_s`` and ``max_sample_gap_s`` cannot trip in lockstep)."""
    exploration_std_v: float = ExplorationOptions.exploration_std_v
    """Stationary std of the exploration noise on the actor's volts [V]; 0 = off (the defaults of
    these three: the policy node's, :class:`~rl_hil.runtime.exploration.ExplorationOptions`)."""
    exploration_max_v: float = ExplorationOptions.exploration_max_v
    """Hard bound on \\|noise\\| [V]."""
    exploration_correlation_s: float = ExplorationOptions.exploration_correlation_s
    """Time constant of the noise [s]; 0 = white."""
    initial_noise: float = 0.05
    """Half-width of the uniform noise on each entry of the hanging start state (rad, rad/s)."""

    def __post_init__(self) -> None:
        if not isinstance(self.policy_file, (str, Path)) or not str(self.policy_file):
            raise ConfigError(f"LockstepConfig.policy_file must be a path, got {self.policy_file!r}")
        require_positive(self, "control_rate_hz")
        require_non_negative(
            self, "exploration_std_v", "exploration_max_v", "exploration_correlation_s", "initial_noise"
        )
        for name, cls in (("device", VirtualQubeConfig), ("safety", SafetyLimits)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"LockstepConfig.{name} must be a {cls.__name__}")
        if self.device.plant != "pendulum":
            raise ConfigError(
                f"LockstepConfig.device.plant must be 'pendulum' (the policy runtime's), got {self.device.plant!r}"
            )


@dataclass(frozen=True)
class EpisodeResult:
    """One episode's metrics (module docstring) and where it lies in the bag."""

    time_to_upright_s: float | None
    upright_fraction: float
    max_abs_theta_deg: float
    held_to_end: bool
    cutoff: str | None
    steps: int
    episode_return: float
    first_stamp_ns: int | None = None
    """Stamp of the episode's first answered sample in the bag [ns of (shifted) device time]."""
    last_stamp_ns: int | None = None
    initial_state: tuple[float, float, float, float] | None = None
    """(θ, α, θ̇, α̇) the sim device started from [rad, rad/s]."""
    device_fault: str | None = None
    """The HAL error that ended the episode, or None."""
    upright_from_s: float | None = None
    """Start of the final upright stretch within the arm limit [s from the first sample], if the
    episode was ``held_to_end``; None otherwise."""

    def succeeded(self, upright_within_s: float) -> bool:
        """Validation's success, judged by :func:`rl_hil.evaluation.compare.is_success`: upright from
        some time ≤ ``upright_within_s`` to the end, |θ| below the arm limit throughout, no cutoff
        (``held_to_end`` holds none)."""
        from rl_hil.evaluation.compare import is_success  # the validation code, only when a run is judged

        upright_from_s = math.inf if self.upright_from_s is None else self.upright_from_s
        metrics = {"held_to_end": self.held_to_end, "max_abs_theta_deg": self.max_abs_theta_deg,
                   "upright_from_s": upright_from_s}  # fmt: skip
        return is_success(metrics, upright_within_s)


def episode_metrics(
    time_s: Any,
    states: Any,
    command_v: Any,
    *,
    cutoff: str | None = None,
    reward: QubeRewardWeights | None = None,
    arm_limit_rad: float = math.radians(ARM_TRAVEL_DEG),
    hold_s: float = HOLD_S,
) -> EpisodeResult:
    """The metrics of one episode from arrays: ``time_s`` (N,) sample times [s] (any origin: counted
    from the first), ``states`` (N, 4) [θ, α, θ̇, α̇] (rad, rad/s), ``command_v`` (N,) the voltage
    answering each sample [V]; ``cutoff`` the latched reason if any; ``reward`` the env's weights
    (default: the env's); ``arm_limit_rad`` for ``held_to_end``; ``hold_s`` [s]."""
    t = np.asarray(time_s, dtype=float).reshape(-1)
    x = np.asarray(states, dtype=float).reshape(-1, 4)
    v = np.asarray(command_v, dtype=float).reshape(-1)
    if not (len(t) == len(x) == len(v)):
        raise ValueError(f"episode_metrics: {len(t)} times, {len(x)} states and {len(v)} voltages differ in length")
    if len(t) == 0:
        return EpisodeResult(None, 0.0, 0.0, False, cutoff, 0, 0.0)
    t = t - t[0]
    upright = np.abs(wrap_angle(x[:, 1])) < UPRIGHT_ANGLE_RAD
    first = int(np.argmax(upright)) if upright.any() else None
    held = upright & (np.abs(x[:, 0]) < arm_limit_rad)
    trailing = len(held) if held.all() else int(np.argmax(held[::-1] == 0))
    if len(t) > 1:
        hold_samples = max(1, round(hold_s / float(np.median(np.diff(t)))))
    else:
        hold_samples = 1
    held_to_end = bool(cutoff is None and trailing >= min(hold_samples, len(held)))
    weights = reward if reward is not None else QubeRewardWeights()
    nxt = x[1:]
    rewards = qube_reward(nxt[:, 0], nxt[:, 1], nxt[:, 2], nxt[:, 3], v[:-1], weights)
    return EpisodeResult(
        time_to_upright_s=None if first is None else float(t[first]),
        upright_fraction=float(np.mean(upright)),
        max_abs_theta_deg=float(np.degrees(np.max(np.abs(x[:, 0])))),
        held_to_end=held_to_end,
        cutoff=cutoff,
        steps=int(len(t)),
        episode_return=float(np.sum(rewards)),
        upright_from_s=float(t[len(t) - trailing]) if held_to_end else None,
    )


# -- recording -------------------------------------------------------------------------------------


class LoopRecorder(Protocol):
    """What the run records into (:class:`rl_hil.data.loop_bag.LoopBagWriter` has these methods)."""

    def write_sample(self, sample: DeviceSample, bag_time_ns: int) -> None: ...

    def write_command(self, stamp_ns: int, volts: float, bag_time_ns: int) -> None: ...

    def write_detail(
        self, stamp_ns: int, raw_action: float, requested_v: float, command_v: float, cutoff_code: int, bag_time_ns: int
    ) -> None: ...

    def write_diagnostics(
        self, name: str, level: int, message: str, values: dict[str, str], bag_time_ns: int
    ) -> None: ...


class _Session:
    """The run's bag-side bookkeeping: time shift per episode, counters over the run."""

    def __init__(self, recorder: LoopRecorder | None) -> None:
        self.recorder = recorder
        self.bag_origin_ns = time.time_ns()
        self.time_offset_s = 0.0
        self.sequence_offset = 0
        self.last_time_s: float | None = None
        self.last_sequence = 0
        self.samples = self.commands = self.details = 0

    def start_episode(self) -> None:
        if self.last_time_s is not None:
            # whole seconds keep the shifted stamps readable (episode k starts near an integer)
            self.time_offset_s = float(math.ceil(self.last_time_s + EPISODE_GAP_S))
            self.sequence_offset = self.last_sequence

    def shift(self, sample: DeviceSample) -> DeviceSample:
        shifted = dataclasses.replace(
            sample,
            device_time_s=self.time_offset_s + sample.device_time_s,
            sequence=self.sequence_offset + sample.sequence,
        )
        self.last_time_s, self.last_sequence = shifted.device_time_s, shifted.sequence
        return shifted

    def record(self, sample: DeviceSample, stamp_ns: int, outcome: StepOutcome) -> None:
        self.samples += 1
        self.commands += 1
        self.details += 1
        if self.recorder is None:
            return
        bag_ns = self.bag_origin_ns + stamp_ns
        decision = outcome.decision
        self.recorder.write_sample(sample, bag_ns)
        self.recorder.write_command(stamp_ns, decision.command_v, bag_ns + 1)
        self.recorder.write_detail(
            stamp_ns,
            outcome.raw_action,
            outcome.requested_v,
            decision.command_v,
            cutoff_code(decision.cutoff),
            bag_ns + 2,
        )

    def diagnostics(self, name: str, level: int, message: str, values: dict[str, Any], stamp_ns: int) -> None:
        if self.recorder is not None:
            text = {key: str(value) for key, value in values.items()}
            self.recorder.write_diagnostics(f"lockstep/{name}", level, message, text, self.bag_origin_ns + stamp_ns + 3)


# -- the run -----------------------------------------------------------------------------------------


def _episode_seeds(seed: int, episodes: int) -> list[tuple[tuple[float, float, float, float], int]]:
    """Per episode: the random start offsets (uniform in [−1, 1]⁴, scaled later) and a device seed."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    return [
        (tuple(float(u) for u in rng.uniform(-1.0, 1.0, 4)), int(rng.integers(0, 2**31 - 1))) for _ in range(episodes)
    ]


def run_episodes(
    config: LockstepConfig,
    episodes: int,
    episode_s: float,
    seed: int,
    bag_path: str | Path | None = None,
    initial_states: Sequence[Sequence[float]] | None = None,
    *,
    recorder: LoopRecorder | None = None,
) -> list[EpisodeResult]:
    """Run ``episodes`` episodes of ``episode_s`` seconds of the policy in ``config`` (module
    docstring); record into a new bag at ``bag_path`` or into ``recorder`` (not both). ``seed``
    fixes the start states, the device noise and the exploration noise; ``initial_states`` (one
    (θ, α, θ̇, α̇) per episode) replaces the random starts. Returns one result per episode."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError(f"run_episodes: episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(episode_s, bool) or not isinstance(episode_s, (int, float)) or not (0 < episode_s < math.inf):
        raise ConfigError(f"run_episodes: episode_s must be a finite time > 0 s, got {episode_s!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"run_episodes: seed must be an integer >= 0, got {seed!r}")
    if bag_path is not None and recorder is not None:
        raise ConfigError("run_episodes: give bag_path or recorder, not both")
    starts = _start_states(config, episodes, seed, initial_states)
    runtime = PolicyRuntime.load(
        Path(config.policy_file), control_rate_hz=config.control_rate_hz, joint_names=JOINT_NAMES
    )
    check_saturation(config.safety, runtime.voltage_limit_v, "LockstepConfig.safety.saturation_v")
    exploration = ExplorationNoise(
        config.exploration_std_v,
        config.exploration_max_v,
        config.exploration_correlation_s,
        runtime.sample_time_s,
        np.random.default_rng(np.random.SeedSequence([seed, 1])),
    )
    owned = None
    if bag_path is not None:
        from rl_hil.data.loop_bag import LoopBagWriter  # the bag writer (and rosbags) only when recording

        owned = recorder = LoopBagWriter(bag_path)
    session = _Session(recorder)
    results = []
    try:
        for index, (state, device_seed) in enumerate(starts):
            results.append(_run_episode(config, runtime, exploration, session, index, state, device_seed, episode_s))
    finally:
        if owned is not None:
            owned.close()
    return results


def _start_states(
    config: LockstepConfig, episodes: int, seed: int, initial_states: Sequence[Sequence[float]] | None
) -> list[tuple[tuple[float, float, float, float], int]]:
    drawn = _episode_seeds(seed, episodes)
    if initial_states is None:
        h = config.initial_noise
        return [((h * u[0], math.pi + h * u[1], h * u[2], h * u[3]), device_seed) for u, device_seed in drawn]
    given = [tuple(float(x) for x in state) for state in initial_states]
    if len(given) != episodes or not all(len(s) == 4 and all(math.isfinite(x) for x in s) for s in given):
        raise ConfigError(
            f"run_episodes: initial_states must be {episodes} states of 4 finite numbers, got {initial_states!r}"
        )
    return [(state, device_seed) for state, (_, device_seed) in zip(given, drawn, strict=True)]  # type: ignore[misc]


def _run_episode(
    config: LockstepConfig,
    runtime: PolicyRuntime,
    exploration: ExplorationNoise,
    session: _Session,
    index: int,
    initial_state: tuple[float, float, float, float],
    device_seed: int,
    episode_s: float,
) -> EpisodeResult:
    rate = config.control_rate_hz
    board = dataclasses.replace(config.device, state_rate_hz=rate, initial_state=initial_state, seed=device_seed)
    sim = {**dataclasses.asdict(board), "step_s": 1.0 / rate}
    device = create_device(DeviceConfig(backend="sim", voltage_limit_v=board.voltage_limit_v, sim=sim))
    monitor = SafetyMonitor(config.safety)
    exploration.reset()
    session.start_episode()
    steps = max(1, round(episode_s * rate))
    tail = max(1, round(CUTOFF_TAIL_S * rate))
    times, states, volts = [], [], []
    first_stamp = last_stamp = None
    fault = None
    try:
        device.open()
        device.enable()
        end = steps
        for k in range(steps + tail):  # bounded: a cutoff moves the end to tail samples later
            if k >= end:
                break
            sample = session.shift(device.read())
            stamp_ns = stamp_ns_from_seconds(sample.device_time_s)
            arrival = sample.host_time_s  # the sim clock: the command leaves at the sample's instant
            outcome = policy_step(monitor, runtime, exploration, stamp_ns, arrival, sample.state, lambda t=arrival: t)
            device.write_voltage(outcome.decision.command_v)
            if first_stamp is None:
                first_stamp = stamp_ns
                session.diagnostics(
                    "policy_node",
                    DIAGNOSTIC_OK,
                    f"episode {index}: running",
                    _policy_values(session, monitor, index),
                    stamp_ns,
                )
            last_stamp = stamp_ns
            session.record(sample, stamp_ns, outcome)
            times.append((stamp_ns - first_stamp) * 1e-9)  # from the episode's first sample, on the ns grid
            states.append(sample.state)
            volts.append(outcome.decision.command_v)
            if outcome.decision.newly_latched:
                end = k + 1 + tail  # the 0 V tail runs in full, past episode_s if need be
                session.diagnostics(
                    "policy_node", DIAGNOSTIC_ERROR, f"cutoff: {monitor.latched} (0 V)",
                    _policy_values(session, monitor, index), stamp_ns,
                )  # fmt: skip
    except HalError as error:
        fault = f"{type(error).__name__}: {error}"
    finally:
        device.close()  # 0 V with the amplifier off, on every path
    if last_stamp is not None:
        level = DIAGNOSTIC_ERROR if monitor.latched or fault else DIAGNOSTIC_WARN
        message = f"episode {index} ended: 0 V" + (f"; latched: {monitor.latched}" if monitor.latched else "")
        session.diagnostics("policy_node", level, message, _policy_values(session, monitor, index), last_stamp)
        plant = {"samples_published": session.samples, "episode": index, "fault": fault or ""}
        session.diagnostics("plant_node", DIAGNOSTIC_ERROR if fault else DIAGNOSTIC_OK, message, plant, last_stamp)
    result = episode_metrics(
        times, np.asarray(states).reshape(-1, 4), volts, cutoff=monitor.latched,
        reward=runtime.env_config.reward, arm_limit_rad=config.safety.arm_limit_rad,
    )  # fmt: skip
    return dataclasses.replace(
        result, first_stamp_ns=first_stamp, last_stamp_ns=last_stamp, initial_state=initial_state, device_fault=fault
    )


def _policy_values(session: _Session, monitor: SafetyMonitor, index: int) -> dict[str, Any]:
    return {
        "episode": index,
        "latched_reason": monitor.latched or "",
        "commands_published": session.commands,
        "details_published": session.details,
        **monitor.counters(),
    }


__all__ = [
    "CUTOFF_TAIL_S",
    "EPISODE_GAP_S",
    "EpisodeResult",
    "LockstepConfig",
    "LoopRecorder",
    "episode_metrics",
    "run_episodes",
]
