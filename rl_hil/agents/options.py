"""Agent, training and simulation options under the Reinforcement Learning Toolbox's names.

Every option is a field of a frozen dataclass with a snake_case name and, in its metadata, the
toolbox's property name (``metadata["toolbox"]``) and its meaning (``metadata["doc"]``).
:func:`load_options` builds an options object from a mapping written with either spelling, so a
MATLAB user can paste ``DiscountFactor: 0.99`` and a Python user can write ``discount_factor: 0.99``;
:func:`options_table` generates the mapping table of the docs from the same metadata.

| toolbox object                      | dataclass               |
| ----------------------------------- | ----------------------- |
| ``rlOptimizerOptions``              | :class:`OptimizerOptions` |
| ``EpsilonGreedyExploration``        | :class:`EpsilonGreedyOptions` |
| ``OrnsteinUhlenbeckActionNoise``    | :class:`OUNoiseOptions` |
| ``GaussianActionNoise``             | :class:`GaussianNoiseOptions` |
| ``rlDQNAgentOptions``               | :class:`DQNAgentOptions` |
| ``rlDDPGAgentOptions``              | :class:`DDPGAgentOptions` |
| ``rlTD3AgentOptions``               | :class:`TD3AgentOptions` |
| ``rlSACAgentOptions``               | :class:`SACAgentOptions` |
| ``rlTrainingOptions``               | :class:`TrainingOptions` |
| ``rlSimulationOptions``             | :class:`SimulationOptions` |
| (a layer array / ``layerGraph``)    | :class:`NetworkOptions`, :class:`CriticNetworkOptions` |

Defaults are the toolbox's own defaults (R2022a-and-later documentation), so ``DQNAgentOptions()``
means what ``rlDQNAgentOptions`` means. The tutorial's values (γ = 0.99, τ = 1e-4, buffer 2e6, …)
live in ``config/train/*.yaml``. Two deliberate points:

- ``UseDoubleDQN``: the toolbox's default is true (``rlDQNAgentOptions`` displays ``UseDoubleDQN: 1``);
  the tutorial's text says "0 by default" and does not set it, so the tutorial's configs set it
  explicitly.
- The network fields (``critic``, ``actor``) have no toolbox option; their defaults are the
  tutorial's networks (DQN: 32-32-32 leaky ReLU 0.01; DDPG/TD3/SAC: the motor example's 32-wide
  actor and 16-wide critic, leaky ReLU 0.5). They are rl_hil fields (toolbox name "—" in the table).

Older toolbox names (releases before R2021a named the Ornstein–Uhlenbeck and Gaussian noise
``Variance``/``VarianceDecayRate``/``VarianceMin``) are accepted as aliases of
``StandardDeviation``/``StandardDeviationDecayRate``/``StandardDeviationMin``. The old "Variance"
multiplied ``randn`` directly, i.e. it *was* the standard deviation (the toolbox renamed it for that
reason), so the tutorial's ``NoiseOptions.Variance = 1/sqrt(Ts)`` is σ = 10 at Ts = 0.01 s, and is
loaded unchanged as ``standard_deviation``.

YAML numbers: PyYAML (YAML 1.1) reads ``2e6`` and ``1e-4`` -- exponents without a decimal point and
sign -- as *strings*. :func:`load_yaml` (used by :func:`load_train_config`) resolves them as floats,
so a config can be written the way MATLAB users write numbers. A mapping that still holds a numeric
string for a numeric field (e.g. parsed with plain ``yaml.safe_load``) is rejected with a message
that says so and suggests ``2.0e+6``; strings are never silently parsed. Integer options accept
integral floats (``ExperienceBufferLength: 2e6`` is 2000000).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import statistics
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar, Union

import yaml

from rl_hil.config.checks import (
    ConfigError,
    require_in_range,
    require_int,
    require_non_negative,
    require_positive,
)

T = TypeVar("T")


def _option(default: Any = dataclasses.MISSING, *, toolbox: str | None, doc: str, factory: Any = None) -> Any:
    """A dataclass field carrying its toolbox name (None: an rl_hil field) and its meaning."""
    metadata = {"toolbox": toolbox, "doc": doc}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


def _where(owner: object, name: str) -> str:
    return f"{type(owner).__name__}.{name}"


def _require_bool(owner: object, *names: str) -> None:
    for name in names:
        if not isinstance(getattr(owner, name), bool):
            raise ConfigError(f"{_where(owner, name)} must be true or false, got {getattr(owner, name)!r}")


def _require_number(owner: object, name: str, *, allow_inf: bool = False) -> float:
    value = getattr(owner, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{_where(owner, name)} must be a number, got {value!r}")
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise ConfigError(f"{_where(owner, name)} must be finite, got {value!r}")
    return float(value)


def _canonical_choice(owner: object, name: str, choices: tuple[str, ...]) -> None:
    """Match ``choices`` case-insensitively (the toolbox does) and store the canonical spelling."""
    value = getattr(owner, name)
    if isinstance(value, str):
        for choice in choices:
            if value.lower() == choice.lower():
                object.__setattr__(owner, name, choice)
                return
    raise ConfigError(f"{_where(owner, name)} must be one of {choices}, got {value!r}")


def _require_instance(owner: object, name: str, cls: type) -> None:
    if not isinstance(getattr(owner, name), cls):
        raise ConfigError(f"{_where(owner, name)} must be a {cls.__name__}, got {getattr(owner, name)!r}")


# --------------------------------------------------------------------------------------------------
# Networks


LAYER_TYPES = ("fc", "leaky_relu", "relu", "tanh")
"""Layer entries of a network list: ``{fc: size}``, ``{leaky_relu: slope}``, ``{relu: null}``, ``{tanh: null}``."""

LEAKY_RELU_DEFAULT_SLOPE = 0.01
"""``{leaky_relu: null}`` takes the slope of MATLAB's ``leakyReluLayer()`` default scale, 0.01."""


def normalize_layers(where: str, layers: Any) -> tuple[dict[str, Any], ...]:
    """Check a layer list and return it as a tuple of fresh one-key dicts.

    Entries are one-key mappings ``{"fc": 32}`` (positive int), ``{"leaky_relu": 0.01}`` (finite
    slope; null → 0.01), ``{"relu": None}``, ``{"tanh": None}``; a bare string ``"relu"``/``"tanh"``
    is shorthand for the mapping. Errors name ``where`` and the entry index.
    """
    if isinstance(layers, (str, bytes)) or not isinstance(layers, Sequence):
        raise ConfigError(f"{where} must be a list of layers like [{{fc: 32}}, {{relu: null}}], got {layers!r}")
    out: list[dict[str, Any]] = []
    for index, entry in enumerate(layers):
        at = f"{where}[{index}]"
        if isinstance(entry, str):
            entry = {entry: None}
        if not isinstance(entry, Mapping) or len(entry) != 1:
            raise ConfigError(f"{at} must be a one-key mapping like {{fc: 32}} or {{relu: null}}, got {entry!r}")
        ((kind, value),) = entry.items()
        if kind not in LAYER_TYPES:
            raise ConfigError(f"{at}: unknown layer type {kind!r}; known: {list(LAYER_TYPES)}")
        if kind == "fc":
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{at}: fc size must be a positive integer, got {value!r}")
        elif kind == "leaky_relu":
            if value is None:
                value = LEAKY_RELU_DEFAULT_SLOPE
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{at}: leaky_relu slope must be a finite number, got {value!r}")
            value = float(value)
        elif value is not None:
            raise ConfigError(f"{at}: {kind} takes no parameter (write {{{kind}: null}}), got {value!r}")
        out.append({kind: value})
    return tuple(out)


def _layers_summary(layers: Sequence[Mapping[str, Any]]) -> str:
    parts = []
    for entry in layers:
        ((kind, value),) = entry.items()
        parts.append(kind if value is None else f"{kind} {value:g}")
    return ", ".join(parts) if parts else "(none)"


def _fc(size: int) -> dict[str, Any]:
    return {"fc": size}


def _leaky(slope: float) -> dict[str, Any]:
    return {"leaky_relu": slope}


@dataclass(frozen=True)
class NetworkOptions:
    """A feed-forward network as a layer list, without its output layer.

    The network builder adds the output layer the task fixes: a vector Q critic adds ``fc(n_actions)``,
    a deterministic actor adds ``fc(action_dim)`` and ``tanh`` scaled to the action bounds.
    In YAML a bare list is shorthand: ``critic: [{fc: 32}, {leaky_relu: 0.01}]``.
    """

    layers: tuple[dict[str, Any], ...] = _option(
        (_fc(32), _leaky(0.01), _fc(32), _leaky(0.01), _fc(32), _leaky(0.01)),
        toolbox=None,
        doc="rl_hil: hidden layers in order, e.g. [{fc: 32}, {leaky_relu: 0.01}, {relu: null}, {tanh: null}]",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "layers", normalize_layers(_where(self, "layers"), self.layers))


def _tutorial_dqn_critic() -> NetworkOptions:
    """Tutorial §4: obs(2) → fc32 → leaky 0.01 → fc32 → leaky → fc32 → leaky → (fc n_actions)."""
    return NetworkOptions()


def _tutorial_motor_actor() -> NetworkOptions:
    """Tutorial §5 (motor DDPG): obs(4) → fc32 → leaky 0.5, three times → (fc 1 → tanh)."""
    return NetworkOptions(layers=(_fc(32), _leaky(0.5), _fc(32), _leaky(0.5), _fc(32), _leaky(0.5)))


@dataclass(frozen=True)
class CriticNetworkOptions:
    """Q(s, a) = common(observation_path(s) + action_path(a)) → fc(1), the tutorial's two-path critic.

    The two paths join by addition (MATLAB ``additionLayer``), so both must end in an ``fc`` of the
    same width. Defaults are the tutorial's motor DDPG critic: obs → fc16 → leaky 0.5 → fc16;
    action → fc16; common: leaky 0.5 → fc16 → leaky 0.5 → (fc 1). The QUBE example adds a 100-wide
    observation path to a 300-wide action path, which MATLAB would reject; its config uses 100 for both.
    """

    observation_path: tuple[dict[str, Any], ...] = _option(
        (_fc(16), _leaky(0.5), _fc(16)), toolbox=None, doc="rl_hil: layers applied to the observation; ends in fc"
    )
    action_path: tuple[dict[str, Any], ...] = _option(
        (_fc(16),), toolbox=None, doc="rl_hil: layers applied to the action; ends in fc of the same width"
    )
    common_path: tuple[dict[str, Any], ...] = _option(
        (_leaky(0.5), _fc(16), _leaky(0.5)),
        toolbox=None,
        doc="rl_hil: layers after the sum; the output fc(1) is added by the builder",
    )

    def __post_init__(self) -> None:
        for name in ("observation_path", "action_path", "common_path"):
            object.__setattr__(self, name, normalize_layers(_where(self, name), getattr(self, name)))
        widths = {}
        for name in ("observation_path", "action_path"):
            path = getattr(self, name)
            if not path or "fc" not in path[-1]:
                raise ConfigError(f"{_where(self, name)} must end in an fc layer (the paths join by addition)")
            widths[name] = path[-1]["fc"]
        if widths["observation_path"] != widths["action_path"]:
            raise ConfigError(
                f"{type(self).__name__}: observation_path ends in fc {widths['observation_path']} but action_path "
                f"in fc {widths['action_path']}; the paths are added, so their widths must be equal"
            )


# --------------------------------------------------------------------------------------------------
# Optimizer and exploration


OPTIMIZER_ALGORITHMS = ("adam", "sgdm", "rmsprop")
GRADIENT_THRESHOLD_METHODS = ("l2norm", "global-l2norm", "absolute-value")


@dataclass(frozen=True)
class OptimizerOptions:
    """``rlOptimizerOptions``: one approximator's optimizer (the ``OptimizerParameters`` flattened)."""

    learn_rate: float = _option(0.01, toolbox="LearnRate", doc="learning rate")
    gradient_threshold: float = _option(
        math.inf,
        toolbox="GradientThreshold",
        doc="gradient clipping threshold (see GradientThresholdMethod); inf = none",
    )
    gradient_threshold_method: str = _option(
        "l2norm",
        toolbox="GradientThresholdMethod",
        doc="l2norm (each parameter tensor's gradient norm) | global-l2norm (all together) | absolute-value (elementwise)",
    )
    l2_regularization_factor: float = _option(
        1e-4, toolbox="L2RegularizationFactor", doc="factor of the L2 penalty on the weights"
    )
    algorithm: str = _option("adam", toolbox="Algorithm", doc="optimizer: adam | sgdm | rmsprop")
    momentum: float = _option(0.9, toolbox="Momentum", doc="momentum (sgdm)")
    epsilon: float = _option(1e-8, toolbox="Epsilon", doc="denominator offset (adam, rmsprop)")
    gradient_decay_factor: float = _option(
        0.9, toolbox="GradientDecayFactor", doc="decay of the gradient moving average (adam β₁)"
    )
    squared_gradient_decay_factor: float = _option(
        0.999,
        toolbox="SquaredGradientDecayFactor",
        doc="decay of the squared-gradient moving average (adam β₂, rmsprop)",
    )

    def __post_init__(self) -> None:
        require_positive(self, "learn_rate", "epsilon")
        if _require_number(self, "gradient_threshold", allow_inf=True) <= 0:
            raise ConfigError(f"{_where(self, 'gradient_threshold')} must be > 0 (inf: no clipping)")
        _canonical_choice(self, "gradient_threshold_method", GRADIENT_THRESHOLD_METHODS)
        require_non_negative(self, "l2_regularization_factor")
        _canonical_choice(self, "algorithm", OPTIMIZER_ALGORITHMS)
        for name in ("momentum", "gradient_decay_factor", "squared_gradient_decay_factor"):
            require_in_range(self, name, 0, 1)
            if getattr(self, name) == 1:
                raise ConfigError(f"{_where(self, name)} must be < 1, got 1")


@dataclass(frozen=True)
class EpsilonGreedyOptions:
    """``EpsilonGreedyExploration``: after every training step, ε ← ε·(1 − EpsilonDecay) while ε > EpsilonMin."""

    epsilon: float = _option(1.0, toolbox="Epsilon", doc="initial probability of a random action")
    epsilon_min: float = _option(0.01, toolbox="EpsilonMin", doc="ε stops decaying at this value")
    epsilon_decay: float = _option(0.005, toolbox="EpsilonDecay", doc="decay rate of ε per training step")

    def __post_init__(self) -> None:
        for name in ("epsilon", "epsilon_min", "epsilon_decay"):
            require_in_range(self, name, 0, 1)
        if self.epsilon_min > self.epsilon:
            raise ConfigError(
                f"{type(self).__name__}.epsilon_min ({self.epsilon_min}) must be <= epsilon ({self.epsilon})"
            )


_VARIANCE_ALIASES = {
    "Variance": "standard_deviation",
    "VarianceDecayRate": "standard_deviation_decay_rate",
    "VarianceMin": "standard_deviation_min",
}
"""Toolbox names before R2021a; the old "Variance" multiplied randn, i.e. it was the standard deviation."""


@dataclass(frozen=True)
class OUNoiseOptions:
    """``OrnsteinUhlenbeckActionNoise``, per action and per agent step Ts (the agent's SampleTime):

    x ← x + MeanAttractionConstant·(Mean − x)·Ts + σ·√Ts·N(0, 1);  then σ ← σ·(1 − decay) while σ > σ_min.
    """

    aliases: ClassVar[dict[str, str]] = _VARIANCE_ALIASES

    initial_action: float = _option(0.0, toolbox="InitialAction", doc="noise value x at the start of each episode")
    mean: float = _option(0.0, toolbox="Mean", doc="mean the noise is attracted to")
    mean_attraction_constant: float = _option(
        0.15, toolbox="MeanAttractionConstant", doc="θ, how fast the noise returns to the mean, 1/s"
    )
    standard_deviation: float = _option(0.3, toolbox="StandardDeviation", doc="σ, scale of the random increment")
    standard_deviation_decay_rate: float = _option(
        0.0, toolbox="StandardDeviationDecayRate", doc="σ ← σ·(1 − rate) after each step"
    )
    standard_deviation_min: float = _option(0.0, toolbox="StandardDeviationMin", doc="σ stops decaying at this value")

    def __post_init__(self) -> None:
        _require_number(self, "initial_action")
        _require_number(self, "mean")
        require_non_negative(self, "mean_attraction_constant", "standard_deviation", "standard_deviation_min")
        require_in_range(self, "standard_deviation_decay_rate", 0, 1)


@dataclass(frozen=True)
class GaussianNoiseOptions:
    """``GaussianActionNoise``: x = clip(Mean + σ·N(0, 1), LowerLimit, UpperLimit); σ decays as in OU.

    The class default σ = 0.1 is the TD3 exploration model's default; the TD3 target-policy
    smoothing model uses σ = 0.2 limited to ±0.5 (see :class:`TD3AgentOptions`).
    """

    aliases: ClassVar[dict[str, str]] = _VARIANCE_ALIASES

    mean: float = _option(0.0, toolbox="Mean", doc="mean of the noise")
    standard_deviation: float = _option(0.1, toolbox="StandardDeviation", doc="σ of the noise")
    standard_deviation_decay_rate: float = _option(
        0.0, toolbox="StandardDeviationDecayRate", doc="σ ← σ·(1 − rate) after each step"
    )
    standard_deviation_min: float = _option(0.0, toolbox="StandardDeviationMin", doc="σ stops decaying at this value")
    lower_limit: float = _option(-math.inf, toolbox="LowerLimit", doc="samples are clipped below at this value")
    upper_limit: float = _option(math.inf, toolbox="UpperLimit", doc="samples are clipped above at this value")

    def __post_init__(self) -> None:
        _require_number(self, "mean")
        require_non_negative(self, "standard_deviation", "standard_deviation_min")
        require_in_range(self, "standard_deviation_decay_rate", 0, 1)
        low = _require_number(self, "lower_limit", allow_inf=True)
        high = _require_number(self, "upper_limit", allow_inf=True)
        if not low < high:
            raise ConfigError(f"{type(self).__name__}.lower_limit ({low}) must be < upper_limit ({high})")


def _td3_smoothing_noise() -> GaussianNoiseOptions:
    return GaussianNoiseOptions(standard_deviation=0.2, lower_limit=-0.5, upper_limit=0.5)


# --------------------------------------------------------------------------------------------------
# Agents


def _common_agent_checks(opts: Any) -> None:
    require_positive(opts, "sample_time")
    require_in_range(opts, "discount_factor", 0, 1)
    require_in_range(opts, "target_smooth_factor", 0, 1)
    if opts.target_smooth_factor == 0:
        raise ConfigError(f"{_where(opts, 'target_smooth_factor')} must be > 0 (1 = copy the weights)")
    require_int(opts, "target_update_frequency", minimum=1)
    require_int(opts, "experience_buffer_length", minimum=1)
    require_int(opts, "mini_batch_size", minimum=1)
    require_int(opts, "num_steps_to_look_ahead", minimum=1)
    require_int(opts, "warmup_steps", minimum=0)
    _require_bool(opts, "reset_experience_buffer_before_training")
    if opts.mini_batch_size > opts.experience_buffer_length:
        raise ConfigError(
            f"{type(opts).__name__}.mini_batch_size ({opts.mini_batch_size}) must be <= "
            f"experience_buffer_length ({opts.experience_buffer_length})"
        )


_SAMPLE_TIME_DOC = "agent sample time Ts, s (also the Ts of the noise law); the toolbox's default is 1"
_WARMUP_DOC = (
    "rl_hil: environment steps taken with uniformly random actions (no updates) before learning "
    "starts; updates begin once the buffer holds max(MiniBatchSize, this) experiences"
)


# Fields every off-policy agent's options share, defined once (same toolbox name, default, meaning).
def _sample_time() -> Any:
    return _option(1.0, toolbox="SampleTime", doc=_SAMPLE_TIME_DOC)


def _discount_factor() -> Any:
    return _option(0.99, toolbox="DiscountFactor", doc="γ, discount of future rewards")


def _experience_buffer_length() -> Any:
    return _option(10000, toolbox="ExperienceBufferLength", doc="replay buffer capacity")


def _mini_batch_size() -> Any:
    return _option(64, toolbox="MiniBatchSize", doc="experiences per gradient step")


def _num_steps_to_look_ahead() -> Any:
    return _option(1, toolbox="NumStepsToLookAhead", doc="n of the n-step return used in the target")


def _reset_experience_buffer() -> Any:
    return _option(
        False, toolbox="ResetExperienceBufferBeforeTraining", doc="empty the buffer when training (re)starts"
    )


def _actor_optimizer_options() -> Any:
    return _option(toolbox="ActorOptimizerOptions", doc="actor optimizer", factory=OptimizerOptions)


def _warmup_steps() -> Any:
    return _option(0, toolbox=None, doc=_WARMUP_DOC)


@dataclass(frozen=True)
class DQNAgentOptions:
    """``rlDQNAgentOptions`` plus the critic network (tutorial §4)."""

    sample_time: float = _sample_time()
    discount_factor: float = _discount_factor()
    use_double_dqn: bool = _option(
        True, toolbox="UseDoubleDQN", doc="double DQN target (online net picks, target net evaluates)"
    )
    epsilon_greedy_exploration: EpsilonGreedyOptions = _option(
        toolbox="EpsilonGreedyExploration", doc="epsilon-greedy exploration", factory=EpsilonGreedyOptions
    )
    target_smooth_factor: float = _option(
        1e-3, toolbox="TargetSmoothFactor", doc="τ: target ← τ·online + (1 − τ)·target at each target update"
    )
    target_update_frequency: int = _option(
        1,
        toolbox="TargetUpdateFrequency",
        doc="training steps between target updates (1 with τ<1: smoothing; >1 with τ=1: periodic; >1 with τ<1: periodic smoothing)",
    )
    experience_buffer_length: int = _experience_buffer_length()
    mini_batch_size: int = _mini_batch_size()
    num_steps_to_look_ahead: int = _num_steps_to_look_ahead()
    reset_experience_buffer_before_training: bool = _reset_experience_buffer()
    critic_optimizer_options: OptimizerOptions = _option(
        toolbox="CriticOptimizerOptions", doc="critic optimizer", factory=OptimizerOptions
    )
    critic: NetworkOptions = _option(
        toolbox=None,
        doc="rl_hil: vector Q critic hidden layers; the output fc(n_actions) is added (default: tutorial §4 net)",
        factory=_tutorial_dqn_critic,
    )
    warmup_steps: int = _warmup_steps()

    def __post_init__(self) -> None:
        _common_agent_checks(self)
        _require_bool(self, "use_double_dqn")
        _require_instance(self, "epsilon_greedy_exploration", EpsilonGreedyOptions)
        _require_instance(self, "critic_optimizer_options", OptimizerOptions)
        _require_instance(self, "critic", NetworkOptions)


@dataclass(frozen=True)
class DDPGAgentOptions:
    """``rlDDPGAgentOptions`` plus the actor and critic networks (tutorial §5, §6)."""

    sample_time: float = _sample_time()
    discount_factor: float = _discount_factor()
    target_smooth_factor: float = _option(
        1e-3, toolbox="TargetSmoothFactor", doc="τ: targets ← τ·online + (1 − τ)·targets at each target update"
    )
    target_update_frequency: int = _option(
        1, toolbox="TargetUpdateFrequency", doc="training steps between target updates"
    )
    experience_buffer_length: int = _experience_buffer_length()
    mini_batch_size: int = _mini_batch_size()
    num_steps_to_look_ahead: int = _num_steps_to_look_ahead()
    reset_experience_buffer_before_training: bool = _reset_experience_buffer()
    noise_options: OUNoiseOptions = _option(
        toolbox="NoiseOptions", doc="Ornstein–Uhlenbeck exploration noise", factory=OUNoiseOptions
    )
    actor_optimizer_options: OptimizerOptions = _actor_optimizer_options()
    critic_optimizer_options: OptimizerOptions = _option(
        toolbox="CriticOptimizerOptions", doc="critic optimizer", factory=OptimizerOptions
    )
    actor: NetworkOptions = _option(
        toolbox=None,
        doc="rl_hil: actor hidden layers; fc(action_dim) → tanh → scale to the bounds is added",
        factory=_tutorial_motor_actor,
    )
    critic: CriticNetworkOptions = _option(
        toolbox=None, doc="rl_hil: two-path Q(s, a) critic", factory=CriticNetworkOptions
    )
    warmup_steps: int = _warmup_steps()

    def __post_init__(self) -> None:
        _common_agent_checks(self)
        _require_instance(self, "noise_options", OUNoiseOptions)
        _require_instance(self, "actor_optimizer_options", OptimizerOptions)
        _require_instance(self, "critic_optimizer_options", OptimizerOptions)
        _require_instance(self, "actor", NetworkOptions)
        _require_instance(self, "critic", CriticNetworkOptions)


@dataclass(frozen=True)
class TD3AgentOptions:
    """``rlTD3AgentOptions``: DDPG with twin critics, target policy smoothing and delayed actor updates.

    Defaults as the toolbox lists them for TD3: τ = 0.005 and target/policy updates every 2 steps.
    """

    sample_time: float = _sample_time()
    discount_factor: float = _discount_factor()
    target_smooth_factor: float = _option(
        5e-3, toolbox="TargetSmoothFactor", doc="τ: targets ← τ·online + (1 − τ)·targets at each target update"
    )
    target_update_frequency: int = _option(
        2, toolbox="TargetUpdateFrequency", doc="training steps between target updates"
    )
    policy_update_frequency: int = _option(
        2, toolbox="PolicyUpdateFrequency", doc="critic steps per actor step (the delayed policy update)"
    )
    experience_buffer_length: int = _experience_buffer_length()
    mini_batch_size: int = _mini_batch_size()
    num_steps_to_look_ahead: int = _num_steps_to_look_ahead()
    reset_experience_buffer_before_training: bool = _reset_experience_buffer()
    exploration_model: GaussianNoiseOptions = _option(
        toolbox="ExplorationModel",
        doc="Gaussian exploration noise added to the actor's action",
        factory=GaussianNoiseOptions,
    )
    target_policy_smooth_model: GaussianNoiseOptions = _option(
        toolbox="TargetPolicySmoothModel",
        doc="clipped Gaussian noise on the target action (σ 0.2, limits ±0.5)",
        factory=_td3_smoothing_noise,
    )
    actor_optimizer_options: OptimizerOptions = _actor_optimizer_options()
    critic_optimizer_options: OptimizerOptions = _option(
        toolbox="CriticOptimizerOptions", doc="optimizer of each critic", factory=OptimizerOptions
    )
    actor: NetworkOptions = _option(
        toolbox=None,
        doc="rl_hil: actor hidden layers; fc(action_dim) → tanh → scale to the bounds is added",
        factory=_tutorial_motor_actor,
    )
    critic: CriticNetworkOptions = _option(
        toolbox=None, doc="rl_hil: two-path Q(s, a) critic (both twins)", factory=CriticNetworkOptions
    )
    warmup_steps: int = _warmup_steps()

    def __post_init__(self) -> None:
        _common_agent_checks(self)
        require_int(self, "policy_update_frequency", minimum=1)
        _require_instance(self, "exploration_model", GaussianNoiseOptions)
        _require_instance(self, "target_policy_smooth_model", GaussianNoiseOptions)
        _require_instance(self, "actor_optimizer_options", OptimizerOptions)
        _require_instance(self, "critic_optimizer_options", OptimizerOptions)
        _require_instance(self, "actor", NetworkOptions)
        _require_instance(self, "critic", CriticNetworkOptions)


@dataclass(frozen=True)
class EntropyWeightOptions:
    """``EntropyWeightOptions`` of SAC: the temperature α and its tuning toward TargetEntropy."""

    entropy_weight: float = _option(1.0, toolbox="EntropyWeight", doc="initial α")
    target_entropy: float | None = _option(
        None, toolbox="TargetEntropy", doc="entropy α is tuned toward; null = −(number of actions)"
    )
    learn_rate: float = _option(3e-4, toolbox="LearnRate", doc="learning rate of log α (0 = fixed α)")
    gradient_threshold: float = _option(
        math.inf, toolbox="GradientThreshold", doc="gradient clipping threshold of log α; inf = none"
    )
    algorithm: str = _option("adam", toolbox="Algorithm", doc="optimizer of log α: adam | sgdm | rmsprop")

    def __post_init__(self) -> None:
        require_positive(self, "entropy_weight")
        require_non_negative(self, "learn_rate")
        if self.target_entropy is not None:
            _require_number(self, "target_entropy")
        if _require_number(self, "gradient_threshold", allow_inf=True) <= 0:
            raise ConfigError(f"{_where(self, 'gradient_threshold')} must be > 0 (inf: no clipping)")
        _canonical_choice(self, "algorithm", OPTIMIZER_ALGORITHMS)


@dataclass(frozen=True)
class SACAgentOptions:
    """``rlSACAgentOptions``: soft actor-critic with twin critics and a tanh-squashed Gaussian actor."""

    sample_time: float = _sample_time()
    discount_factor: float = _discount_factor()
    target_smooth_factor: float = _option(
        1e-3, toolbox="TargetSmoothFactor", doc="τ: target critics ← τ·online + (1 − τ)·target"
    )
    target_update_frequency: int = _option(
        1, toolbox="TargetUpdateFrequency", doc="training steps between target updates"
    )
    policy_update_frequency: int = _option(1, toolbox="PolicyUpdateFrequency", doc="training steps between actor steps")
    critic_update_frequency: int = _option(
        1, toolbox="CriticUpdateFrequency", doc="training steps between critic steps"
    )
    experience_buffer_length: int = _experience_buffer_length()
    mini_batch_size: int = _mini_batch_size()
    num_steps_to_look_ahead: int = _num_steps_to_look_ahead()
    reset_experience_buffer_before_training: bool = _reset_experience_buffer()
    entropy_weight_options: EntropyWeightOptions = _option(
        toolbox="EntropyWeightOptions", doc="entropy temperature α and its tuning", factory=EntropyWeightOptions
    )
    actor_optimizer_options: OptimizerOptions = _actor_optimizer_options()
    critic_optimizer_options: OptimizerOptions = _option(
        toolbox="CriticOptimizerOptions", doc="optimizer of each critic", factory=OptimizerOptions
    )
    actor: NetworkOptions = _option(
        toolbox=None,
        doc="rl_hil: actor hidden layers shared by the mean and log-std heads",
        factory=_tutorial_motor_actor,
    )
    critic: CriticNetworkOptions = _option(
        toolbox=None, doc="rl_hil: two-path Q(s, a) critic (both twins)", factory=CriticNetworkOptions
    )
    warmup_steps: int = _warmup_steps()

    def __post_init__(self) -> None:
        _common_agent_checks(self)
        require_int(self, "policy_update_frequency", minimum=1)
        require_int(self, "critic_update_frequency", minimum=1)
        _require_instance(self, "entropy_weight_options", EntropyWeightOptions)
        _require_instance(self, "actor_optimizer_options", OptimizerOptions)
        _require_instance(self, "critic_optimizer_options", OptimizerOptions)
        _require_instance(self, "actor", NetworkOptions)
        _require_instance(self, "critic", CriticNetworkOptions)


AgentOptions = DQNAgentOptions | DDPGAgentOptions | TD3AgentOptions | SACAgentOptions

AGENT_OPTIONS: dict[str, type] = {
    "dqn": DQNAgentOptions,
    "ddpg": DDPGAgentOptions,
    "td3": TD3AgentOptions,
    "sac": SACAgentOptions,
}
"""Agent kind (``TrainConfig.agent``) → its options class."""


# --------------------------------------------------------------------------------------------------
# Training and simulation

STOP_TRAINING_CRITERIA = (
    "AverageSteps",
    "AverageReward",
    "EpisodeReward",
    "GlobalStepCount",
    "EpisodeCount",
    "EvaluationStatistic",
    "None",
)
SAVE_AGENT_CRITERIA = STOP_TRAINING_CRITERIA
PLOTS = ("training-progress", "none")


@dataclass(frozen=True)
class TrainingOptions:
    """``rlTrainingOptions``. Criteria compare with ≥ against their value; averages use the window."""

    max_episodes: int = _option(500, toolbox="MaxEpisodes", doc="training stops after this many episodes")
    max_steps_per_episode: int = _option(
        500, toolbox="MaxStepsPerEpisode", doc="an episode is cut after this many steps if the env has not ended it"
    )
    score_averaging_window_length: int = _option(
        5, toolbox="ScoreAveragingWindowLength", doc="episodes in the running averages (AverageReward, AverageSteps)"
    )
    stop_training_criteria: str = _option(
        "AverageSteps",
        toolbox="StopTrainingCriteria",
        doc="AverageSteps | AverageReward | EpisodeReward | GlobalStepCount | EpisodeCount | EvaluationStatistic | None",
    )
    stop_training_value: float = _option(
        500.0, toolbox="StopTrainingValue", doc="training stops when the criterion's statistic ≥ this"
    )
    save_agent_criteria: str = _option(
        "None",
        toolbox="SaveAgentCriteria",
        doc="same choices; the agent is saved whenever its statistic ≥ SaveAgentValue",
    )
    save_agent_value: float | None = _option(
        None, toolbox="SaveAgentValue", doc="threshold of SaveAgentCriteria (null when the criterion is None)"
    )
    save_agent_directory: str = _option(
        "savedAgents", toolbox="SaveAgentDirectory", doc="where saved agents go (relative to the run's output_dir)"
    )
    verbose: bool = _option(False, toolbox="Verbose", doc="print a line per episode")
    plots: str = _option("training-progress", toolbox="Plots", doc="training-progress (Episode Manager figure) | none")

    def __post_init__(self) -> None:
        require_int(self, "max_episodes", minimum=1)
        require_int(self, "max_steps_per_episode", minimum=1)
        require_int(self, "score_averaging_window_length", minimum=1)
        _canonical_choice(self, "stop_training_criteria", STOP_TRAINING_CRITERIA)
        _canonical_choice(self, "save_agent_criteria", SAVE_AGENT_CRITERIA)
        _canonical_choice(self, "plots", PLOTS)
        _require_number(self, "stop_training_value", allow_inf=True)
        if self.save_agent_value is not None:
            _require_number(self, "save_agent_value", allow_inf=True)
        elif self.save_agent_criteria != "None":
            raise ConfigError(
                f"{type(self).__name__}.save_agent_value must be a number when save_agent_criteria is "
                f"{self.save_agent_criteria!r}"
            )
        if not isinstance(self.save_agent_directory, str) or not self.save_agent_directory:
            raise ConfigError(f"{_where(self, 'save_agent_directory')} must be a non-empty path string")
        _require_bool(self, "verbose")


EVALUATION_STATISTICS = ("MeanEpisodeReward", "MedianEpisodeReward", "MaxEpisodeReward", "MinEpisodeReward")


@dataclass(frozen=True)
class EvaluatorOptions:
    """``rlEvaluator``: greedy evaluation episodes during training.

    Every ``EvaluationFrequency`` training episodes the trainer runs ``NumEpisodes`` episodes of the
    greedy policy (no exploration noise, nothing stored, no update) with env seeds ``RandomSeeds``,
    ``RandomSeeds + 1``, …, and reduces their rewards to the EvaluationStatistic that the
    ``EvaluationStatistic`` criteria of the training options compare. The rl_hil fields let the
    evaluation episodes differ from training ones (longer, other starts), e.g. to match validation.
    """

    evaluation_frequency: int = _option(
        100, toolbox="EvaluationFrequency", doc="training episodes between evaluations"
    )
    num_episodes: int = _option(10, toolbox="NumEpisodes", doc="greedy episodes per evaluation")
    evaluation_statistic_type: str = _option(
        "MeanEpisodeReward",
        toolbox="EvaluationStatisticType",
        doc="MeanEpisodeReward | MedianEpisodeReward | MaxEpisodeReward | MinEpisodeReward",
    )
    random_seeds: int = _option(
        1000, toolbox="RandomSeeds", doc="env seed of the first evaluation episode (the others count up)"
    )
    max_steps_per_episode: int | None = _option(
        None, toolbox=None, doc="rl_hil: steps per evaluation episode (null: the training MaxStepsPerEpisode)"
    )
    env_config: dict[str, Any] = _option(
        toolbox=None, doc="rl_hil: env config entries that replace the training env's for evaluation", factory=dict
    )

    def __post_init__(self) -> None:
        require_int(self, "evaluation_frequency", minimum=1)
        require_int(self, "num_episodes", minimum=1)
        require_int(self, "random_seeds", minimum=0)
        if self.max_steps_per_episode is not None:
            require_int(self, "max_steps_per_episode", minimum=1)
        _canonical_choice(self, "evaluation_statistic_type", EVALUATION_STATISTICS)
        if not isinstance(self.env_config, Mapping):
            raise ConfigError(f"{_where(self, 'env_config')} must be a mapping, got {self.env_config!r}")
        object.__setattr__(self, "env_config", copy.deepcopy(dict(self.env_config)))

    def statistic(self, rewards: Sequence[float]) -> float:
        """The EvaluationStatistic of one evaluation's episode rewards."""
        values = [float(r) for r in rewards]
        if not values:
            raise ValueError("an evaluation needs at least one episode reward")
        reduce = {"Mean": statistics.fmean, "Median": statistics.median, "Max": max, "Min": min}
        return float(reduce[self.evaluation_statistic_type.removesuffix("EpisodeReward")](values))


@dataclass(frozen=True)
class SimulationOptions:
    """``rlSimulationOptions``: validation runs of a trained policy."""

    max_steps: int = _option(500, toolbox="MaxSteps", doc="steps per simulation")
    number_of_simulations: int = _option(1, toolbox="NumSimulations", doc="simulations to run")

    def __post_init__(self) -> None:
        require_int(self, "max_steps", minimum=1)
        require_int(self, "number_of_simulations", minimum=1)


OPTION_CLASSES: tuple[type, ...] = (
    DQNAgentOptions,
    DDPGAgentOptions,
    TD3AgentOptions,
    SACAgentOptions,
    TrainingOptions,
    EvaluatorOptions,
    SimulationOptions,
)
"""Top-level option classes (their nested classes are reached through them)."""


# --------------------------------------------------------------------------------------------------
# Loading


_NUMERIC_STRING = re.compile(
    r"^\s*[-+]?(?:\d[\d_]*\.?[\d_]*|\.\d[\d_]*)(?:[eE][-+]?\d+)?\s*$|^\s*[-+]?\.?inf\s*$", re.I
)


def _field_kinds(cls: type) -> dict[str, tuple[type, ...]]:
    """Field name → the plain types its annotation allows (``float | None`` → (float, NoneType))."""
    hints = typing.get_type_hints(cls)
    kinds: dict[str, tuple[type, ...]] = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        origin = typing.get_origin(hint)
        if origin is Union or origin is types.UnionType:
            kinds[f.name] = tuple(a for a in typing.get_args(hint) if isinstance(a, type))
        else:
            kinds[f.name] = (origin or hint,) if isinstance(origin or hint, type) else ()
    return kinds


def _coerce_scalar(where: str, kinds: tuple[type, ...], value: Any) -> Any:
    """Integral floats into int fields, ints into float fields; numeric strings are refused with advice."""
    numeric = int in kinds or float in kinds
    if not numeric:
        return value
    if isinstance(value, str) and _NUMERIC_STRING.match(value):
        raise ConfigError(
            f"{where} must be a number, got the string {value!r}. PyYAML reads exponent numbers without a "
            f"decimal point and signed exponent (2e6, 1e-4) as text: write 2.0e+6 / 1.0e-4, or load the "
            f"file with rl_hil.agents.options.load_yaml (load_train_config does), which reads 2e6 as a number"
        )
    if isinstance(value, bool):
        return value
    if int in kinds and isinstance(value, float) and value.is_integer():
        return int(value)
    if float in kinds and int not in kinds and isinstance(value, int):
        return float(value)
    return value


def _key_map(cls: type) -> dict[str, str]:
    """Accepted key → field name: field names, toolbox names and the class's aliases."""
    keys: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        keys[f.name] = f.name
        if f.metadata.get("toolbox"):
            keys[f.metadata["toolbox"]] = f.name
    keys.update(getattr(cls, "aliases", {}))
    return keys


def load_options(cls: type[T], values: Any, *, base: T | None = None, where: str | None = None) -> T:
    """Build options class ``cls`` from a mapping of toolbox names and/or field names.

    Nested option objects take nested mappings, merged onto ``base`` (default ``cls()``) field by
    field; a :class:`NetworkOptions` also takes a bare layer list. An instance of ``cls`` is returned
    as it is, ``None`` gives ``base``. Unknown keys, and two keys naming the same field (e.g.
    ``DiscountFactor`` and ``discount_factor``, or ``Variance`` and ``StandardDeviation``), raise
    :class:`ConfigError` naming them; range checks are the dataclass's own and name the field.
    """
    where = where or cls.__name__
    if isinstance(values, cls):
        return values
    start = base if base is not None else cls()
    if values is None:
        return start
    if cls is NetworkOptions and isinstance(values, Sequence) and not isinstance(values, (str, bytes)):
        values = {"layers": values}
    if not isinstance(values, Mapping):
        expected = "a layer list or a mapping" if cls is NetworkOptions else "a mapping of options"
        raise ConfigError(f"{where} expects {expected}, got {type(values).__name__} {values!r}")
    keys = _key_map(cls)
    unknown = [k for k in values if k not in keys]
    if unknown:
        known = sorted({f.metadata.get("toolbox") or f.name for f in dataclasses.fields(cls)})
        raise ConfigError(f"{where} has no option(s) {unknown}; known: {known} (or their snake_case field names)")
    given: dict[str, str] = {}
    for key in values:
        name = keys[key]
        if name in given:
            raise ConfigError(f"{where}: {given[name]!r} and {key!r} both set {name}; give one of them")
        given[name] = key
    kinds = _field_kinds(cls)
    changes: dict[str, Any] = {}
    for key, value in values.items():
        name = keys[key]
        current = getattr(start, name)
        sub_where = f"{where}.{name}"
        if dataclasses.is_dataclass(current):
            value = load_options(type(current), value, base=current, where=sub_where)
        else:
            value = _coerce_scalar(sub_where, kinds[name], value)
        changes[name] = value
    try:
        return dataclasses.replace(start, **changes)  # type: ignore[type-var]
    except ConfigError as exc:
        if where == cls.__name__:
            raise
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:  # a value of a type __post_init__ did not anticipate
        raise ConfigError(f"{where}: {exc}") from None


def to_mapping(options: Any, *, toolbox_names: bool = False) -> dict[str, Any]:
    """Options object → plain nested dict (lists, floats, str), e.g. for a checkpoint or YAML.

    ``toolbox_names=True`` writes toolbox names where a field has one. ``load_options`` of the
    result gives an equal object.
    """
    out: dict[str, Any] = {}
    for f in dataclasses.fields(options):
        key = (f.metadata.get("toolbox") or f.name) if toolbox_names else f.name
        value = getattr(options, f.name)
        if dataclasses.is_dataclass(value):
            value = to_mapping(value, toolbox_names=toolbox_names)
        elif isinstance(value, tuple):
            value = [dict(v) if isinstance(v, Mapping) else v for v in value]
        elif isinstance(value, Mapping):
            value = copy.deepcopy(dict(value))
        out[key] = value
    return out


# --------------------------------------------------------------------------------------------------
# Training configuration (YAML)


@dataclass(frozen=True)
class TrainConfig:
    """A training run: env, agent with its options, training and validation options, seed, output.

    The YAML file holds these keys; ``agent_options`` is loaded as the options class of ``agent``.
    """

    env_id: str = _option(toolbox=None, doc="rl_hil: gymnasium id, e.g. rl_hil/DCMotorDQN-v0")
    agent: str = _option(toolbox=None, doc="rl_hil: dqn | ddpg | td3 | sac")
    env_config: dict[str, Any] = _option(
        toolbox=None, doc="rl_hil: mapping passed as gymnasium.make(env_id, config=...)", factory=dict
    )
    agent_options: Any = _option(
        None, toolbox=None, doc="rl_hil: options of the agent kind (DQNAgentOptions for dqn, …); null = defaults"
    )
    training_options: TrainingOptions = _option(toolbox=None, doc="rl_hil: rlTrainingOptions", factory=TrainingOptions)
    simulation_options: SimulationOptions = _option(
        toolbox=None, doc="rl_hil: rlSimulationOptions for validation", factory=SimulationOptions
    )
    evaluator: EvaluatorOptions | None = _option(
        None, toolbox=None, doc="rl_hil: rlEvaluator options (null: no evaluation episodes)"
    )
    seed: int = _option(0, toolbox=None, doc="rl_hil: seed of every generator of the run")
    output_dir: str = _option("runs", toolbox=None, doc="rl_hil: run directory (relative: to the working directory)")

    def __post_init__(self) -> None:
        if not isinstance(self.env_id, str) or not self.env_id:
            raise ConfigError(f"{_where(self, 'env_id')} must be a gymnasium env id string, got {self.env_id!r}")
        _canonical_choice(self, "agent", tuple(AGENT_OPTIONS))
        if not isinstance(self.env_config, Mapping):
            raise ConfigError(f"{_where(self, 'env_config')} must be a mapping, got {self.env_config!r}")
        object.__setattr__(self, "env_config", copy.deepcopy(dict(self.env_config)))
        expected = AGENT_OPTIONS[self.agent]
        if self.agent_options is None:
            object.__setattr__(self, "agent_options", expected())
        elif not isinstance(self.agent_options, expected):
            raise ConfigError(
                f"{_where(self, 'agent_options')} must be {expected.__name__} for agent {self.agent!r}, "
                f"got {type(self.agent_options).__name__}"
            )
        _require_instance(self, "training_options", TrainingOptions)
        _require_instance(self, "simulation_options", SimulationOptions)
        if self.evaluator is not None:
            _require_instance(self, "evaluator", EvaluatorOptions)
        opts = self.training_options
        for name in ("stop_training_criteria", "save_agent_criteria"):
            if getattr(opts, name) == "EvaluationStatistic" and self.evaluator is None:
                raise ConfigError(
                    f"TrainConfig.training_options.{name} is EvaluationStatistic but there is no evaluator; "
                    "add an evaluator: mapping (EvaluationFrequency, NumEpisodes, ...)"
                )
        require_int(self, "seed", minimum=0)
        if not isinstance(self.output_dir, str) or not self.output_dir:
            raise ConfigError(f"{_where(self, 'output_dir')} must be a non-empty path string")


def train_config_from_mapping(values: Any) -> TrainConfig:
    """Build a :class:`TrainConfig` from a mapping (e.g. parsed YAML) with the :func:`load_options` rules."""
    if isinstance(values, TrainConfig):
        return values
    if not isinstance(values, Mapping):
        raise ConfigError(f"TrainConfig expects a mapping, got {type(values).__name__}")
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    unknown = [k for k in values if k not in names]
    if unknown:
        raise ConfigError(f"TrainConfig has no key(s) {unknown}; known: {names}")
    missing = [k for k in ("env_id", "agent") if k not in values]
    if missing:
        raise ConfigError(f"TrainConfig needs {missing}")
    kwargs = dict(values)
    agent = kwargs["agent"]
    if isinstance(agent, str) and agent.lower() in AGENT_OPTIONS:
        kwargs["agent_options"] = load_options(
            AGENT_OPTIONS[agent.lower()], values.get("agent_options"), where="TrainConfig.agent_options"
        )
    if kwargs.get("evaluator") is not None:
        kwargs["evaluator"] = load_options(EvaluatorOptions, kwargs["evaluator"], where="TrainConfig.evaluator")
    for name, cls in (("training_options", TrainingOptions), ("simulation_options", SimulationOptions)):
        if name in kwargs:
            kwargs[name] = load_options(cls, kwargs[name], where=f"TrainConfig.{name}")
    if kwargs.get("env_config") is None:
        kwargs.pop("env_config", None)
    if "seed" in kwargs:
        kwargs["seed"] = _coerce_scalar("TrainConfig.seed", (int,), kwargs["seed"])
    return TrainConfig(**kwargs)


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``2e6``, ``1e-4``, ``2.0e6`` as floats (YAML 1.2 style)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9][0-9_]*)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def load_yaml(source: str | Path) -> Any:
    """Parse a YAML file (a :class:`~pathlib.Path` or a path string) with exponent numbers as floats."""
    text = Path(source).read_text(encoding="utf-8")
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


def load_train_config(path: str | Path) -> TrainConfig:
    """Read a training config YAML; errors name the file and the field."""
    try:
        values = load_yaml(path)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    try:
        return train_config_from_mapping(values)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------------------------------
# Documentation table


def _format_default(value: Any) -> str:
    if dataclasses.is_dataclass(value):
        return "(below)"
    if isinstance(value, tuple) and all(isinstance(v, Mapping) for v in value):
        return _layers_summary(value)
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "inf" if value == math.inf else "-inf" if value == -math.inf else f"{value:g}"
    return str(value)


def _rows(cls: type, instance: Any, toolbox_prefix: str, field_prefix: str) -> list[tuple[str, str, str, str]]:
    rows = []
    aliases_of: dict[str, list[str]] = {}
    for alias, name in getattr(cls, "aliases", {}).items():
        aliases_of.setdefault(name, []).append(alias)
    for f in dataclasses.fields(cls):
        toolbox = f.metadata.get("toolbox")
        value = getattr(instance, f.name)
        doc = f.metadata.get("doc", "")
        if f.name in aliases_of:
            doc += f" (older toolbox name: {', '.join(toolbox_prefix + a for a in aliases_of[f.name])})"
        shown = f"{toolbox_prefix}{toolbox}" if toolbox else "—"
        rows.append((shown, f"{field_prefix}{f.name}", _format_default(value), doc))
        if dataclasses.is_dataclass(value):
            sub_toolbox = f"{toolbox_prefix}{toolbox}." if toolbox else toolbox_prefix
            rows.extend(_rows(type(value), value, sub_toolbox, f"{field_prefix}{f.name}."))
    return rows


def options_table(cls: type | None = None) -> str:
    """Markdown table (toolbox name | rl_hil field | default | meaning) of ``cls``, nested options flattened.

    With no class, one titled table per top-level options class (:data:`OPTION_CLASSES`).
    """
    if cls is None:
        return "\n\n".join(f"### {c.__name__}\n\n{options_table(c)}" for c in OPTION_CLASSES)
    lines = ["| toolbox name | rl_hil field | default | meaning |", "| --- | --- | --- | --- |"]
    for row in _rows(cls, cls(), "", ""):
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |")
    return "\n".join(lines)


__all__ = [
    "AGENT_OPTIONS",
    "LAYER_TYPES",
    "OPTION_CLASSES",
    "AgentOptions",
    "CriticNetworkOptions",
    "DDPGAgentOptions",
    "DQNAgentOptions",
    "EntropyWeightOptions",
    "EpsilonGreedyOptions",
    "EvaluatorOptions",
    "GaussianNoiseOptions",
    "NetworkOptions",
    "OUNoiseOptions",
    "OptimizerOptions",
    "SACAgentOptions",
    "SimulationOptions",
    "TD3AgentOptions",
    "TrainConfig",
    "TrainingOptions",
    "load_options",
    "load_train_config",
    "load_yaml",
    "normalize_layers",
    "options_table",
    "to_mapping",
    "train_config_from_mapping",
]
