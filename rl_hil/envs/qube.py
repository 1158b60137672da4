"""QUBE-Servo 2 swing-up and balance: the tutorial's DDPG task on the nonlinear pendulum.

``rl_hil/QubeSwingUp-v0`` steps :mod:`rl_hil.plants.qube` (sign conventions there: α = 0 upright)
at Ts = 0.01 s with 10 RK4 sub-steps, the voltage held over the period. ``QubeSwingUpVectorEnv``
steps a batch of them together with numpy arrays, same code.

``render_mode`` None, ``"rgb_array"`` or ``"human"`` (the vector env: None or ``"rgb_array"``): the
arm and pendulum from above and from the side with the applied voltage, drawn by
:mod:`rl_hil.envs.render` at ``render_fps`` = 1 / Ts; rendering never changes stepping.

Observation (6 signals, float32, every entry in [−1, 1])
| obs | signal           | why                                                                  |
| --- | ---------------- | -------------------------------------------------------------------- |
| 0   | sin θ            | the tutorial feeds sin and cos of the angles instead of the angles:  |
| 1   | cos θ            | continuous across ±π and already bounded, nothing left to learn      |
| 2   | sin α            | (θ is unambiguous through sin/cos since the arm travel is ±150°)     |
| 3   | cos α            | cos α = 1 upright, −1 hanging                                        |
| 4   | θ̇ / θ̇_max        | min–max normalized with θ̇_max = 30 rad/s (free-running arm at 12 V: ~22 rad/s tutorial set, ~30 courseware), clipped |
| 5   | α̇ / α̇_max        | α̇_max = 40 rad/s (a full swing through upright peaks near 25 rad/s), clipped |

(The tutorial's text says six signals while its code declares eight; the two extra entries of its
``obsInfo`` are not described, so rl_hil uses the six it names.)

Action: Box([−1, 1]) ↦ V = 12·a volts (min–max, symmetric). The voltage applied over the step,
after optional actuator white noise, is saturated to ±12 V.

Reward (tutorial: weighted quadratic cost of both angles, both rates and the previous action, plus
a +100 flag upright)

    r_{k+1} = −(q_θ min(|θ|, π)² + q_α α² + q_θ̇ θ̇² + q_α̇ α̇² + r_V V_k²)
              + flag·[|α| < upright_band] − arm_penalty·[|θ| > arm limit]

with α wrapped to [−π, π) and V_k the voltage applied over the last period (the tutorial's unit
delay). Weights are our choice (the tutorial's were lost): q_θ 1e-3, q_α 1e-2, q_θ̇ 1e-5,
q_α̇ 1e-5, r_V 1e-5 V⁻², flag 1, band 10°, arm penalty 1 beyond ±150°.

Two deliberate departures from a plain quadratic, both found necessary in training (issue 4):
- The θ term is bounded (θ clipped to ±π inside the cost) and the arm limit is charged by a
  constant penalty instead: with an unbounded θ², an exploring agent that spins the arm meets costs
  of 10³–10⁴ per step and the critic's targets never settle. Beyond ±π the observation (sin θ, cos θ)
  cannot tell θ anyway.
- The scale is 1/100 of the first choice (flag 100, q_α 1): rewards per step stay within about
  [−1.2, 1], so the critic's targets at γ = 0.99 stay within ±100 and the default learning rates
  and gradient thresholds fit. Only the scale changed; the ratios of the quadratic weights did not.

Two options, both off by default, tried in issue 4 to get training out of the hanging optimum
(docs/training.md has the runs): an energy term q_E e² in the cost, e the pendulum's normalized
energy error (−1 hanging at rest, 0 upright at rest; no shipped config uses it), and
``exploring_starts`` (α drawn over the whole circle at reset), which
``config/train/ddpg_qube_exploring.yaml`` trains with.

Episodes: 2000 steps (20 s), truncated. With ``terminate_on_safety_limits`` (the real rig's
isDone): |θ| beyond the arm limit (±150°) or a requested action outside [−1, 1] terminates, and the
last reward is charged ``termination_penalty`` (100). The tutorial trains without termination
(isDone = 0) and so does ``config/train/ddpg_qube.yaml``: trained with termination (issue 4), the
agent learned to keep the arm inside its limit but had not learned to swing up after 75,000 steps,
where the same config without termination swings up by 60,000.

Actuator effects, off by default: ``transport_delay_s`` (whole sub-steps; the plant sees 0 V until
the first command arrives), ``dead_zone_v`` and ``coulomb_friction_nm``, applied per sub-step with the
functions the virtual board's real-style profile runs (:mod:`rl_hil.plants.actuator`), so that the
simulation of an identified rig (``rl-hil identify --out DIR``: its ``env_config``) is that rig's. The
reward charges the commanded voltage, as the logged-data reward does (:mod:`rl_hil.data.dataset`).

Sensing, off by default: with ``encoder_observation`` the observation is built from the state as
the rig's HAL reports it (:mod:`rl_hil.envs.encoders`: angles at the encoders' 2048 counts per
revolution, plus ``encoder_noise_counts``, and rates the difference of consecutive samples' angles),
not from the exact state; the reward and the termination still judge the plant's state.

Reset: hanging at rest plus uniform noise of ±``initial_noise`` on every state entry (rad, rad/s);
``initial_alpha_rad`` moves the nominal start (0 gives a balance task).

Domain randomization, off by default (``randomization``, :mod:`rl_hil.envs.randomization`): ranges
drawn uniformly at every reset, after the start state, from the env's own generator (``np_random``;
the vector env's ``_rng``, per sub-env when it resets), so a seed reproduces them: factors on the
plant's parameters (``plant: {pendulum_mass_kg: [0.8, 1.2], ...}``, any profile) and absolute ranges
that replace ``coulomb_friction_nm``, ``dead_zone_v``, ``transport_delay_s`` (whole sub-steps) and
``actuator_noise_std_v`` for the episode, plus an observation noise std. The vector env steps its
sub-envs with one plant each (arrays of constants, delays, dead zones and frictions of shape (N,)).
The episode's values are ``episode_parameters`` and the reset info's ``"randomized"`` (the vector
env: arrays of shape (N,), also in a step's info with ``"_randomized"`` = the sub-envs that reset);
``params`` stays the configured plant. Without ranges nothing is drawn and every step is what it
was without the option.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil.envs.encoders import EncoderSensor
from rl_hil.envs.normalization import MinMax
from rl_hil.envs.observation import JOINT_STATE, ObservationSpec
from rl_hil.envs.qube_config import QubeEnvConfig, QubeObservationScales, QubeRewardWeights
from rl_hil.envs.randomization import draw
from rl_hil.envs.render import (
    QUBE_FRAME_PX,
    VECTOR_RENDER_MODES,
    Picture,
    QubeDrawing,
    check_render_mode,
    render_metadata,
)
from rl_hil.plants.actuator import coulomb_friction_volts, dead_zone
from rl_hil.plants.qube import (
    DYNAMICS_FIELDS,
    QubeConstants,
    batch_constants,
    integrate,
    integrate_batch,
    rk4_step,
    wrap_angle,
)


def qube_cost(theta: Any, alpha: Any, theta_dot: Any, alpha_dot: Any, voltage: Any, weights: QubeRewardWeights) -> Any:
    """q_θ min(|θ|, π)² + q_α α² + q_θ̇ θ̇² + q_α̇ α̇² + r_V V² + q_E e² + penalty·[|θ| > limit], α
    wrapped, e the pendulum's normalized energy error (:func:`pendulum_energy_error`; scalars or arrays)."""
    a = wrap_angle(alpha)
    th = np.minimum(np.abs(theta), math.pi)
    e = pendulum_energy_error(alpha, alpha_dot, weights.pendulum_frequency_rad_s)
    return (
        weights.theta * th * th
        + weights.alpha * a * a
        + weights.theta_dot * theta_dot * theta_dot
        + weights.alpha_dot * alpha_dot * alpha_dot
        + weights.voltage * voltage * voltage
        + weights.energy * e * e
        + weights.arm_penalty * (np.abs(theta) > weights.arm_limit_rad)
    )


def pendulum_energy_error(alpha: Any, alpha_dot: Any, frequency_rad_s: float) -> Any:
    """(E − E_upright)/(2 m_p g l) of the pendulum alone (α from upright, rad; α̇ rad/s; ω_p rad/s):
    (cos α − 1)/2 + α̇²/(4 ω_p²). −1 hanging at rest, 0 upright at rest, > 0 with more energy than
    upright needs."""
    return (np.cos(alpha) - 1.0) / 2.0 + alpha_dot * alpha_dot / (4.0 * frequency_rad_s * frequency_rad_s)


def qube_reward(
    theta: Any, alpha: Any, theta_dot: Any, alpha_dot: Any, voltage: Any, weights: QubeRewardWeights
) -> Any:
    """r = −cost + flag·[|wrap(α)| < band]."""
    upright = np.abs(wrap_angle(alpha)) < weights.upright_band_rad
    return -qube_cost(theta, alpha, theta_dot, alpha_dot, voltage, weights) + weights.flag * upright


def qube_observation(
    theta: Any, alpha: Any, theta_dot: Any, alpha_dot: Any, scales: QubeObservationScales
) -> np.ndarray:
    """[sin θ, cos θ, sin α, cos α, θ̇/θ̇_max, α̇/α̇_max], rates clipped to [−1, 1]; last axis, float32."""
    obs = np.stack(
        [
            np.sin(theta),
            np.cos(theta),
            np.sin(alpha),
            np.cos(alpha),
            np.clip(np.divide(theta_dot, scales.theta_dot_max_rad_s), -1.0, 1.0),
            np.clip(np.divide(alpha_dot, scales.alpha_dot_max_rad_s), -1.0, 1.0),
        ],
        axis=-1,
    )
    return obs.astype(np.float32)


def qube_state_from_observation(obs: np.ndarray, scales: QubeObservationScales) -> np.ndarray:
    """[θ, α, θ̇, α̇] back from an observation (angles in (−π, π]; exact inside the clip range)."""
    obs = np.asarray(obs, dtype=float)
    return np.stack(
        [
            np.arctan2(obs[..., 0], obs[..., 1]),
            np.arctan2(obs[..., 2], obs[..., 3]),
            obs[..., 4] * scales.theta_dot_max_rad_s,
            obs[..., 5] * scales.alpha_dot_max_rad_s,
        ],
        axis=-1,
    )


class _Actuator:
    """The commands in flight and the per-sub-step voltage that acts (delay, dead zone, friction).

    A delay of D = q·S + r sub-steps (S per period) means sub-steps j < r of period k act on the
    command of period k − q − 1 and the rest on that of period k − q. Works on one env (floats) or a
    batch (arrays of shape (N,)) with the same arithmetic; commands before the first are 0 V. The
    history holds the longest delay an episode can draw; :meth:`set_effects` sets an episode's.
    """

    def __init__(self, config: QubeEnvConfig, shape: tuple[int, ...] = ()) -> None:
        self.substeps, self.dt = config.substeps, config.substep_s
        self.history = np.zeros((config.max_delay_substeps // config.substeps + 2, *shape))
        """history[-1] is the newest command, history[-1 - i] the one i periods before [V]."""
        self.set_effects(config.delay_substeps, config.dead_zone_v, config.coulomb_friction_nm)

    def set_effects(self, delay_substeps: Any, dead_zone_v: Any, coulomb_friction_nm: Any) -> None:
        """The delay [sub-steps], dead zone [V] and arm friction [N·m]: numbers, or in a batch arrays of
        shape (N,), one per sub-env (domain randomization)."""
        self.whole, self.part = divmod(delay_substeps, self.substeps)
        self.dead_zone_v, self.friction_nm = dead_zone_v, coulomb_friction_nm
        self._with_friction = bool(np.any(np.greater(coulomb_friction_nm, 0.0)))
        if np.ndim(self.whole) > 0:  # one delay per sub-env: gather each one's commands
            self._newer_rows = self.history.shape[0] - 1 - self.whole
            self._columns = np.arange(self.history.shape[1])

    def reset(self, mask: Any = None) -> None:
        if mask is None:
            self.history[...] = 0.0
        else:
            self.history[:, mask] = 0.0

    def advance(self, state: Any, command: Any, k: QubeConstants, sin: Any, cos: Any) -> Any:
        """One control period from ``state`` (θ, α, θ̇, α̇) with ``command`` [V] issued at its start."""
        self.history = np.roll(self.history, -1, axis=0)
        self.history[-1] = command
        if np.ndim(self.whole) == 0:
            older, newer = self.history[-2 - self.whole], self.history[-1 - self.whole]
            if self.history.ndim == 1:
                older, newer = float(older), float(newer)
        else:
            newer = self.history[self._newer_rows, self._columns]
            older = self.history[self._newer_rows - 1, self._columns]
        switch_per_env = np.ndim(self.part) > 0
        th, al, td, ad = state
        for j in range(self.substeps):
            held = np.where(j < self.part, older, newer) if switch_per_env else (older if j < self.part else newer)
            volts = dead_zone(held, self.dead_zone_v)
            if self._with_friction:
                volts = volts - coulomb_friction_volts(td, self.friction_nm, k.torque_per_volt)
            th, al, td, ad = rk4_step(th, al, td, ad, volts, self.dt, k, sin, cos)
        return th, al, td, ad


def _episode_physics(
    config: QubeEnvConfig, values: Mapping[str, Any], actuator: _Actuator | None
) -> tuple[QubeConstants, Any, Any]:
    """Put an episode's drawn ``values`` (:func:`rl_hil.envs.randomization.draw`; floats, or arrays of
    one per sub-env) in force: the actuator's effects are set, and returned are the plant's constants,
    the actuator noise std [V] and the observation noise std (None without one). A value not drawn is
    the config's."""
    k = batch_constants(config.parameters, {name: values[name] for name in DYNAMICS_FIELDS if name in values})
    if actuator is not None:
        delay = values.get("transport_delay_s")
        if delay is None:
            delay_substeps = config.delay_substeps
        else:  # drawn on the sub-step grid: the rounding only undoes the product
            delay_substeps = np.rint(np.divide(delay, config.substep_s)).astype(np.int64)
            delay_substeps = int(delay_substeps) if delay_substeps.ndim == 0 else delay_substeps
        actuator.set_effects(
            delay_substeps,
            values.get("dead_zone_v", config.dead_zone_v),
            values.get("coulomb_friction_nm", config.coulomb_friction_nm),
        )
    return k, values.get("actuator_noise_std_v", config.actuator_noise_std_v), values.get("observation_noise_std")


def _sensor(config: QubeEnvConfig, size: int) -> EncoderSensor | None:
    """The encoders and the HAL's rates of ``size`` QUBEs, with ``encoder_observation``; else None (the exact state)."""
    if not config.encoder_observation:
        return None
    params = config.parameters
    return EncoderSensor(size, config.sample_time_s, params.encoder_counts_per_rev, config.encoder_noise_counts)


def _action_spaces() -> tuple[gym.spaces.Box, gym.spaces.Box]:
    return (
        gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32),
        gym.spaces.Box(-1.0, 1.0, shape=(len(QUBE_OBSERVATION.names),), dtype=np.float32),
    )


QUBE_OBSERVATION = ObservationSpec(
    names=("sin_theta", "cos_theta", "sin_alpha", "cos_alpha", "theta_dot_norm", "alpha_dot_norm"),
    units=("1",) * 6,
    inputs=JOINT_STATE,
    build=qube_observation,
    default_config=QubeEnvConfig,
    scales_of=lambda config: config.observation,
    action_map_of=lambda config: MinMax.symmetric(config.parameters.voltage_limit_v),
    action_to_voltage="min-max [-1, 1] -> [-voltage_limit_v, +voltage_limit_v] of the plant profile",
)
"""The swing-up's observation (module docstring's table): :func:`qube_observation` of the joint
state with the config's ``observation`` scales; the action a ↦ MinMax(±voltage_limit_v)(a) volts."""
OBSERVATION_NAMES = QUBE_OBSERVATION.names
"""The layout of :func:`qube_observation`, as exported with a policy."""


class QubeSwingUpEnv(gym.Env):
    """One QUBE, scalar fast path (Python floats inside the integrator)."""

    observation_spec = QUBE_OBSERVATION
    observation_names = QUBE_OBSERVATION.names

    metadata: dict[str, Any] = render_metadata(QubeEnvConfig.sample_time_s)
    """Class-level for gymnasium's registry; an instance's ``render_fps`` is 1 / its ``sample_time_s``."""

    def __init__(self, config: QubeEnvConfig | dict[str, Any] | None = None, render_mode: str | None = None):
        self.render_mode = check_render_mode(type(self).__name__, render_mode)
        self.config = from_mapping(QubeEnvConfig, config)
        self.metadata = {**self.metadata, **render_metadata(self.config.sample_time_s)}
        self._drawing: QubeDrawing | None = None  # made at the first frame (rl_hil.envs.render)
        self._voltage_v = 0.0  # the voltage applied over the last step, for the picture
        self.params = self.config.parameters
        self.action_space, self.observation_space = _action_spaces()
        self.action_map = QUBE_OBSERVATION.action_map(self.config)
        self._k = self.params.constants()
        self._actuator = _Actuator(self.config) if self.config.has_actuator_effects else None
        self._noise_std_v, self._observation_noise_std = self.config.actuator_noise_std_v, None
        self._sensor = _sensor(self.config, 1)
        self.episode_parameters: dict[str, float] = {}
        """The values drawn for this episode (:mod:`rl_hil.envs.randomization`), empty without randomization;
        ``params`` stays the configured plant."""
        self.state: tuple[float, float, float, float] = (0.0, math.pi, 0.0, 0.0)
        self._step = 0

    def action_from_voltage(self, voltage: float) -> np.ndarray:
        return np.array([np.clip(self.action_map.normalize(voltage), -1.0, 1.0)], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        cfg = self.config
        if options and "state" in options:
            state = tuple(float(x) for x in options["state"])
            if len(state) != 4 or not all(math.isfinite(x) for x in state):
                raise ValueError(f"options['state'] must be 4 finite numbers, got {options['state']!r}")
        else:
            noise = self.np_random.uniform(-cfg.initial_noise, cfg.initial_noise, size=4)
            alpha = cfg.initial_alpha_rad + float(noise[1])
            alpha_dot = float(noise[3])
            theta, theta_dot = float(noise[0]), float(noise[2])
            exploring = cfg.exploring_starts and (
                cfg.exploring_fraction >= 1.0 or float(self.np_random.uniform()) < cfg.exploring_fraction
            )
            if exploring:  # drawn after the noise, so runs without it draw what they always drew
                alpha = float(self.np_random.uniform(-math.pi, math.pi))
                if cfg.exploring_rate_rad_s > 0.0:
                    rate = cfg.exploring_rate_rad_s
                    alpha_dot = float(self.np_random.uniform(-rate, rate))
                if cfg.exploring_arm_rad > 0.0:
                    theta = float(self.np_random.uniform(-cfg.exploring_arm_rad, cfg.exploring_arm_rad))
                if cfg.exploring_arm_rate_rad_s > 0.0:
                    rate = cfg.exploring_arm_rate_rad_s
                    theta_dot = float(self.np_random.uniform(-rate, rate))
            state = (theta, alpha, theta_dot, alpha_dot)
        self.state = state  # type: ignore[assignment]
        self._step = 0
        if self._actuator is not None:
            self._actuator.reset()
        info: dict[str, Any] = {"state": np.array(state)}
        if cfg.randomization.active:  # drawn after the state, so a run without it draws what it always drew
            self.episode_parameters = draw(cfg.randomization, self.np_random, None, self.params, cfg.substep_s)
            physics = _episode_physics(cfg, self.episode_parameters, self._actuator)
            self._k, self._noise_std_v, self._observation_noise_std = physics
            info["randomized"] = dict(self.episode_parameters)
        self._voltage_v = 0.0
        if self.render_mode == "human":
            self.render()
        if self._sensor is not None:  # drawn after the randomization, so a run without it draws what it always drew
            self._sensor.reset(np.array(state)[:, None], self.np_random)
        return self._observe(state), info

    def _observe(self, state: tuple[float, float, float, float]) -> np.ndarray:
        if self._sensor is not None:
            state = tuple(self._sensor.measure(np.array(state)[:, None], self.np_random)[:, 0])
        obs = qube_observation(*state, self.config.observation)
        if self._observation_noise_std is None:
            return obs
        noise = self.np_random.normal(0.0, self._observation_noise_std, size=obs.shape)
        return np.clip(obs + noise, -1.0, 1.0).astype(np.float32)

    def step(self, action: Any):
        cfg = self.config
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {action!r}")
        out_of_band = abs(a) > 1.0
        voltage = float(self.action_map.denormalize(min(max(a, -1.0), 1.0)))
        if self._noise_std_v > 0.0:
            voltage += float(self.np_random.normal(0.0, self._noise_std_v))
        limit = self.params.voltage_limit_v
        voltage = min(max(voltage, -limit), limit)
        if self._actuator is None:
            self.state = th, al, td, ad = integrate(self.state, voltage, cfg.sample_time_s, cfg.substeps, self._k)
        else:
            self.state = th, al, td, ad = self._actuator.advance(self.state, voltage, self._k, math.sin, math.cos)
        self._step += 1
        reward = float(qube_reward(th, al, td, ad, voltage, cfg.reward))
        terminated = bool(cfg.terminate_on_safety_limits and (out_of_band or abs(th) > self.params.arm_limit_rad))
        if terminated:
            reward -= cfg.reward.termination_penalty
        truncated = self._step >= cfg.episode_steps
        info = {
            "voltage_v": voltage,
            "state": np.array(self.state),
            "cost": float(qube_cost(th, al, td, ad, voltage, cfg.reward)),
            "action_out_of_band": out_of_band,
        }
        self._voltage_v = voltage
        if self.render_mode == "human":
            self.render()
        return self._observe(self.state), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The picture of the current state (:mod:`rl_hil.envs.render`): an RGB uint8 (400, 800, 3)
        array under ``"rgb_array"``; drawn in a window under ``"human"`` (None); None without a mode."""
        if self.render_mode is None:
            return None
        if self._drawing is None:
            self._drawing = QubeDrawing(Picture(self.render_mode, *QUBE_FRAME_PX), self.params)
        self._drawing.draw(self.state, self._voltage_v)
        return self._drawing.picture.present()

    def close(self) -> None:
        if self._drawing is not None:
            self._drawing.picture.close()
            self._drawing = None


class QubeSwingUpVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` QUBEs stepped together with numpy arrays (same equations, same reward).

    Sub-envs that end are reset in the same step (``autoreset_mode`` SAME_STEP): the returned
    observation is the new episode's first, and ``info["final_obs"]`` holds the last one.

    ``render_mode`` is ``None`` or ``"rgb_array"`` (no ``"human"``: a window per sub-env is not a
    picture anyone watches); ``render()`` then returns a tuple of ``num_envs`` frames, each the
    :class:`QubeSwingUpEnv` picture of one sub-env, drawn one after another on one figure.
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP,
        **render_metadata(QubeEnvConfig.sample_time_s, VECTOR_RENDER_MODES),
    }
    observation_spec = QUBE_OBSERVATION

    def __init__(
        self, num_envs: int, config: QubeEnvConfig | dict[str, Any] | None = None, render_mode: str | None = None
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.render_mode = check_render_mode(type(self).__name__, render_mode, VECTOR_RENDER_MODES)
        self.num_envs = num_envs
        self.config = from_mapping(QubeEnvConfig, config)
        self.metadata = {**self.metadata, **render_metadata(self.config.sample_time_s, VECTOR_RENDER_MODES)}
        self._drawing: QubeDrawing | None = None
        self._voltage_v = np.zeros(num_envs)
        self.params = self.config.parameters
        self.single_action_space, self.single_observation_space = _action_spaces()
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_map = QUBE_OBSERVATION.action_map(self.config)
        self._k = self.params.constants()
        self._actuator = _Actuator(self.config, (num_envs,)) if self.config.has_actuator_effects else None
        self._noise_std_v: Any = self.config.actuator_noise_std_v
        self._observation_noise_std: np.ndarray | None = None
        self._sensor = _sensor(self.config, num_envs)
        self.episode_parameters: dict[str, np.ndarray] = {}
        """The values drawn for each sub-env's episode, arrays of shape (N,) (:mod:`rl_hil.envs.randomization`),
        empty without randomization; also ``info["randomized"]`` at reset and at a step where some reset."""
        self.state = np.zeros((4, num_envs))
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self._rng = np.random.default_rng()

    def _initial_states(self, count: int) -> np.ndarray:
        cfg = self.config
        states = self._rng.uniform(-cfg.initial_noise, cfg.initial_noise, size=(4, count))
        states[1] += cfg.initial_alpha_rad
        if not cfg.exploring_starts:
            return states
        resting = None if cfg.exploring_fraction >= 1.0 else self._rng.uniform(size=count) >= cfg.exploring_fraction
        hanging = None if resting is None else states[:, resting]  # (a copy) the starts that stay hanging
        states[1] = self._rng.uniform(-math.pi, math.pi, size=count)
        if cfg.exploring_rate_rad_s > 0.0:
            rate = cfg.exploring_rate_rad_s
            states[3] = self._rng.uniform(-rate, rate, size=count)
        if cfg.exploring_arm_rad > 0.0:
            states[0] = self._rng.uniform(-cfg.exploring_arm_rad, cfg.exploring_arm_rad, size=count)
        if cfg.exploring_arm_rate_rad_s > 0.0:
            rate = cfg.exploring_arm_rate_rad_s
            states[2] = self._rng.uniform(-rate, rate, size=count)
        if resting is not None:
            states[:, resting] = hanging
        return states

    def _observe(self, state: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """The observations of ``state`` (4, n): every sub-env's, or the n in ``mask``'s."""
        if self._sensor is not None:
            state = self._sensor.measure(state, self._rng, mask)
        obs = qube_observation(state[0], state[1], state[2], state[3], self.config.observation)
        if self._observation_noise_std is None:
            return obs
        std = self._observation_noise_std if mask is None else self._observation_noise_std[mask]
        return np.clip(obs + self._rng.normal(0.0, std[:, None], size=obs.shape), -1.0, 1.0).astype(np.float32)

    def _draw_episodes(self, mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Draw the randomized values of the sub-envs in ``mask`` (None: all) and put them in force; the
        info entry that shows them."""
        cfg = self.config
        count = self.num_envs if mask is None else int(mask.sum())
        drawn = draw(cfg.randomization, self._rng, count, self.params, cfg.substep_s)
        if mask is None:
            self.episode_parameters = drawn
        else:
            for name, values in drawn.items():
                self.episode_parameters[name][mask] = values
        self._k, self._noise_std_v, self._observation_noise_std = _episode_physics(
            cfg, self.episode_parameters, self._actuator
        )
        return {name: values.copy() for name, values in self.episode_parameters.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.state = self._initial_states(self.num_envs)
        self.steps[:] = 0
        if self._actuator is not None:
            self._actuator.reset()
        info: dict[str, Any] = {}
        if self.config.randomization.active:  # drawn after the states, as in the single env
            info["randomized"] = self._draw_episodes()
            info["_randomized"] = np.ones(self.num_envs, dtype=bool)
        self._voltage_v = np.zeros(self.num_envs)
        if self._sensor is not None:
            self._sensor.reset(self.state, self._rng)
        return self._observe(self.state), info

    def step(self, actions: np.ndarray):
        cfg = self.config
        a = np.asarray(actions, dtype=float).reshape(self.num_envs)
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        out_of_band = np.abs(a) > 1.0
        voltage = self.action_map.denormalize(np.clip(a, -1.0, 1.0))
        if np.any(self._noise_std_v > 0.0):
            voltage = voltage + self._rng.normal(0.0, self._noise_std_v, size=self.num_envs)
        limit = self.params.voltage_limit_v
        voltage = np.clip(voltage, -limit, limit)
        if self._actuator is None:
            self.state = integrate_batch(self.state, voltage, cfg.sample_time_s, cfg.substeps, self._k)
        else:
            self.state = np.stack(self._actuator.advance(tuple(self.state), voltage, self._k, np.sin, np.cos))
        self.steps += 1
        self._voltage_v = voltage
        th, al, td, ad = self.state
        reward = qube_reward(th, al, td, ad, voltage, cfg.reward)
        if cfg.terminate_on_safety_limits:
            terminated = out_of_band | (np.abs(th) > self.params.arm_limit_rad)
            reward = reward - cfg.reward.termination_penalty * terminated
        else:
            terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = self.steps >= cfg.episode_steps
        obs = self._observe(self.state)
        info: dict[str, Any] = {}
        done = terminated | truncated
        if np.any(done):
            info["final_obs"] = obs.copy()
            info["_final_obs"] = done.copy()
            self.state[:, done] = self._initial_states(int(done.sum()))
            self.steps[done] = 0
            if self._actuator is not None:
                self._actuator.reset(done)
            if cfg.randomization.active:
                info["randomized"], info["_randomized"] = self._draw_episodes(done), done.copy()
            if self._sensor is not None:
                self._sensor.reset(self.state[:, done], self._rng, done)
            obs[done] = self._observe(self.state[:, done], done)
            self._voltage_v = np.where(done, 0.0, voltage)
        return obs, reward, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB uint8 (400, 800, 3) frame per sub-env under ``"rgb_array"``; None without a mode."""
        if self.render_mode is None:
            return None
        if self._drawing is None:
            self._drawing = QubeDrawing(Picture(self.render_mode, *QUBE_FRAME_PX), self.params)
        frames = []
        for i in range(self.num_envs):
            self._drawing.draw(self.state[:, i], float(self._voltage_v[i]))
            frames.append(self._drawing.picture.frame())
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        if self._drawing is not None:
            self._drawing.picture.close()
            self._drawing = None
