"""Networks as options: a layer list, and the tutorial's two-path Q(s, a) critic.

A network option holds the hidden layers only; the network builder (:mod:`rl_hil.agents.networks`)
adds the output layer the task fixes. These fields have no toolbox option (MATLAB builds networks
as layer arrays or a ``layerGraph``); their defaults are the tutorial's networks (DQN: 32-32-32
leaky ReLU 0.01; DDPG/TD3/SAC: the motor example's 32-wide actor and 16-wide critic, leaky ReLU
0.5). They are rl_hil fields (toolbox name "—" in the table of docs/toolbox_options.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from rl_hil.agents.option_fields import option, qualified
from rl_hil.config.checks import ConfigError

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


def layers_summary(layers: Sequence[Mapping[str, Any]]) -> str:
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

    list_shorthand: ClassVar[str] = "layers"

    layers: tuple[dict[str, Any], ...] = option(
        (_fc(32), _leaky(0.01), _fc(32), _leaky(0.01), _fc(32), _leaky(0.01)),
        toolbox=None,
        doc="rl_hil: hidden layers in order, e.g. [{fc: 32}, {leaky_relu: 0.01}, {relu: null}, {tanh: null}]",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "layers", normalize_layers(qualified(self, "layers"), self.layers))


def tutorial_dqn_critic() -> NetworkOptions:
    """Tutorial §4: obs(2) → fc32 → leaky 0.01 → fc32 → leaky → fc32 → leaky → (fc n_actions)."""
    return NetworkOptions()


def tutorial_motor_actor() -> NetworkOptions:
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

    observation_path: tuple[dict[str, Any], ...] = option(
        (_fc(16), _leaky(0.5), _fc(16)), toolbox=None, doc="rl_hil: layers applied to the observation; ends in fc"
    )
    action_path: tuple[dict[str, Any], ...] = option(
        (_fc(16),), toolbox=None, doc="rl_hil: layers applied to the action; ends in fc of the same width"
    )
    common_path: tuple[dict[str, Any], ...] = option(
        (_leaky(0.5), _fc(16), _leaky(0.5)),
        toolbox=None,
        doc="rl_hil: layers after the sum; the output fc(1) is added by the builder",
    )

    def __post_init__(self) -> None:
        for name in ("observation_path", "action_path", "common_path"):
            object.__setattr__(self, name, normalize_layers(qualified(self, name), getattr(self, name)))
        widths = {}
        for name in ("observation_path", "action_path"):
            path = getattr(self, name)
            if not path or "fc" not in path[-1]:
                raise ConfigError(f"{qualified(self, name)} must end in an fc layer (the paths join by addition)")
            widths[name] = path[-1]["fc"]
        if widths["observation_path"] != widths["action_path"]:
            raise ConfigError(
                f"{type(self).__name__}: observation_path ends in fc {widths['observation_path']} but action_path "
                f"in fc {widths['action_path']}; the paths are added, so their widths must be equal"
            )


__all__ = [
    "LAYER_TYPES",
    "LEAKY_RELU_DEFAULT_SLOPE",
    "CriticNetworkOptions",
    "NetworkOptions",
    "layers_summary",
    "normalize_layers",
    "tutorial_dqn_critic",
    "tutorial_motor_actor",
]
