"""DC motor speed-loop tasks: the tutorial's DQN step task and DDPG tracking task.

Both envs step :class:`rl_hil.plants.dc_motor.DCMotorPlant` at Ts = 0.01 s with the voltage held
over the sample (ZOH) and follow a reference from :mod:`rl_hil.envs.signals`.
``render_mode`` None, ``"rgb_array"`` or ``"human"``: the rotor disc and the speed against the
reference (:mod:`rl_hil.envs.render`), at ``render_fps`` = 1 / Ts.

``rl_hil/DCMotorDQN-v0`` (tutorial §4)
| obs | signal             | unit  | range          |
| --- | ------------------ | ----- | -------------- |
| 0   | e_k = r_k − y_k    | rad/s | ±2·max(1, speed at 12 V, step amplitude); raw, as the tutorial's DQN input layer (no normalization) |
| 1   | y_k = ω_k          | rad/s | same bound     |
Action: Discrete(1201); index j applies V = 0.01·j, i.e. the tutorial's set 0:0.01:12 V.

``rl_hil/DCMotorTracking-v0`` (tutorial §5)
| obs | signal        | physical range            | normalized |
| --- | ------------- | ------------------------- | ---------- |
| 0   | y = ω         | [0, speed_max] rad/s      | [−1, 1]    |
| 1   | y_ref         | [0, speed_max] rad/s      | [−1, 1]    |
| 2   | ẏ (backward difference) | ±rate_max rad/s²  | [−1, 1]    |
| 3   | ẏ_ref (backward difference) | ±rate_max rad/s² | [−1, 1] |
Every entry is min–max normalized and clipped to [−1, 1] (a reference step gives a one-sample
spike Δr/Ts in ẏ_ref that saturates; that is the information the tutorial wants the agent to see).
Action: Box([−1, 1]) min–max mapped onto [V_min, V_max] = [0, 12] V.

Reward (both; the tutorial's negative LQR cost with the action fed back through a unit delay, so
the reward at k+1 pairs the new output with the voltage that produced it)

    r_{k+1} = −(Q_e e² + Q_ė ė² + R_u V_k²) + D,   D = flag if −band < e ≤ band else 0

with e = r − y, ė = ẏ_ref − ẏ (the tutorial's "extra term that penalizes oscillation"; zero weight
in the DQN task), V_k the voltage applied over the last sample, flag = 1, band = 0.02 rad/s.
The tutorial's weight values were lost with its equations; the defaults here are our choice:
Q_e = 0.01 (rad/s)⁻², Q_ė = 1e-4 (rad/s²)⁻² for tracking, R_u = 1e-5 V⁻². These are 1/100 of
the first choice (flag 100, Q_e 1): only the scale changed, so every ratio, every cost comparison
and the LQ-tracking design are the same, but the critic's targets (flag/(1 − γ) ≤ 100 at γ = 0.99)
now fit the tutorial's learning rates — at flag 100 the DQN critic needed millions of Adam steps
of LearnRate 1e-4 just to reach its targets' scale (issue 4).

Episodes: no termination in simulation; truncation after ``episode_steps`` (DQN 1000 = 10 s; the
tutorial's text says 100 s but 1000 × 0.01 s is 10 s; DDPG 600 = 6 s). With
``terminate_on_safety_limits`` (the real rig), an action outside its band terminates the episode.
Reset: speed uniform on [0, initial_speed_max] rad/s with the current at its steady-state value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from rl_hil.config.checks import ConfigError, from_mapping, require_int, require_non_negative, require_positive
from rl_hil.envs.normalization import MinMax
from rl_hil.envs.observation import ObservationSpec
from rl_hil.envs.render import MOTOR_FRAME_PX, MotorDrawing, Picture, check_render_mode, render_metadata
from rl_hil.envs.signals import ReferenceConfig, build_reference
from rl_hil.plants.dc_motor import DCMotorParameters, DCMotorPlant

DQN_VOLTAGE_STEP_V = 0.01
"""Spacing of the DQN action set 0:0.01:12 V."""


@dataclass(frozen=True)
class MotorRewardWeights:
    """Weights of the negative quadratic cost plus the in-band flag (see module docstring)."""

    error: float = 0.01
    """Q_e, per (rad/s)²."""
    error_rate: float = 1e-4
    """Q_ė, per (rad/s²)²; the tutorial's oscillation penalty of the DDPG task."""
    voltage: float = 1e-5
    """R_u, per V², on the voltage applied over the last sample."""
    band: float = 0.02
    """Half-width of the error band that earns the flag, rad/s."""
    flag: float = 1.0
    """D, reward added inside the band."""

    def __post_init__(self) -> None:
        require_non_negative(self, "error", "error_rate", "voltage", "band", "flag")


def motor_cost(error: Any, error_rate: Any, voltage: Any, weights: MotorRewardWeights) -> Any:
    """The quadratic cost alone, Q_e e² + Q_ė ė² + R_u V² (what validation sums as 'cost')."""
    return (
        weights.error * error * error
        + weights.error_rate * error_rate * error_rate
        + weights.voltage * voltage * voltage
    )


def motor_reward(error: Any, error_rate: Any, voltage: Any, weights: MotorRewardWeights) -> Any:
    """r = −cost + flag·[−band < e ≤ band]; scalars or arrays."""
    in_band = (error > -weights.band) & (error <= weights.band)
    return -motor_cost(error, error_rate, voltage, weights) + weights.flag * in_band


@dataclass(frozen=True)
class MotorObservationScales:
    """Physical ranges mapped onto [−1, 1] in the tracking observation."""

    speed_max_rad_s: float = 1.2
    """Upper end of y and y_ref; 0 is the lower end. 1.2 just covers the 1.199 rad/s reached at 12 V."""
    rate_max_rad_s2: float = 2.0
    """|ẏ| and |ẏ_ref| mapped to 1; the motor's fastest acceleration (12 V from rest) is 1.6 rad/s²."""

    def __post_init__(self) -> None:
        require_positive(self, "speed_max_rad_s", "rate_max_rad_s2")

    @property
    def speed(self) -> MinMax:
        return MinMax(0.0, self.speed_max_rad_s)

    @property
    def rate(self) -> MinMax:
        return MinMax.symmetric(self.rate_max_rad_s2)


def dqn_observation(speed: float, reference: float) -> np.ndarray:
    """[e, y] in rad/s, float32."""
    return np.array([reference - speed, speed], dtype=np.float32)


def tracking_observation(
    speed: Any, reference: Any, speed_rate: Any, reference_rate: Any, scales: MotorObservationScales
) -> np.ndarray:
    """[y, y_ref, ẏ, ẏ_ref] min–max normalized and clipped to [−1, 1], float32 (last axis)."""
    s, r = scales.speed, scales.rate
    raw = np.stack(
        [s.normalize(speed), s.normalize(reference), r.normalize(speed_rate), r.normalize(reference_rate)], axis=-1
    )
    return np.clip(raw, -1.0, 1.0).astype(np.float32)


def decode_tracking_observation(obs: np.ndarray, scales: MotorObservationScales) -> dict[str, float]:
    """Physical signals back from a tracking observation (exact inside the clip range)."""
    s, r = scales.speed, scales.rate
    return {
        "speed": float(s.denormalize(obs[0])),
        "reference": float(s.denormalize(obs[1])),
        "speed_rate": float(r.denormalize(obs[2])),
        "reference_rate": float(r.denormalize(obs[3])),
    }


@dataclass(frozen=True)
class MotorEnvConfig:
    """Configuration of both motor tasks; defaults are the tutorial's (per-task defaults below)."""

    motor: DCMotorParameters = field(default_factory=DCMotorParameters)
    sample_time_s: float = 0.01
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    episode_steps: int = 1000
    initial_speed_max_rad_s: float = 0.2
    """Reset draws ω₀ uniformly on [0, this] rad/s."""
    actuator_noise_std_v: float = 0.0
    """Standard deviation of white noise added to the applied voltage, V (0 = off)."""
    reward: MotorRewardWeights = field(default_factory=MotorRewardWeights)
    observation: MotorObservationScales = field(default_factory=MotorObservationScales)
    terminate_on_safety_limits: bool = False
    """Real-rig isDone: an action outside its band ends the episode (sim training leaves it off)."""

    def __post_init__(self) -> None:
        require_positive(self, "sample_time_s")
        require_int(self, "episode_steps", minimum=1)
        require_non_negative(self, "initial_speed_max_rad_s", "actuator_noise_std_v")
        if not isinstance(self.terminate_on_safety_limits, bool):
            raise ConfigError("MotorEnvConfig.terminate_on_safety_limits must be true or false")
        for name, cls in (
            ("motor", DCMotorParameters),
            ("reference", ReferenceConfig),
            ("reward", MotorRewardWeights),
            ("observation", MotorObservationScales),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"MotorEnvConfig.{name} must be a {cls.__name__}")


def dqn_default_config() -> MotorEnvConfig:
    """Tutorial DQN task: 1.0 rad/s step, 1000 steps, no oscillation term."""
    return MotorEnvConfig(
        reference=ReferenceConfig(kind="step", amplitude=1.0),
        episode_steps=1000,
        reward=MotorRewardWeights(error_rate=0.0),
    )


def tracking_default_config() -> MotorEnvConfig:
    """Tutorial DDPG task: random steps over 60 s, 600-step episodes."""
    return MotorEnvConfig(reference=ReferenceConfig(kind="random_steps"), episode_steps=600)


DQN_OBSERVATION = ObservationSpec(
    names=("speed_error_rad_s", "speed_rad_s"),
    units=("rad/s", "rad/s"),
    inputs=("speed_rad_s", "reference_rad_s"),
    build=dqn_observation,
    default_config=dqn_default_config,
    scales_of=None,
    action_map_of=None,
    action_to_voltage="action index j -> action_set[j] volts",
)
"""The DQN task's observation: raw [e, y] (module docstring); the action indexes the voltage set."""

TRACKING_OBSERVATION = ObservationSpec(
    names=("speed_norm", "reference_norm", "speed_rate_norm", "reference_rate_norm"),
    units=("1",) * 4,
    inputs=("speed_rad_s", "reference_rad_s", "speed_rate_rad_s2", "reference_rate_rad_s2"),
    build=tracking_observation,
    default_config=tracking_default_config,
    scales_of=lambda config: config.observation,
    action_map_of=lambda config: MinMax(config.motor.voltage_min_v, config.motor.voltage_max_v),
    action_to_voltage="min-max [-1, 1] -> [motor.voltage_min_v, motor.voltage_max_v]",
)
"""The tracking task's observation: :func:`tracking_observation` with the config's ``observation``
scales; the action a ↦ MinMax(V_min, V_max)(a) volts."""


class _MotorEnv(gym.Env):
    """Shared machinery of both motor tasks: plant, reference, noise, reward, episode bookkeeping."""

    metadata: dict[str, Any] = render_metadata(MotorEnvConfig.sample_time_s)
    """Class-level for gymnasium's registry; an instance's ``render_fps`` is 1 / its ``sample_time_s``."""
    default_config = staticmethod(dqn_default_config)

    def __init__(self, config: MotorEnvConfig | dict[str, Any] | None = None, render_mode: str | None = None):
        self.render_mode = check_render_mode(type(self).__name__, render_mode)
        self.config = from_mapping(MotorEnvConfig, config, self.default_config())
        self.metadata = {**self.metadata, **render_metadata(self.config.sample_time_s)}
        self._drawing: MotorDrawing | None = None  # made at the first frame (rl_hil.envs.render)
        # What the picture shows: the rotor angle integrated from the speed [rad], speed and
        # reference [rad/s], the voltage applied over the last step [V].
        self._shown = (0.0, 0.0, 0.0, 0.0)
        self.plant = DCMotorPlant(self.config.motor, self.config.sample_time_s)
        self._weights = self.config.reward
        self._reference_values: list[float] = []
        self._step = 0
        self._speed_prev = 0.0

    # Subclasses define the spaces and these three.
    def _voltage_from_action(self, action: Any) -> tuple[float, bool]:
        """(requested voltage, action was outside its band)."""
        raise NotImplementedError

    def _observation(self, speed: float, reference: float, speed_rate: float, reference_rate: float) -> np.ndarray:
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        cfg = self.config
        reference = build_reference(cfg.reference, self.np_random)
        times = np.arange(cfg.episode_steps + 1) * cfg.sample_time_s
        self._reference_values = reference(times).astype(float).tolist()
        speed0 = float(self.np_random.uniform(0.0, cfg.initial_speed_max_rad_s))
        if options and "speed_rad_s" in options:
            speed0 = float(options["speed_rad_s"])
        self.plant.reset(speed0)
        self._step = 0
        self._speed_prev = speed0
        r0 = self._reference_values[0]
        self._shown = (0.0, speed0, r0, 0.0)
        if self.render_mode == "human":
            self.render()
        return self._observation(speed0, r0, 0.0, 0.0), {"speed_rad_s": speed0, "reference_rad_s": r0}

    def step(self, action: Any):
        cfg = self.config
        requested, out_of_band = self._voltage_from_action(action)
        voltage = requested
        if cfg.actuator_noise_std_v > 0.0:
            voltage += float(self.np_random.normal(0.0, cfg.actuator_noise_std_v))
        voltage = self.plant.saturate(voltage)
        speed = self.plant.step(voltage)
        self._step += 1
        ts = cfg.sample_time_s
        reference = self._reference_values[self._step]
        speed_rate = (speed - self._speed_prev) / ts
        reference_rate = (reference - self._reference_values[self._step - 1]) / ts
        self._shown = (self._shown[0] + 0.5 * (speed + self._speed_prev) * ts, speed, reference, voltage)
        self._speed_prev = speed
        error = reference - speed
        error_rate = reference_rate - speed_rate
        reward = float(motor_reward(error, error_rate, voltage, self._weights))
        terminated = bool(cfg.terminate_on_safety_limits and out_of_band)
        truncated = self._step >= cfg.episode_steps
        info = {
            "speed_rad_s": speed,
            "reference_rad_s": reference,
            "voltage_v": voltage,
            "cost": float(motor_cost(error, error_rate, voltage, self._weights)),
            "action_out_of_band": out_of_band,
        }
        if self.render_mode == "human":
            self.render()
        return self._observation(speed, reference, speed_rate, reference_rate), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The picture of the current state (:mod:`rl_hil.envs.render`): an RGB uint8 (300, 600, 3)
        array under ``"rgb_array"``; drawn in a window under ``"human"`` (None); None without a mode."""
        if self.render_mode is None:
            return None
        if self._drawing is None:
            picture = Picture(self.render_mode, *MOTOR_FRAME_PX)
            self._drawing = MotorDrawing(picture, self.config.motor.max_speed_rad_s)
        self._drawing.draw(*self._shown)
        return self._drawing.picture.present()

    def close(self) -> None:
        if self._drawing is not None:
            self._drawing.picture.close()
            self._drawing = None


class DCMotorDQNEnv(_MotorEnv):
    """The tutorial's DQN task: observe [e, y], choose one of 1201 voltages 0:0.01:12 V."""

    observation_spec = DQN_OBSERVATION
    observation_names = DQN_OBSERVATION.names

    default_config = staticmethod(dqn_default_config)

    def __init__(self, config: MotorEnvConfig | dict[str, Any] | None = None, render_mode: str | None = None):
        super().__init__(config, render_mode)
        m = self.config.motor
        self.voltages = np.round(np.arange(m.voltage_min_v, m.voltage_max_v + 1e-9, DQN_VOLTAGE_STEP_V), 10)
        self.action_space = gym.spaces.Discrete(len(self.voltages))
        bound = np.float32(2.0 * max(self.config.motor.max_speed_rad_s, self.config.reference.amplitude, 1.0))
        self.observation_space = gym.spaces.Box(-bound, bound, shape=(2,), dtype=np.float32)

    def action_from_voltage(self, voltage: float) -> int:
        """Nearest action index for a voltage (used to run voltage controllers on this env)."""
        return int(np.argmin(np.abs(self.voltages - voltage)))

    def _voltage_from_action(self, action: Any) -> tuple[float, bool]:
        index = int(action)
        if not 0 <= index < len(self.voltages):
            raise ValueError(f"DQN action index must be in [0, {len(self.voltages) - 1}], got {action!r}")
        return float(self.voltages[index]), False

    def _observation(self, speed, reference, speed_rate, reference_rate):
        bound = float(self.observation_space.high[0])
        return np.clip(dqn_observation(speed, reference), -bound, bound)


class DCMotorTrackingEnv(_MotorEnv):
    """The tutorial's DDPG task: normalized [y, y_ref, ẏ, ẏ_ref], continuous action in [−1, 1]."""

    observation_spec = TRACKING_OBSERVATION
    observation_names = TRACKING_OBSERVATION.names

    default_config = staticmethod(tracking_default_config)

    def __init__(self, config: MotorEnvConfig | dict[str, Any] | None = None, render_mode: str | None = None):
        super().__init__(config, render_mode)
        self.action_map = TRACKING_OBSERVATION.action_map(self.config)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def action_from_voltage(self, voltage: float) -> np.ndarray:
        return np.array([np.clip(self.action_map.normalize(voltage), -1.0, 1.0)], dtype=np.float32)

    def _voltage_from_action(self, action: Any) -> tuple[float, bool]:
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {action!r}")
        out_of_band = abs(a) > 1.0
        return float(self.action_map.denormalize(min(max(a, -1.0), 1.0))), out_of_band

    def _observation(self, speed, reference, speed_rate, reference_rate):
        return tracking_observation(speed, reference, speed_rate, reference_rate, self.config.observation)
