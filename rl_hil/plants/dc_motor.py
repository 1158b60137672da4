"""DC motor speed plant: armature circuit plus rotor, the tutorial's DQN/DDPG speed-loop example.

Source: the tutorial in ``shared/tutorial`` ("Modelling of the simulated environment: DC Motor"),
which follows the classic CTMS "DC Motor Speed: System Modeling" page (University of Michigan):

    J dω/dt = K i − b ω                 (Newton, torque ∝ current, viscous friction)
    L di/dt = V − R i − K ω             (Kirchhoff, back-EMF ∝ speed, Kt = Ke = K)

| state / input | symbol | unit  | sign                                   |
| ------------- | ------ | ----- | -------------------------------------- |
| x[0]          | ω      | rad/s | positive counter-clockwise (the motor only runs this way in the tutorial) |
| x[1]          | i      | A     | positive when it produces positive torque |
| u             | V      | V     | armature voltage; the tutorial saturates it to [0, 12] V |
| y = C x       | ω      | rad/s | the sensor measures speed only         |

Steady state: ω_ss / V = K / (b R + K²) = 0.0999 rad/s per volt, so 12 V settles at 1.199 rad/s.

The continuous model (:func:`continuous_model`) is for checking; training steps the zero-order-hold
discretization (:func:`discretize`), which is exact at the sample instants for a piecewise-constant
voltage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from rl_hil.config.checks import ConfigError, require_finite, require_non_negative, require_positive
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V


@dataclass(frozen=True)
class DCMotorParameters:
    """Physical parameters; defaults are the tutorial's (shared/DESIGN.md)."""

    rotor_inertia_kgm2: float = 0.01
    """J, rotor moment of inertia [kg·m²]."""
    viscous_friction_nms: float = 0.1
    """b, viscous friction coefficient [N·m·s/rad]."""
    motor_constant: float = 0.01
    """K = Kt = Ke, torque constant [N·m/A] equal to back-EMF constant [V·s/rad]."""
    armature_resistance_ohm: float = 1.0
    """R [Ω]."""
    armature_inductance_h: float = 0.5
    """L [H]."""
    voltage_min_v: float = 0.0
    """Lower saturation of the armature voltage [V]; 0 because the tutorial's motor only turns one way."""
    voltage_max_v: float = VOLTAGE_LIMIT_V
    """Upper saturation of the armature voltage [V]."""

    def __post_init__(self) -> None:
        require_positive(
            self,
            "rotor_inertia_kgm2",
            "motor_constant",
            "armature_resistance_ohm",
            "armature_inductance_h",
        )
        require_non_negative(self, "viscous_friction_nms")
        require_finite(self, "voltage_min_v")
        require_positive(self, "voltage_max_v")
        if not self.voltage_min_v < self.voltage_max_v:
            raise ConfigError(
                "DCMotorParameters.voltage_min_v must be < voltage_max_v, got "
                f"{self.voltage_min_v} >= {self.voltage_max_v}"
            )

    @property
    def dc_gain(self) -> float:
        """Steady-state speed per volt, K / (b R + K²) [rad/s/V]."""
        k = self.motor_constant
        return k / (self.viscous_friction_nms * self.armature_resistance_ohm + k * k)

    def steady_state_current_a(self, speed_rad_s: float) -> float:
        """Current that holds ``speed_rad_s`` against friction at steady state, b ω / K [A]."""
        return self.viscous_friction_nms * speed_rad_s / self.motor_constant

    @property
    def max_speed_rad_s(self) -> float:
        """Steady-state speed at the upper voltage limit [rad/s]."""
        return self.dc_gain * self.voltage_max_v


@dataclass(frozen=True)
class LinearModel:
    """State-space matrices (A, B, C, D); ``sample_time_s`` is None for continuous time."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_time_s: float | None = None

    def dc_gain(self) -> float:
        """Output per unit constant input at steady state."""
        n = self.A.shape[0]
        if self.sample_time_s is None:
            gain = self.C @ np.linalg.solve(-self.A, self.B) + self.D
        else:
            gain = self.C @ np.linalg.solve(np.eye(n) - self.A, self.B) + self.D
        return float(gain[0, 0])


def continuous_model(params: DCMotorParameters = DCMotorParameters()) -> LinearModel:
    """dx/dt = A x + B V, y = C x with x = [ω, i]."""
    J = params.rotor_inertia_kgm2
    b = params.viscous_friction_nms
    K = params.motor_constant
    R = params.armature_resistance_ohm
    L = params.armature_inductance_h
    A = np.array([[-b / J, K / J], [-K / L, -R / L]])
    B = np.array([[0.0], [1.0 / L]])
    C = np.array([[1.0, 0.0]])
    D = np.zeros((1, 1))
    return LinearModel(A, B, C, D)


def discretize(model: LinearModel, sample_time_s: float) -> LinearModel:
    """Zero-order-hold discretization (scipy.signal.cont2discrete) of a continuous model."""
    if model.sample_time_s is not None:
        raise ValueError("model is already discrete")
    if not sample_time_s > 0:
        raise ValueError(f"sample_time_s must be > 0, got {sample_time_s!r}")
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((model.A, model.B, model.C, model.D), sample_time_s, "zoh")
    return LinearModel(Ad, Bd, Cd, Dd, sample_time_s)


class DCMotorPlant:
    """Discrete-time motor stepped at the sample time; state kept as Python floats for speed.

    ``step(voltage)`` saturates the voltage to the parameter band, holds it over one sample and
    returns the new speed ω [rad/s].
    """

    def __init__(self, params: DCMotorParameters = DCMotorParameters(), sample_time_s: float = 0.01):
        self.params = params
        self.model = discretize(continuous_model(params), sample_time_s)
        (self._a11, self._a12), (self._a21, self._a22) = self.model.A.tolist()
        self._b1, self._b2 = self.model.B[:, 0].tolist()
        self.speed_rad_s = 0.0
        self.current_a = 0.0

    @property
    def sample_time_s(self) -> float:
        return float(self.model.sample_time_s)  # type: ignore[arg-type]

    def reset(self, speed_rad_s: float = 0.0, current_a: float | None = None) -> None:
        """Set the state; current defaults to its steady-state value at that speed (a settled motor)."""
        p = self.params
        self.speed_rad_s = float(speed_rad_s)
        if current_a is None:
            current_a = p.steady_state_current_a(speed_rad_s)
        self.current_a = float(current_a)

    def saturate(self, voltage: float) -> float:
        return min(max(voltage, self.params.voltage_min_v), self.params.voltage_max_v)

    def step(self, voltage: float) -> float:
        v = self.saturate(voltage)
        w, i = self.speed_rad_s, self.current_a
        self.speed_rad_s = self._a11 * w + self._a12 * i + self._b1 * v
        self.current_a = self._a21 * w + self._a22 * i + self._b2 * v
        return self.speed_rad_s

    @property
    def state(self) -> np.ndarray:
        return np.array([self.speed_rad_s, self.current_a])
