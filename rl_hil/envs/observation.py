"""What an env's observation is, declared once per env and read by everything that rebuilds it.

Each env module declares one :class:`ObservationSpec` (``rl_hil.envs.qube.QUBE_OBSERVATION``,
``rl_hil.envs.motor.TRACKING_OBSERVATION`` and ``DQN_OBSERVATION``) and its env class carries it as
``observation_spec``; :func:`rl_hil.envs.observation_spec` finds it by env id. Its readers:

- the export (:func:`rl_hil.training.deploy.export_checkpoint`) writes the layout, the function that
  builds the observation and the action-to-volts map into the policy file;
- the policy runtime (:class:`rl_hil.runtime.policy_runtime.PolicyRuntime`) checks a file against it,
  rebuilds the env config and scales from the file, and maps the actor's output to volts with it;
- the dataset summary (:func:`rl_hil.data.summary.summarize`) takes its scales from it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil.envs.normalization import MinMax

JOINT_STATE = ("theta_rad", "alpha_rad", "theta_dot_rad_s", "alpha_dot_rad_s")
"""The signals a QUBE loop sample carries, in this order: arm angle θ, pendulum angle α (rad), and
their rates (rad/s), conventions of :mod:`rl_hil.plants.qube`. An observation built from these alone
can be rebuilt by the policy node; one that also needs a reference signal cannot."""


@dataclass(frozen=True)
class ObservationSpec:
    """One env's observation: its layout, how it is built from a sample, and how an action becomes volts."""

    names: tuple[str, ...]
    """One name per observation entry, in order (exported with a policy as ``observation_names``)."""
    units: tuple[str, ...]
    """The unit of each entry as the actor sees it ("1" for normalized or dimensionless entries)."""
    inputs: tuple[str, ...]
    """The physical signals :attr:`build` takes, in its argument order (units in the names)."""
    build: Callable[..., Any]
    """The pure function that builds the observation: ``build(*inputs, scales)``, or ``build(*inputs)``
    when the env has no scales (:attr:`scales_of` is None)."""
    default_config: Callable[[], Any]
    """The env's default config (its config dataclass holds the scales and the plant)."""
    scales_of: Callable[[Any], Any] | None
    """config → the normalization scales :attr:`build` takes last (None: the observation is raw)."""
    action_map_of: Callable[[Any], MinMax] | None
    """config → the min–max map of the action [−1, 1] onto volts (None: a discrete action set)."""
    action_to_voltage: str
    """The action → volts map in words (exported with a policy as ``action_to_voltage``)."""

    def __post_init__(self) -> None:
        if len(self.units) != len(self.names):
            raise ConfigError(f"ObservationSpec: {len(self.names)} names but {len(self.units)} units")

    @property
    def function_path(self) -> str:
        """``"module:function"`` of :attr:`build`, as exported with a policy (``observation_function``)."""
        return f"{self.build.__module__}:{self.build.__qualname__}"

    @property
    def from_joint_state(self) -> bool:
        """Whether the observation is built from a loop sample alone (:data:`JOINT_STATE`)."""
        return self.inputs == JOINT_STATE

    def config(self, values: Mapping[str, Any] | Any) -> Any:
        """The env config of ``values`` (a config or a mapping of its fields, defaults filled in);
        ``ConfigError`` if it is not one."""
        base = self.default_config()
        return from_mapping(type(base), dict(values) if isinstance(values, Mapping) else values, base)

    def scales(self, config: Any) -> Any:
        """The normalization scales of ``config`` (None for a raw observation)."""
        return None if self.scales_of is None else self.scales_of(config)

    def action_map(self, config: Any) -> MinMax:
        """The action → volts map of ``config``; ``ValueError`` for a discrete action set."""
        if self.action_map_of is None:
            raise ValueError(f"the action is not a min–max map onto volts: {self.action_to_voltage}")
        return self.action_map_of(config)


__all__ = ["JOINT_STATE", "ObservationSpec"]
