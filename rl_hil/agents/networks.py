"""Neural networks built from a layer list, as the toolbox builds them from layer arrays.

A network is configured as a list of one-key mappings, read top to bottom like the tutorial's
MATLAB layer arrays:

| entry                     | layer                                   | toolbox counterpart           |
| ------------------------- | --------------------------------------- | ----------------------------- |
| ``{"fc": 200}``           | fully connected, 200 outputs            | ``fullyConnectedLayer(200)``  |
| ``{"leaky_relu": 0.5}``   | leaky ReLU with slope 0.5 for x < 0     | ``leakyReluLayer(0.5)``       |
| ``{"relu": None}``        | ReLU                                    | ``reluLayer``                 |
| ``{"tanh": None}``        | tanh                                    | ``tanhLayer``                 |

The input layer (``featureInputLayer``) is implied by the observation/action size, and each
approximator appends its own output layer, so a config lists the hidden layers only:

- :class:`VectorQNetwork` (``rlVectorQValueFunction``): hidden layers → ``fc(n_actions)``.
- :class:`Actor` (``rlContinuousDeterministicActor``): hidden layers → ``fc(action_dim)`` → tanh →
  ``action_scale · y + action_bias`` (the toolbox's ``scalingLayer``); scale and bias are registered
  buffers, so they travel with ``state_dict()`` and the export.
- :class:`QCritic` (``rlQValueFunction`` with two input paths joined by ``additionLayer``):
  ``Q(s, a) = common(observation_path(s) + action_path(a))`` → ``fc(1)``. The two paths must end in
  the same width. The tutorial's QUBE critic adds a 100-wide observation path to a 300-wide action
  path, which MATLAB rejects at ``connectLayers`` (a slip in the text): our default uses 100 for both.
- :class:`GaussianActor` (``rlContinuousGaussianActor``, used by SAC): hidden layers → mean and
  log-standard-deviation heads; actions are tanh-squashed and scaled like :class:`Actor`.

Weights are initialised like the toolbox's ``fullyConnectedLayer`` defaults (Glorot-uniform
weights, zero biases) from a passed-in ``torch.Generator``, never from the global RNG.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from rl_hil.config.checks import ConfigError

LayerSpec = Mapping[str, Any]

#: Activation layer names and whether they take a parameter.
_ACTIVATIONS = ("leaky_relu", "relu", "tanh")


def _layer_list(layers: Any) -> list[LayerSpec]:
    """Accept a layer list or an options object holding one in ``.layers``."""
    if hasattr(layers, "layers"):
        layers = layers.layers
    if layers is None:
        return []
    if isinstance(layers, (str, bytes)) or not isinstance(layers, Sequence):
        raise ConfigError(f"network layers must be a list of one-key mappings, got {layers!r}")
    return list(layers)


def build_mlp(layers: Any, in_features: int) -> tuple[nn.Sequential, int]:
    """Build the layers of ``layers`` on an input of ``in_features``; return (module, out_features).

    Raises :class:`ConfigError` naming the entry for an unknown layer type, a non-positive size or a
    malformed entry.
    """
    modules: list[nn.Module] = []
    width = int(in_features)
    for index, spec in enumerate(_layer_list(layers)):
        if not isinstance(spec, Mapping) or len(spec) != 1:
            raise ConfigError(f"layer {index} must be a one-key mapping like {{'fc': 32}}, got {spec!r}")
        ((kind, value),) = spec.items()
        if kind == "fc":
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ConfigError(f"layer {index} 'fc' size must be a positive integer, got {value!r}")
            modules.append(nn.Linear(width, value))
            width = value
        elif kind == "leaky_relu":
            if value is None:
                value = 0.01  # leakyReluLayer's default scale
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"layer {index} 'leaky_relu' slope must be a number, got {value!r}")
            modules.append(nn.LeakyReLU(float(value)))
        elif kind in ("relu", "tanh"):
            if value is not None:
                raise ConfigError(f"layer {index} {kind!r} takes no parameter (use null), got {value!r}")
            modules.append(nn.ReLU() if kind == "relu" else nn.Tanh())
        else:
            raise ConfigError(f"layer {index}: unknown layer type {kind!r}; known: ['fc', *{list(_ACTIVATIONS)}]")
    return nn.Sequential(*modules), width


def init_weights(module: nn.Module, generator: torch.Generator | None) -> None:
    """Glorot-uniform weights and zero biases for every Linear (the toolbox's defaults)."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight, generator=generator)
            nn.init.zeros_(layer.bias)


def _as_vector(values: Any, name: str) -> torch.Tensor:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{name} must be finite (bounded action space), got {array}")
    return torch.as_tensor(array, dtype=torch.float32)


def _register_action_bounds(module: nn.Module, action_low: Any, action_high: Any) -> int:
    """Register ``action_scale``/``action_bias`` on ``module`` so y ∈ [−1, 1] maps onto [low, high]."""
    low = _as_vector(action_low, "action_low")
    high = _as_vector(action_high, "action_high")
    if low.shape != high.shape or torch.any(high <= low):
        raise ConfigError(f"action bounds need low < high elementwise, got low={low}, high={high}")
    module.register_buffer("action_scale", (high - low) / 2.0)
    module.register_buffer("action_bias", (high + low) / 2.0)
    return int(low.numel())


class VectorQNetwork(nn.Module):
    """Q(s, ·) over ``n_actions`` discrete actions: hidden ``layers`` then an output ``fc(n_actions)``."""

    def __init__(self, obs_dim: int, n_actions: int, layers: Any, generator: torch.Generator | None = None) -> None:
        super().__init__()
        if n_actions < 1:
            raise ConfigError(f"n_actions must be >= 1, got {n_actions}")
        self.body, width = build_mlp(layers, obs_dim)
        self.head = nn.Linear(width, n_actions)
        init_weights(self, generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) → (B, n_actions)."""
        return self.head(self.body(obs))


class _SquashedActor(nn.Module):
    """Shared part of both actors: action bounds as buffers, the hidden layers, tanh squashing."""

    action_scale: torch.Tensor
    action_bias: torch.Tensor

    def __init__(self, obs_dim: int, action_low: Any, action_high: Any, layers: Any) -> None:
        super().__init__()
        self.action_dim = _register_action_bounds(self, action_low, action_high)
        self.body, self.width = build_mlp(layers, obs_dim)

    def squash(self, pre_activation: torch.Tensor) -> torch.Tensor:
        """scale · tanh(x) + bias: [−1, 1] onto the env's action bounds."""
        return torch.tanh(pre_activation) * self.action_scale + self.action_bias


class Actor(_SquashedActor):
    """Deterministic actor μ(s) = scale · tanh(fc(hidden(s))) + bias, in the env's action units."""

    def __init__(
        self,
        obs_dim: int,
        action_low: Any,
        action_high: Any,
        layers: Any,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__(obs_dim, action_low, action_high, layers)
        self.head = nn.Linear(self.width, self.action_dim)
        init_weights(self, generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) → (B, action_dim) within [low, high]."""
        return self.squash(self.head(self.body(obs)))


class QCritic(nn.Module):
    """Q(s, a) = fc₁(common(observation_path(s) + action_path(a))), the tutorial's addition layer."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        observation_path: Any,
        action_path: Any,
        common_path: Any,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.observation_path, obs_width = build_mlp(observation_path, obs_dim)
        self.action_path, act_width = build_mlp(action_path, act_dim)
        if obs_width != act_width:
            raise ConfigError(
                "critic observation_path and action_path must end in the same width to be added, "
                f"got {obs_width} and {act_width}"
            )
        self.common_path, width = build_mlp(common_path, obs_width)
        self.head = nn.Linear(width, 1)
        init_weights(self, generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim), (B, act_dim) → (B,)."""
        joined = self.observation_path(obs) + self.action_path(action)
        return self.head(self.common_path(joined)).squeeze(-1)


class GaussianActor(_SquashedActor):
    """Tanh-squashed Gaussian policy for SAC.

    u ~ N(m(s), σ(s)²), y = tanh(u), a = scale · y + bias, with
    log π(y|s) = log N(u; m, σ) − Σ log(1 − tanh²(u)). The log-density is that of the squashed
    action y ∈ (−1, 1)ᴰ, not of a in env units: the constant −Σ log(scale) is left out so that the
    toolbox's default target entropy −D means the same thing whatever the action units.
    log σ is clamped to [``LOG_STD_MIN``, ``LOG_STD_MAX``].
    """

    LOG_STD_MIN = -20.0
    LOG_STD_MAX = 2.0

    def __init__(
        self,
        obs_dim: int,
        action_low: Any,
        action_high: Any,
        layers: Any,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__(obs_dim, action_low, action_high, layers)
        self.mean_head = nn.Linear(self.width, self.action_dim)
        self.log_std_head = nn.Linear(self.width, self.action_dim)
        init_weights(self, generator)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """The greedy action scale · tanh(m(s)) + bias."""
        return self.squash(self.mean_head(self.body(obs)))

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised sample: (action in env units (B, D), log π (B,))."""
        features = self.body(obs)
        mean = self.mean_head(features)
        log_std = self.log_std_head(features).clamp(self.LOG_STD_MIN, self.LOG_STD_MAX)
        std = log_std.exp()
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        u = mean + std * noise
        # log N(u; m, σ) = −½ε² − log σ − ½ log 2π;  log(1 − tanh²u) = 2(log 2 − u − softplus(−2u)).
        gaussian_log_prob = -0.5 * noise.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)
        log_det = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
        log_prob = (gaussian_log_prob - log_det).sum(-1)
        return self.squash(u), log_prob
