"""The configuration of the QUBE swing-up task (:mod:`rl_hil.envs.qube`, whose docstring explains the
reward, the observation, the actuator effects and the episodes): reward weights, observation scales,
the env config and its domain randomization (:mod:`rl_hil.envs.randomization`). Every default is the
tutorial's; ``config/envs/qube_swingup.yaml`` writes them out."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from rl_hil.config.checks import (
    ConfigError,
    from_mapping,
    require_finite,
    require_in_range,
    require_int,
    require_non_negative,
    require_positive,
)
from rl_hil.envs.randomization import QubeRandomization, delay_grid
from rl_hil.plants.qube import ARM_TRAVEL_DEG, QubeParameters, parameters_from, profile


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
    used whatever rig produced it; ``rl-hil finetune`` retrains with the identified rig's
    (:attr:`rl_hil.plants.qube.QubeConstants.pendulum_frequency_rad_s`)."""
    termination_penalty: float = 100.0
    """Charged once when an episode ends on a safety limit (only with ``terminate_on_safety_limits``).
    Ending early pays when this is below the discounted cost of going on, about the cost per step /
    (1 − γ). With these weights hanging costs about 0.1 per step (−10 at γ = 0.99), so 100 (the flag for
    1/(1 − γ) steps) never pays; with the PPO recipe's energy and α terms hanging costs about 3 per step
    (−300), and a policy that cannot swing up yet may end its episodes at the limit for a while (a
    courseware run's first 300,000 steps)."""

    def __post_init__(self) -> None:
        require_non_negative(
            self, "theta", "alpha", "theta_dot", "alpha_dot", "voltage", "upright_band_rad", "flag", "arm_penalty",
            "termination_penalty", "energy",
        )  # fmt: skip
        require_positive(self, "arm_limit_rad", "pendulum_frequency_rad_s")


@dataclass(frozen=True)
class QubeObservationScales:
    theta_dot_max_rad_s: float = 30.0
    alpha_dot_max_rad_s: float = 40.0

    def __post_init__(self) -> None:
        require_positive(self, "theta_dot_max_rad_s", "alpha_dot_max_rad_s")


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
    exploring_rate_rad_s: float = 0.0
    """With ``exploring_starts``: α̇ drawn uniformly from ±this [rad/s] as well (0: ±``initial_noise``
    as without), so training also starts on the fast swings a swing-up passes through, not only
    from rest; drawn after α, so a config without it draws what it always drew."""
    exploring_arm_rad: float = 0.0
    """With ``exploring_starts``: θ drawn uniformly from ±this [rad] as well (0: ±``initial_noise``), so
    training also starts with the arm out towards its travel limit and learns to bring it back (from
    θ ≈ 0 alone a 5 s episode never meets the slow drift that ends a 20 s balance at the limit);
    below ``reward.arm_limit_rad``. Drawn after α̇, so a config without it draws what it always drew."""
    exploring_arm_rate_rad_s: float = 0.0
    """With ``exploring_starts``: θ̇ drawn uniformly from ±this [rad/s] as well (0: ±``initial_noise``),
    drawn after θ."""
    exploring_fraction: float = 1.0
    """With ``exploring_starts``: the share of episodes [0, 1] that start exploring; the others start as
    without it (``initial_alpha_rad`` ± ``initial_noise``: hanging, where evaluation, validation and the
    rig start), so training also practises the pump from rest. Decided per episode by one uniform draw
    before the others; 1 draws nothing, as a config without it always drew."""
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
    encoder_observation: bool = False
    """Observe the state as the rig's HAL reports it (:mod:`rl_hil.envs.encoders`): angles at the
    encoders' resolution, rates the difference of consecutive samples' angles over the sample time
    (half a period late, 0.31 rad/s steps). False: the exact state, as the tutorial's env."""
    encoder_noise_counts: float = 0.0
    """With ``encoder_observation``: std of Gaussian noise on each encoder reading, rounded to whole
    counts as the virtual board's (``real_style.encoder_noise_counts``) [counts]."""
    reward: QubeRewardWeights = field(default_factory=QubeRewardWeights)
    observation: QubeObservationScales = field(default_factory=QubeObservationScales)
    terminate_on_safety_limits: bool = False
    randomization: QubeRandomization = field(default_factory=QubeRandomization)
    """Ranges drawn at every reset (:mod:`rl_hil.envs.randomization`): factors on the plant's
    parameters, and friction, dead zone, delay, actuator and observation noise that replace the values
    above for the episode. A mapping of its fields; the default (or ``{}``, None) draws nothing."""

    def __post_init__(self) -> None:
        if self.randomization is None or isinstance(self.randomization, Mapping):
            try:
                object.__setattr__(self, "randomization", from_mapping(QubeRandomization, self.randomization))
            except ConfigError as error:
                raise ConfigError(f"QubeEnvConfig.randomization: {error}") from None
        if not isinstance(self.plant, (str, QubeParameters, Mapping)):
            raise ConfigError("QubeEnvConfig.plant must be a profile name, QubeParameters or a mapping of its fields")
        try:
            # A name stays a name (it reads back as one); a mapping becomes its parameter set.
            resolved = parameters_from(self.plant)
        except ConfigError as error:
            raise ConfigError(f"QubeEnvConfig.plant: {error}") from None
        if not isinstance(self.plant, str):
            object.__setattr__(self, "plant", resolved)
        require_positive(self, "sample_time_s")
        require_int(self, "substeps", minimum=1)
        require_int(self, "episode_steps", minimum=1)
        require_finite(self, "initial_alpha_rad")
        require_in_range(self, "exploring_fraction", 0.0, 1.0)
        require_non_negative(
            self, "initial_noise", "actuator_noise_std_v", "transport_delay_s", "dead_zone_v", "coulomb_friction_nm",
            "exploring_rate_rad_s", "exploring_arm_rad", "exploring_arm_rate_rad_s", "encoder_noise_counts",
        )  # fmt: skip
        substep_s = self.sample_time_s / self.substeps
        if abs(self.transport_delay_s / substep_s - round(self.transport_delay_s / substep_s)) > 1e-6:
            raise ConfigError(
                f"QubeEnvConfig.transport_delay_s must be a whole number of sub-steps ({substep_s * 1e3:g} ms), "
                f"got {self.transport_delay_s!r}"
            )
        for name in ("terminate_on_safety_limits", "exploring_starts", "encoder_observation"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"QubeEnvConfig.{name} must be true or false")
        for name, cls in (
            ("reward", QubeRewardWeights),
            ("observation", QubeObservationScales),
            ("randomization", QubeRandomization),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"QubeEnvConfig.{name} must be a {cls.__name__}")
        if self.exploring_arm_rad >= self.reward.arm_limit_rad:
            raise ConfigError(
                f"QubeEnvConfig.exploring_arm_rad ({self.exploring_arm_rad!r}) must be below the arm limit "
                f"reward.arm_limit_rad ({self.reward.arm_limit_rad:.4g} rad): a start beyond it is a run already over"
            )
        if self.randomization.transport_delay_s is not None:
            delay_grid(self.randomization.transport_delay_s, substep_s)  # raises if no whole sub-step is in it

    @property
    def parameters(self) -> QubeParameters:
        return profile(self.plant) if isinstance(self.plant, str) else self.plant

    @property
    def substep_s(self) -> float:
        """The RK4 step, ``sample_time_s / substeps`` [s]."""
        return self.sample_time_s / self.substeps

    @property
    def delay_substeps(self) -> int:
        """The transport delay in sub-steps."""
        return round(self.transport_delay_s * self.substeps / self.sample_time_s)

    @property
    def max_delay_substeps(self) -> int:
        """The longest delay an episode can have [sub-steps]: the randomized range's top, else the delay."""
        if self.randomization.transport_delay_s is None:
            return self.delay_substeps
        return delay_grid(self.randomization.transport_delay_s, self.substep_s)[1]

    @property
    def has_actuator_effects(self) -> bool:
        """Whether a delay, dead zone or friction is set or drawn (else the plain integrator runs)."""
        return (
            self.transport_delay_s > 0.0
            or self.dead_zone_v > 0.0
            or self.coulomb_friction_nm > 0.0
            or self.randomization.randomizes_actuator
        )


__all__ = ["QubeEnvConfig", "QubeObservationScales", "QubeRewardWeights"]
