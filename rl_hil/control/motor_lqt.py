"""Linear-quadratic tracking (LQT) of the DC motor speed: the yardstick for the motor RL agents.

Servo LQR with integral action and reference feedforward, on the ZOH model at Ts:

    x = [ω, i],  z_{k+1} = z_k + Ts (r_k − ω_k)              (integral of the speed error)
    u_k = u_ss(r) − K_x (x̂_k − x_ss(r)) + K_z z_k            (K from dlqr on [x̃; z])

where (x_ss, u_ss) is the model's steady state at speed r, so an exact model needs no integral
action and the integrator only removes what the model gets wrong: a step reference settles with
zero steady-state error. The current is not measured (the rig measures speed only), so x̂ comes
from a steady-state Kalman filter driven by the measured speed and the voltage actually commanded.
The voltage saturates to the motor band; integration stops while saturation pushes the error the
same way (anti-windup).

Cost weights default to the env reward's (Q_e on the speed error, R_u on the voltage deviation)
plus ``integral_weight`` on z, so LQT and RL are measured on the same quadratic cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_hil.config.checks import require_non_negative, require_positive
from rl_hil.control.lqr import dlqr, kalman_gain
from rl_hil.plants.dc_motor import DCMotorParameters, continuous_model, discretize


@dataclass(frozen=True)
class MotorLQTConfig:
    error_weight: float = 1.0
    """Q_e on (ω − r)², per (rad/s)²."""
    integral_weight: float = 10.0
    """Q_z on z², per (rad)²."""
    voltage_weight: float = 1e-3
    """R_u on the voltage deviation from feedforward, per V²."""
    process_noise_current: float = 1e-4
    """Kalman filter process-noise variance on the current, A²."""
    measurement_noise_speed: float = 1e-6
    """Kalman filter measurement-noise variance of the speed, (rad/s)²."""

    def __post_init__(self) -> None:
        require_non_negative(self, "error_weight", "integral_weight")
        require_positive(self, "voltage_weight", "process_noise_current", "measurement_noise_speed")


class MotorLQT:
    """Voltage controller ``voltage(speed, reference) -> V``; call ``reset()`` before each run."""

    def __init__(
        self,
        motor: DCMotorParameters = DCMotorParameters(),
        sample_time_s: float = 0.01,
        config: MotorLQTConfig = MotorLQTConfig(),
    ):
        self.motor = motor
        self.config = config
        self.sample_time_s = sample_time_s
        model = discretize(continuous_model(motor), sample_time_s)
        A, B, C = model.A, model.B, model.C
        self.A, self.B, self.C = A, B, C
        # Augmented error dynamics [x̃; z]: z⁺ = z − Ts C x̃ (r constant).
        Aa = np.block([[A, np.zeros((2, 1))], [-sample_time_s * C, np.ones((1, 1))]])
        Ba = np.vstack([B, np.zeros((1, 1))])
        Qa = np.diag([config.error_weight, 0.0, config.integral_weight])
        K, _ = dlqr(Aa, Ba, Qa, np.array([[config.voltage_weight]]))
        self.state_gain = K[0, :2]
        self.integral_gain = -K[0, 2]
        # Steady state per unit speed: x_ss = [1, b/K], u_ss = 1 / dc_gain.
        self.steady_state_per_speed = np.array([1.0, motor.steady_state_current_a(1.0)])
        self.voltage_per_speed = 1.0 / motor.dc_gain
        W = np.diag([1e-12, config.process_noise_current])
        self.filter_gain = kalman_gain(A, C, W, np.array([[config.measurement_noise_speed]]))[:, 0]
        self.reset()

    def reset(self, speed: float = 0.0) -> None:
        self._x_prior = self.steady_state_per_speed * speed
        self._integral = 0.0

    def voltage(self, speed: float, reference: float) -> float:
        m = self.motor
        ts = self.sample_time_s
        innovation = speed - float(self.C[0] @ self._x_prior)
        x_hat = self._x_prior + self.filter_gain * innovation
        error = reference - speed
        x_ss = self.steady_state_per_speed * reference
        u = (
            self.voltage_per_speed * reference
            - float(self.state_gain @ (x_hat - x_ss))
            + self.integral_gain * self._integral
        )
        u_sat = min(max(u, m.voltage_min_v), m.voltage_max_v)
        saturated_same_way = (u > m.voltage_max_v and error > 0) or (u < m.voltage_min_v and error < 0)
        if not saturated_same_way:
            self._integral += ts * error
        self._x_prior = self.A @ x_hat + self.B[:, 0] * u_sat
        return u_sat
