"""Classical QUBE controllers: LQR balance and an energy-based swing-up that hands over to it.

Both are voltage controllers on the plant state s = [θ, α, θ̇, α̇] (conventions in
:mod:`rl_hil.plants.qube`: α = 0 upright) returning V; :mod:`rl_hil.control.adapters` runs them on
an env's observations so they and an RL policy are validated the same way.

LQR balance: discrete LQR on the ZOH discretization of the library's linearization at upright,
u = −K [θ, wrap(α), θ̇, α̇].

Swing-up (Åström & Furuta, "Swinging up a pendulum by energy control", Automatica 36, 2000; the
form Quanser's QUBE courseware teaches): the pendulum energy about its pivot,
E = ½ J_p α̇² + m_p g l (cos α − 1) [J], is 0 at rest upright and −2 m_p g l hanging. With the arm
acceleration as input, dE/dt = −c cos α · α̇ · θ̈ (c = m_p L_r l), so the arm acceleration [rad/s²]

    θ̈_des = sat_{a_max}( k_E (E − E_ref) · α̇ cos α ) − k_p θ − k_d θ̇

drives E to E_ref and the weak PD term pulls the arm back towards θ = 0. The desired acceleration
becomes a voltage by inverting the arm's motor equation, V = (J_eq θ̈_des + D θ̇) / g_V with
J_eq = J_r + n²J_m + m_p L_r² + J_a, D the arm's viscous plus back-EMF damping and g_V = n K_t / R_m,
saturated to ±12 V. An arm travel guard overrides it: when the arm moves outwards and would stop
beyond θ_g under an assumed deceleration b, i.e. θ θ̇ > 0 and |θ| + θ̇²/(2b) > θ_g, the voltage is
full reverse, −12 V · sign θ̇. LQR takes over when |α| < ``catch_angle_rad`` and hands back when
|α| > ``release_angle_rad``.

Per-profile tuning (:func:`default_swingup_config`, picked by ``params.name``; found by a grid
search over seeds 0..9 and checked on seeds 0..49 of ``QubeSwingUpEnv``):

| profile    | k_E   | a_max | E_ref/2m_p g l | k_p, k_d | θ_g, b          | catch/release | upright at  | max abs θ |
| ---------- | ----- | ----- | -------------- | -------- | --------------- | ------------- | ----------- | --------- |
| tutorial   | 10000 | 150   | 0.2            | 10, 1    | 125°, 40 rad/s² | 25°/45°       | 1.33–1.39 s | 129°      |
| courseware | 15000 | 300   | 0.4            | 15, 1.5  | 145°, 70 rad/s² | 20°/40°       | 3.00–3.06 s | 136°      |

(k_E in rad/s/J, a_max in rad/s², k_p in 1/s², k_d in 1/s.)

Why they differ: the courseware motor (R_m 8.4 Ω) gives 3.8× the stall acceleration of the
tutorial's (148 vs 39 rad/s² at 12 V) and a 35 rad/s no-load arm speed, so a pumping half-swing at
full voltage would carry the arm well past ±150°; and its pendulum damping D_p = 5e-4 N·m·s/rad is
a damping ratio of 0.18 (tutorial 0.003), so each swing loses much of its energy and the pump must
run at full authority for about three swings with a target well above upright-at-rest. In the
grids tried without the travel guard, no energy-law setting kept the courseware arm inside its
travel; with it the pump runs at saturation and the guard shapes the arm's excursions. For the
tutorial the guard removes the runs in which the arm drifted (the previous unguarded defaults ran
it to 361° and 721° on env seeds 4 and 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rl_hil.config.checks import ConfigError, require_non_negative, require_positive
from rl_hil.control.lqr import dlqr, zoh
from rl_hil.plants.qube import TUTORIAL, QubeParameters, linearize_upright, pendulum_energy, wrap_angle


@dataclass(frozen=True)
class QubeLQRConfig:
    """Weights of the balance LQR on [θ, α, θ̇, α̇] and V."""

    theta_weight: float = 5.0
    alpha_weight: float = 10.0
    theta_dot_weight: float = 0.1
    alpha_dot_weight: float = 0.1
    voltage_weight: float = 1.0
    sample_time_s: float = 0.01

    def __post_init__(self) -> None:
        require_non_negative(self, "theta_weight", "alpha_weight", "theta_dot_weight", "alpha_dot_weight")
        require_positive(self, "voltage_weight", "sample_time_s")


def balance_gain(params: QubeParameters = TUTORIAL, config: QubeLQRConfig = QubeLQRConfig()) -> np.ndarray:
    """LQR gain K (shape (4,)) for u = −K s on the discretized upright linearization."""
    A, B = linearize_upright(params)
    Ad, Bd = zoh(A, B, config.sample_time_s)
    Q = np.diag([config.theta_weight, config.alpha_weight, config.theta_dot_weight, config.alpha_dot_weight])
    K, _ = dlqr(Ad, Bd, Q, np.array([[config.voltage_weight]]))
    return K[0]


class QubeLQR:
    """Balance controller ``voltage(state) -> V``, saturated to ±voltage_limit_v."""

    def __init__(self, params: QubeParameters = TUTORIAL, config: QubeLQRConfig = QubeLQRConfig()):
        self.params = params
        self.gain = balance_gain(params, config)

    def reset(self) -> None:
        """Stateless; present for the controller protocol."""

    def voltage(self, state: np.ndarray) -> float:
        th, al, td, ad = (float(x) for x in state)
        u = -(self.gain[0] * th + self.gain[1] * wrap_angle(al) + self.gain[2] * td + self.gain[3] * ad)
        limit = self.params.voltage_limit_v
        return min(max(u, -limit), limit)


@dataclass(frozen=True)
class SwingUpConfig:
    """Gains of :class:`EnergySwingUp`. Defaults are the tutorial profile's tuning; see
    :func:`default_swingup_config` for the per-profile sets."""

    energy_gain: float = 10000.0
    """k_E, arm acceleration per joule of energy error per rad/s of α̇ cos α [rad/s/J]."""
    acceleration_limit_rad_s2: float = 150.0
    """a_max, saturation of the energy-pumping acceleration [rad/s²]."""
    energy_target_fraction: float = 0.2
    """E_ref as a fraction of 2 m_p g l above upright-at-rest (> 0 makes up for the pendulum
    damping lost on the way up, so the pendulum arrives at the catch region still moving)."""
    arm_kp: float = 10.0
    """k_p, arm centring stiffness [1/s²]."""
    arm_kd: float = 1.0
    """k_d, arm centring damping [1/s]."""
    arm_guard_rad: float = math.radians(125.0)
    """θ_g, arm travel guard: full reverse voltage once the arm's predicted stopping angle
    |θ| + θ̇²/(2 b) passes this [rad] (hardware limit ±150°)."""
    arm_braking_rad_s2: float = 40.0
    """b, the deceleration assumed when predicting where the arm stops [rad/s²]; below the
    stall acceleration g_V V_max / J_eq (39 rad/s² tutorial, 148 courseware) so the guard acts early."""
    catch_angle_rad: float = math.radians(25.0)
    """LQR takes over when |α| drops below this [rad]."""
    release_angle_rad: float = math.radians(45.0)
    """LQR hands back to the swing-up when |α| exceeds this [rad] (hysteresis)."""

    def __post_init__(self) -> None:
        require_non_negative(self, "energy_gain", "arm_kp", "arm_kd")
        require_positive(
            self,
            "acceleration_limit_rad_s2",
            "arm_guard_rad",
            "arm_braking_rad_s2",
            "catch_angle_rad",
            "release_angle_rad",
        )
        if self.release_angle_rad < self.catch_angle_rad:
            raise ConfigError("SwingUpConfig.release_angle_rad must be >= catch_angle_rad")


TUTORIAL_SWINGUP = SwingUpConfig()
"""Tutorial profile (R_m 21.7 Ω, D_p 8e-6): weak motor, nearly undamped pendulum."""

COURSEWARE_SWINGUP = SwingUpConfig(
    energy_gain=15000.0,
    acceleration_limit_rad_s2=300.0,
    energy_target_fraction=0.4,
    arm_kp=15.0,
    arm_kd=1.5,
    arm_guard_rad=math.radians(145.0),
    arm_braking_rad_s2=70.0,
    catch_angle_rad=math.radians(20.0),
    release_angle_rad=math.radians(40.0),
)
"""Courseware profile (R_m 8.4 Ω, D_p 5e-4): strong motor, heavily damped pendulum."""

_SWINGUP_DEFAULTS: dict[str, SwingUpConfig] = {"tutorial": TUTORIAL_SWINGUP, "courseware": COURSEWARE_SWINGUP}


def default_swingup_config(params: QubeParameters) -> SwingUpConfig:
    """The tuned swing-up gains for ``params.name`` (``tutorial`` or ``courseware``).

    Any other name (a custom or ``without_losses()`` parameter set) gets the tutorial tuning.
    """
    return _SWINGUP_DEFAULTS.get(params.name, TUTORIAL_SWINGUP)


class EnergySwingUp:
    """Energy swing-up with arm travel guard and LQR catch; ``voltage(state) -> V``.

    ``config=None`` picks :func:`default_swingup_config` for ``params``. ``balancing`` tells the mode.
    """

    def __init__(
        self,
        params: QubeParameters = TUTORIAL,
        config: SwingUpConfig | None = None,
        lqr: QubeLQR | None = None,
    ):
        self.params = params
        self.config = config if config is not None else default_swingup_config(params)
        self.lqr = lqr if lqr is not None else QubeLQR(params)
        k = params.constants()
        self._inertia = k.m11_base
        self._damping = k.arm_viscous
        self._torque_per_volt = k.torque_per_volt
        self._energy_ref = self.config.energy_target_fraction * params.swing_up_energy_j
        self.balancing = False

    def reset(self) -> None:
        self.balancing = False

    def voltage(self, state: np.ndarray) -> float:
        th, al, td, ad = (float(x) for x in state)
        cfg = self.config
        angle = abs(wrap_angle(al))
        if self.balancing and angle > cfg.release_angle_rad:
            self.balancing = False
        elif not self.balancing and angle < cfg.catch_angle_rad:
            self.balancing = True
        if self.balancing:
            return self.lqr.voltage(state)
        limit = self.params.voltage_limit_v
        if th * td > 0.0 and abs(th) + td * td / (2.0 * cfg.arm_braking_rad_s2) > cfg.arm_guard_rad:
            # Travel guard: the arm would stop beyond θ_g, so brake with full reverse voltage.
            return -limit if td > 0.0 else limit
        energy = pendulum_energy(al, ad, self.params)
        # Smooth form: α̇ cos α instead of its sign, so a pendulum near rest gets a small push that
        # grows with the swing instead of a full-scale one that runs the arm into its limit.
        pump = cfg.energy_gain * (energy - self._energy_ref) * ad * math.cos(al)
        pump = min(max(pump, -cfg.acceleration_limit_rad_s2), cfg.acceleration_limit_rad_s2)
        accel = pump - cfg.arm_kp * th - cfg.arm_kd * td
        v = (self._inertia * accel + self._damping * td) / self._torque_per_volt
        return min(max(v, -limit), limit)


__all__ = [
    "COURSEWARE_SWINGUP",
    "TUTORIAL_SWINGUP",
    "EnergySwingUp",
    "QubeLQR",
    "QubeLQRConfig",
    "SwingUpConfig",
    "balance_gain",
    "default_swingup_config",
]
