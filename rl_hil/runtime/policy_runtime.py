"""An exported actor as the policy node runs it: loaded, checked against the loop, fed observations
built by the very function training used, and its action mapped to volts as the env maps it.

Pure numpy (no torch, no ROS). :meth:`PolicyRuntime.load` refuses, with ``ValueError`` (or
:class:`~rl_hil.config.checks.ConfigError`, a subclass) naming the problem, a file that:

- is not a valid policy file (:func:`rl_hil.agents.export.load_policy` says why);
- was trained for an env this runtime cannot drive: only ``rl_hil/QubeSwingUp-v0``, the env whose
  :class:`~rl_hil.envs.observation.ObservationSpec` is built from the joint state alone (the DC-motor
  envs need a reference signal the loop does not carry; their files are refused);
- has a sample time other than ``1 / control_rate_hz`` (relative tolerance 1e-6): the policy's
  dynamics are those of its training period;
- has ``observation_names`` other than the env's ObservationSpec's, or names an observation
  function outside ``rl_hil`` or one that does not produce that layout — the function is imported
  from the ``module:function`` string in the file, so the node runs the training code, never a copy;
- has an actor whose action space is not the env's ([−1, 1], one output).

Action to volts (``rl_hil.envs.qube.QubeSwingUpEnv.step``): a ↦ V = MinMax(±voltage_limit_v)(a), the
plant profile's limit (12 V). :meth:`act` returns that voltage *before* the env's saturation, so a
cutoff can see an actor asking beyond the band; saturating it to ±voltage_limit_v gives exactly the
voltage the env applies (for |a| ≤ 1 the two are the same number).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.agents.export import ACTOR_KINDS, NumpyPolicy, load_policy
from rl_hil.config.checks import ConfigError
from rl_hil.envs import ENV_IDS, observation_spec
from rl_hil.envs.observation import ObservationSpec

SAMPLE_TIME_RTOL = 1e-6
"""Relative tolerance between the policy's sample time and 1 / control_rate_hz."""


JOINTS = 2
"""Joints the QUBE loop publishes: the arm (θ), then the pendulum (α)."""


SUPPORTED_ENV_IDS = tuple(env_id for env_id in ENV_IDS if observation_spec(env_id).from_joint_state)
"""The envs whose observation a loop sample alone gives (their ObservationSpec's inputs are the joint state)."""


def resolve_function(spec: str) -> Callable[..., Any]:
    """The function named by ``"package.module:function"``; only modules inside ``rl_hil`` are imported."""
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"observation_function must be 'module:function', got {spec!r}")
    module_name, attribute = spec.split(":")
    if module_name != "rl_hil" and not module_name.startswith("rl_hil."):
        raise ValueError(f"observation_function {spec!r} is outside rl_hil; refusing to import it")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"observation_function {spec!r}: cannot import {module_name} ({error})") from None
    function = getattr(module, attribute, None)
    if not callable(function):
        raise ValueError(f"observation_function {spec!r}: {module_name} has no function {attribute!r}")
    return function


class PolicyRuntime:
    """One loaded, checked policy for the QUBE loop; build with :meth:`load`.

    ``act(θ, α, θ̇, α̇)`` (rad, rad/s, conventions of :mod:`rl_hil.plants.qube`) → (raw actor output
    a, requested voltage V). ``joint_names`` is the plant's joint order: first the arm (θ), then the
    pendulum (α).
    """

    def __init__(
        self,
        path: Path,
        policy: NumpyPolicy,
        spec: ObservationSpec,
        env_config: Any,
        observe: Callable[..., np.ndarray],
        joint_names: tuple[str, ...],
    ) -> None:
        self.path = path
        self.policy = policy
        self.env_config = env_config
        self.env_id = policy.env_id
        self.sample_time_s = policy.sample_time_s
        self.observation_names = tuple(policy.observation_names)
        self.joint_names = joint_names
        params = env_config.parameters
        self.voltage_limit_v: float = float(params.voltage_limit_v)
        """The plant profile's amplifier limit the env saturates to [V]."""
        self.arm_limit_rad: float = float(params.arm_limit_rad)
        """The plant profile's arm travel [rad]."""
        self._action_map = spec.action_map(env_config)
        self._observe = observe
        self._observe_arg = spec.scales(env_config)

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        control_rate_hz: float,
        joint_names: Sequence[str] = ("arm_joint", "pendulum_joint"),
    ) -> PolicyRuntime:
        """Load and check the policy file at ``path`` for a loop at ``control_rate_hz`` [Hz]."""
        path = Path(path)
        _check_control_rate(control_rate_hz)
        policy = _read_policy(path)
        spec = _observation_spec(path, policy)
        _check_sample_time(path, policy, control_rate_hz)
        names = _checked_joint_names(joint_names)
        _check_actor(path, policy)
        if tuple(policy.observation_names) != spec.names:
            raise ValueError(
                f"{path}: observation layout {policy.observation_names} differs from {policy.env_id}'s {list(spec.names)}"
            )
        env_config = _env_config(path, policy, spec)
        observe = _observation_function(path, policy, spec, spec.scales(env_config))
        return cls(path, policy, spec, env_config, observe, names)

    def observation(self, theta: float, alpha: float, theta_dot: float, alpha_dot: float) -> np.ndarray:
        """The observation training built for this state (the file's observation function and scales)."""
        return self._observe(theta, alpha, theta_dot, alpha_dot, self._observe_arg)

    def act(self, theta: float, alpha: float, theta_dot: float, alpha_dot: float) -> tuple[float, float]:
        """(raw actor output a, requested voltage V = MinMax(±voltage_limit_v)(a) [V]) for a finite state.

        Raises ``ValueError`` on a non-finite state (check it first: the safety monitor does).
        """
        action = float(self.policy(self.observation(theta, alpha, theta_dot, alpha_dot))[0])
        return action, float(self._action_map.denormalize(action))

    def action_from_voltage(self, volts: Any) -> Any:
        """The env action in [−1, 1] that applies ``volts`` [V] (saturated to ±voltage_limit_v first):
        the inverse of :meth:`act`'s map, as a logged command is stored for learning (arrays too)."""
        limit = self.voltage_limit_v
        return np.clip(self._action_map.normalize(np.clip(volts, -limit, limit)), -1.0, 1.0)

    def env_voltage(self, requested_v: float) -> float:
        """The voltage the env applies for a requested one: saturated to ±voltage_limit_v [V]."""
        limit = self.voltage_limit_v
        return min(max(float(requested_v), -limit), limit)

    def describe(self) -> str:
        """One line for logs and diagnostics."""
        meta = self.policy.metadata
        return (
            f"{self.path} ({self.policy.kind}, {self.env_id}, {1.0 / self.sample_time_s:g} Hz, "
            f"trained {meta.get('trained_steps', '?')} steps, ±{self.voltage_limit_v:g} V)"
        )


# -- the checks of :meth:`PolicyRuntime.load`, in its order -------------------------------------------


def _check_control_rate(control_rate_hz: Any) -> None:
    if isinstance(control_rate_hz, bool) or not isinstance(control_rate_hz, (int, float)):
        raise ConfigError(f"control_rate_hz must be a number, got {control_rate_hz!r}")
    if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
        raise ConfigError(f"control_rate_hz must be a finite number > 0, got {control_rate_hz!r}")


def _read_policy(path: Path) -> NumpyPolicy:
    if not path.is_file():
        raise ValueError(f"policy file {path} does not exist or is not a file")
    try:
        return load_policy(path)
    except OSError as error:
        raise ValueError(f"policy file {path} cannot be read: {error}") from None


def _observation_spec(path: Path, policy: NumpyPolicy) -> ObservationSpec:
    """The observation of the env the policy trained on, if the loop can rebuild it."""
    if policy.env_id not in SUPPORTED_ENV_IDS:
        raise ValueError(
            f"{path}: trained on {policy.env_id!r}; the policy runtime drives only {list(SUPPORTED_ENV_IDS)} "
            "(the DC-motor envs need a speed reference the loop does not carry)"
        )
    return observation_spec(policy.env_id)


def _check_sample_time(path: Path, policy: NumpyPolicy, control_rate_hz: float) -> None:
    period = 1.0 / float(control_rate_hz)
    if not math.isclose(policy.sample_time_s, period, rel_tol=SAMPLE_TIME_RTOL, abs_tol=0.0):
        raise ValueError(
            f"{path}: policy sample time {policy.sample_time_s} s does not match control_rate_hz "
            f"{control_rate_hz} (period {period} s); the policy was trained at "
            f"{1.0 / policy.sample_time_s:g} Hz"
        )


def _checked_joint_names(joint_names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(joint_names)
    if len(names) != JOINTS or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise ConfigError(
            f"joint_names must be {JOINTS} distinct non-empty names (arm, pendulum), got {list(joint_names)!r}"
        )
    return names


def _check_actor(path: Path, policy: NumpyPolicy) -> None:
    """An actor with one output whose action space is [−1, 1]."""
    if policy.kind not in ACTOR_KINDS or policy.output_dim != 1:
        raise ValueError(
            f"{path}: a {policy.kind} policy with {policy.output_dim} outputs; "
            f"{policy.env_id} needs an actor with one output"
        )
    low, high = policy.metadata.get("action_low"), policy.metadata.get("action_high")
    if low != [-1.0] or high != [1.0]:
        raise ValueError(f"{path}: action bounds {low}..{high}; {policy.env_id}'s action space is [-1, 1]")


def _env_config(path: Path, policy: NumpyPolicy, spec: ObservationSpec) -> Any:
    """The env config the policy trained with (its observation scales, plant), from the file."""
    resolved = policy.metadata.get("env_config_resolved")
    if not isinstance(resolved, Mapping):
        raise ValueError(f"{path}: no env_config_resolved (the observation scales) in the policy file")
    try:
        env_config = spec.config(resolved)  # a plant mapping becomes QubeParameters there
    except ConfigError as error:
        raise ValueError(f"{path}: env_config_resolved is not a valid {policy.env_id} config: {error}") from None
    if not math.isclose(env_config.sample_time_s, policy.sample_time_s, rel_tol=SAMPLE_TIME_RTOL):
        raise ValueError(
            f"{path}: env_config_resolved.sample_time_s {env_config.sample_time_s} differs from the file's "
            f"sample_time_s {policy.sample_time_s}"
        )
    return env_config


def _observation_function(path: Path, policy: NumpyPolicy, spec: ObservationSpec, scales: Any) -> Callable[..., Any]:
    """The file's observation function, imported, and checked to build the layout from a joint state."""
    name = policy.metadata.get("observation_function")
    if name is None:
        raise ValueError(f"{path}: no observation_function named in the policy file")
    observe = resolve_function(name)
    try:
        probe = np.asarray(observe(0.1, math.pi - 0.2, 0.3, -0.4, scales))
    except Exception as error:  # noqa: BLE001 - any failure means the function does not fit this state
        raise ValueError(f"{path}: observation_function {name} fails on a (θ, α, θ̇, α̇) state: {error}") from None
    if probe.shape != (len(spec.names),) or not np.all(np.isfinite(probe)):
        raise ValueError(
            f"{path}: observation_function {name} produces shape {probe.shape}, the layout "
            f"{list(spec.names)} needs ({len(spec.names)},)"
        )
    return observe


__all__ = ["SAMPLE_TIME_RTOL", "SUPPORTED_ENV_IDS", "PolicyRuntime", "resolve_function"]
