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

Reset: hanging at rest plus uniform noise of ±``initial_noise`` on every state entry (rad, rad/s);
``initial_alpha_rad`` moves the nominal start (0 gives a balance task).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from rl_hil.config.checks import (
    ConfigError,
    from_mapping,
    require_finite,
    require_int,
    require_non_negative,
    require_positive,
)
from rl_hil.envs.normalization import MinMax
from rl_hil.envs.observation import JOINT_STATE, ObservationSpec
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
    ARM_TRAVEL_DEG,
    PROFILES,
    QubeParameters,
    integrate,
    integrate_batch,
    profile,
    rk4_step,
    wrap_angle,
)


@dataclass(frozen=True)
class QubeRewardWeights:
    theta: float = 1e-3
    """q_θ per rad² (θ clipped to ±π inside the cost)."""
    alpha: float = 1e-2
    """q_α per rad² (α wrapped to [−π, π))."""
    theta_dot: float = 1e-5
    """q_θ̇ per (rad/s)²."""
    alpha_dot: float = 1e-5
    """q_α̇ per (rad/s)²."""
    voltage: float = 1e-5
    """r_V per V², on the voltage applied over the last period."""
    upright_band_rad: float = math.radians(10.0)
    """|α| below this earns the flag."""
    flag: float = 1.0
    arm_limit_rad: float = math.radians(ARM_TRAVEL_DEG)
    """|θ| beyond this costs ``arm_penalty`` per step (the rig's cutoff, :attr:`QubeParameters.arm_limit_rad`)."""
    arm_penalty: float = 1.0
    energy: float = 0.0
    """q_E on the squared energy error e² of the pendulum alone, e = (E − E_upright)/(2 m_p g l) =
    (cos α − 1)/2 + α̇²/(4 ω_p²): −1 hanging at rest, 0 upright at rest, dimensionless. 0 (off) is
    the tutorial's reward."""
    pendulum_frequency_rad_s: float = 10.8016
    """ω_p = √(m_p g l / J_p) in e, the tutorial plant's 10.80 rad/s (the courseware's is 10.68). A
    constant of the reward, not read from the plant, so the reward of a logged run is the one training
    used whatever rig produced it."""
    termination_penalty: float = 100.0
    """Charged once when an episode ends on a safety limit (only with ``terminate_on_safety_limits``):
    worth the flag for 1/(1 − γ) steps at γ = 0.99, so ending an episode on the arm limit is never
    better than hanging forever (−0.1 per step → −10) nor than balancing (+1 per step → +100)."""

    def __post_init__(self) -> None:
        require_non_negative(
            self, "theta", "alpha", "theta_dot", "alpha_dot", "voltage", "upright_band_rad", "flag", "arm_penalty",
            "termination_penalty", "energy",
        )  # fmt: skip
        require_positive(self, "arm_limit_rad", "pendulum_frequency_rad_s")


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


@dataclass(frozen=True)
class QubeObservationScales:
    theta_dot_max_rad_s: float = 30.0
    alpha_dot_max_rad_s: float = 40.0

    def __post_init__(self) -> None:
        require_positive(self, "theta_dot_max_rad_s", "alpha_dot_max_rad_s")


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


@dataclass(frozen=True)
class QubeEnvConfig:
    """Configuration of the swing-up task; defaults are the tutorial's."""

    plant: QubeParameters | str = "tutorial"
    """A profile name (``tutorial`` or ``courseware``) or a parameter set: a :class:`QubeParameters`, or
    a mapping of its fields (what a config file, an export's resolved env config or ``rl-hil identify``'s
    identification.json holds), on top of the profile named by an optional ``profile`` key (else by ``name`` if
    that is a profile's, else the tutorial's)."""
    sample_time_s: float = 0.01
    substeps: int = 10
    """RK4 steps per control period (10 → 1 ms)."""
    episode_steps: int = 2000
    initial_alpha_rad: float = math.pi
    initial_noise: float = 0.05
    """Half-width of the uniform noise added to each state entry at reset (rad and rad/s)."""
    exploring_starts: bool = False
    """At reset draw α uniformly from [−π, π) instead of ``initial_alpha_rad`` ± noise (θ and the rates
    keep ±``initial_noise``): a training aid, as gymnasium's Pendulum-v1 resets, so the critic meets
    the upright states from the first episode. ``rl-hil validate`` turns it off; the trainer's evaluator
    inherits the training env_config, so set ``exploring_starts: false`` in ``evaluator.env_config``."""
    actuator_noise_std_v: float = 0.0
    transport_delay_s: float = 0.0
    """Delay from a command to its effect on the plant [s], a whole number of sub-steps
    (``sample_time_s / substeps``); the plant sees 0 V until the first command arrives. 0 = the
    tutorial's plant. With the two below, the real-style board's effects (:mod:`rl_hil.board.virtual_qube`),
    so a simulation of an identified rig (``rl-hil identify``) trains against what the rig does."""
    dead_zone_v: float = 0.0
    """|V| below this does nothing, above it V is reduced by it [V] (:func:`rl_hil.plants.actuator.dead_zone`)."""
    coulomb_friction_nm: float = 0.0
    """Arm Coulomb friction torque [N·m], per sub-step from the rate at its start
    (:func:`rl_hil.plants.actuator.coulomb_friction_volts`)."""
    reward: QubeRewardWeights = field(default_factory=QubeRewardWeights)
    observation: QubeObservationScales = field(default_factory=QubeObservationScales)
    terminate_on_safety_limits: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.plant, Mapping):
            values = dict(self.plant)
            try:
                # The base: the ``profile`` key, else a ``name`` that is a profile's ({name: courseware}
                # means the courseware values), else the tutorial's.
                named = values.get("name")
                default = named if isinstance(named, str) and named in PROFILES else "tutorial"
                base = profile(values.pop("profile", default))
                object.__setattr__(self, "plant", from_mapping(QubeParameters, values, base))
            except ConfigError as error:
                raise ConfigError(f"QubeEnvConfig.plant: {error}") from None
        if isinstance(self.plant, str):
            try:
                profile(self.plant)
            except ConfigError as error:
                raise ConfigError(f"QubeEnvConfig.plant: {error}") from None
        elif not isinstance(self.plant, QubeParameters):
            raise ConfigError("QubeEnvConfig.plant must be a profile name, QubeParameters or a mapping of its fields")
        require_positive(self, "sample_time_s")
        require_int(self, "substeps", minimum=1)
        require_int(self, "episode_steps", minimum=1)
        require_finite(self, "initial_alpha_rad")
        require_non_negative(
            self, "initial_noise", "actuator_noise_std_v", "transport_delay_s", "dead_zone_v", "coulomb_friction_nm"
        )
        substep_s = self.sample_time_s / self.substeps
        if abs(self.transport_delay_s / substep_s - round(self.transport_delay_s / substep_s)) > 1e-6:
            raise ConfigError(
                f"QubeEnvConfig.transport_delay_s must be a whole number of sub-steps ({substep_s * 1e3:g} ms), "
                f"got {self.transport_delay_s!r}"
            )
        for name in ("terminate_on_safety_limits", "exploring_starts"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"QubeEnvConfig.{name} must be true or false")
        for name, cls in (("reward", QubeRewardWeights), ("observation", QubeObservationScales)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"QubeEnvConfig.{name} must be a {cls.__name__}")

    @property
    def parameters(self) -> QubeParameters:
        return profile(self.plant) if isinstance(self.plant, str) else self.plant

    @property
    def delay_substeps(self) -> int:
        """The transport delay in sub-steps."""
        return round(self.transport_delay_s * self.substeps / self.sample_time_s)

    @property
    def has_actuator_effects(self) -> bool:
        """Whether a delay, dead zone or friction is set (else the plain integrator runs)."""
        return self.transport_delay_s > 0.0 or self.dead_zone_v > 0.0 or self.coulomb_friction_nm > 0.0


class _Actuator:
    """The commands in flight and the per-sub-step voltage that acts (delay, dead zone, friction).

    A delay of D = q·S + r sub-steps (S per period) means sub-steps j < r of period k act on the
    command of period k − q − 1 and the rest on that of period k − q. Works on one env (floats) or a
    batch (arrays of shape (N,)) with the same arithmetic; commands before the first are 0 V.
    """

    def __init__(self, config: QubeEnvConfig, k: Any, shape: tuple[int, ...] = ()) -> None:
        self.config, self._k = config, k
        self.whole, self.part = divmod(config.delay_substeps, config.substeps)
        self.history = np.zeros((self.whole + 2, *shape))
        """history[-1] is the newest command, history[-1 - i] the one i periods before [V]."""

    def reset(self, mask: Any = None) -> None:
        if mask is None:
            self.history[...] = 0.0
        else:
            self.history[:, mask] = 0.0

    def advance(self, state: Any, command: Any, sin: Any, cos: Any) -> Any:
        """One control period from ``state`` (θ, α, θ̇, α̇) with ``command`` [V] issued at its start."""
        cfg, k = self.config, self._k
        self.history = np.roll(self.history, -1, axis=0)
        self.history[-1] = command
        scalar = self.history.ndim == 1
        older, newer = self.history[-2 - self.whole], self.history[-1 - self.whole]
        if scalar:
            older, newer = float(older), float(newer)
        th, al, td, ad = state
        dt = cfg.sample_time_s / cfg.substeps
        for j in range(cfg.substeps):
            volts = dead_zone(older if j < self.part else newer, cfg.dead_zone_v)
            if cfg.coulomb_friction_nm > 0.0:
                volts = volts - coulomb_friction_volts(td, cfg.coulomb_friction_nm, k.torque_per_volt)
            th, al, td, ad = rk4_step(th, al, td, ad, volts, dt, k, sin, cos)
        return th, al, td, ad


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
        self._actuator = _Actuator(self.config, self._k) if self.config.has_actuator_effects else None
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
            if cfg.exploring_starts:  # drawn after the noise, so runs without it draw what they always drew
                alpha = float(self.np_random.uniform(-math.pi, math.pi))
            state = (float(noise[0]), alpha, float(noise[2]), float(noise[3]))
        self.state = state  # type: ignore[assignment]
        self._step = 0
        if self._actuator is not None:
            self._actuator.reset()
        self._voltage_v = 0.0
        if self.render_mode == "human":
            self.render()
        return qube_observation(*state, cfg.observation), {"state": np.array(state)}

    def step(self, action: Any):
        cfg = self.config
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f"action must be finite, got {action!r}")
        out_of_band = abs(a) > 1.0
        voltage = float(self.action_map.denormalize(min(max(a, -1.0), 1.0)))
        if cfg.actuator_noise_std_v > 0.0:
            voltage += float(self.np_random.normal(0.0, cfg.actuator_noise_std_v))
        limit = self.params.voltage_limit_v
        voltage = min(max(voltage, -limit), limit)
        if self._actuator is None:
            self.state = th, al, td, ad = integrate(self.state, voltage, cfg.sample_time_s, cfg.substeps, self._k)
        else:
            self.state = th, al, td, ad = self._actuator.advance(self.state, voltage, math.sin, math.cos)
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
        return qube_observation(th, al, td, ad, cfg.observation), reward, terminated, truncated, info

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
        self._actuator = _Actuator(self.config, self._k, (num_envs,)) if self.config.has_actuator_effects else None
        self.state = np.zeros((4, num_envs))
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self._rng = np.random.default_rng()

    def _initial_states(self, count: int) -> np.ndarray:
        cfg = self.config
        states = self._rng.uniform(-cfg.initial_noise, cfg.initial_noise, size=(4, count))
        states[1] += cfg.initial_alpha_rad
        if cfg.exploring_starts:
            states[1] = self._rng.uniform(-math.pi, math.pi, size=count)
        return states

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return qube_observation(state[0], state[1], state[2], state[3], self.config.observation)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.state = self._initial_states(self.num_envs)
        self.steps[:] = 0
        if self._actuator is not None:
            self._actuator.reset()
        self._voltage_v = np.zeros(self.num_envs)
        return self._observe(self.state), {}

    def step(self, actions: np.ndarray):
        cfg = self.config
        a = np.asarray(actions, dtype=float).reshape(self.num_envs)
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        out_of_band = np.abs(a) > 1.0
        voltage = self.action_map.denormalize(np.clip(a, -1.0, 1.0))
        if cfg.actuator_noise_std_v > 0.0:
            voltage = voltage + self._rng.normal(0.0, cfg.actuator_noise_std_v, size=self.num_envs)
        limit = self.params.voltage_limit_v
        voltage = np.clip(voltage, -limit, limit)
        if self._actuator is None:
            self.state = integrate_batch(self.state, voltage, cfg.sample_time_s, cfg.substeps, self._k)
        else:
            self.state = np.stack(self._actuator.advance(tuple(self.state), voltage, np.sin, np.cos))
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
            obs[done] = self._observe(self.state[:, done])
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
