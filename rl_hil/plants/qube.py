"""Quanser QUBE-Servo 2 rotary (Furuta) pendulum driven by its DC motor.

Conventions (stated once, used everywhere in rl_hil)
----------------------------------------------------
| state | name            | unit  | zero and sign                                                   |
| ----- | --------------- | ----- | --------------------------------------------------------------- |
| s[0]  | θ  arm angle    | rad   | 0 at the encoder home; positive counter-clockwise seen from above |
| s[1]  | α  pendulum     | rad   | 0 **upright**; positive when the pendulum tip leans the way the arm tip moves for θ̇ > 0; ±π hanging down |
| s[2]  | θ̇               | rad/s | d/dt θ                                                          |
| s[3]  | α̇               | rad/s | d/dt α                                                          |
| u     | V motor voltage | V     | positive V drives θ positive; saturated to ±``voltage_limit_v`` |

(Quanser's courseware measures α from hanging down; rl_hil measures it from upright, as the
tutorial's model does after its change of reference, so that balancing is regulation to zero.)

Model (derived by Lagrange; checked against Cazzolato & Prime, "On the Dynamics of the Furuta
Pendulum", J. Control Sci. Eng. 2011, eqs. 33–34, and the Quanser QUBE-Servo 2 rotary pendulum
workbook's nonlinear equations, which are the special case of a slender pendulum)

The arm (inertia J_r about the motor axis, plus n² J_m of the rotor) carries the pendulum pivot at
radius L_r. The pendulum is a solid cylinder of mass m_p, length L_p and radius r_p whose centre of
mass sits l = L_p/2 from the pivot; J_p = m_p(r_p²/4 + L_p²/12) + m_p l² is its inertia about the
pivot and J_a = m_p r_p²/2 its inertia about its own long axis. With Δ = J_p − J_a:

    M(α) [θ̈, α̈]ᵀ = f                      M = [[m11(α), c cos α], [c cos α, J_p]]
    m11(α) = J_r + n² J_m + m_p L_r² + J_a + Δ sin²α,   c = m_p L_r l
    f₁ = τ − 2 Δ sin α cos α θ̇ α̇ + c sin α α̇²
    f₂ = Δ sin α cos α θ̇² + m_p g l sin α − D_p α̇
    τ  = n K_t (V − n K_b θ̇) / R_m − (D_r + n² μ_m) θ̇

Mechanical energy E = ½ q̇ᵀ M q̇ + m_p g l cos α (zero potential at the pivot height) is conserved
when V, K_b and all damping are zero; :func:`mechanical_energy` computes it.

The armature inductance is left out: its time constant L_m/R_m = 0.23 ms (tutorial set) is far
below the 10 ms control period and would make a 1 ms RK4 sub-step unstable (|λh| = 4.4 > 2.8), so
the current is taken at its quasi-static value i = (V − n K_b θ̇)/R_m, as Quanser's model does.
The tutorial's second constants K_b_2 and D_r_2 have no stated role and are not used.

Integration: classic fixed-step RK4 with the voltage held over the control period (zero-order
hold), ``substeps`` steps per period (default 10 × 1 ms under Ts = 10 ms).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from rl_hil.config.checks import (
    ConfigError,
    from_mapping,
    require_int,
    require_non_negative,
    require_positive,
)
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V

ARM_TRAVEL_DEG = 150.0
"""The QUBE-Servo 2's arm travel, |θ| ≤ this [deg]: its hardware limit, and the default of every arm
limit derived from it (the plant's, the reward's, the safety cutoff's, a run's success)."""


@dataclass(frozen=True)
class QubeParameters:
    """QUBE-Servo 2 physical parameters. Defaults: the tutorial's identified set (``"tutorial"``).

    Tutorial symbols in brackets.
    """

    name: str = "tutorial"
    motor_resistance_ohm: float = 21.7
    """[R_m] armature resistance, Ω."""
    motor_damping_nms: float = 3.08e-6
    """[mu_m] viscous damping of the motor shaft, N·m·s/rad."""
    torque_constant_nm_per_a: float = 0.042
    """[K_t] N·m/A."""
    back_emf_constant_vs_per_rad: float = 0.0392
    """[K_b] V·s/rad."""
    motor_inertia_kgm2: float = 4e-6
    """[J_m] rotor inertia, kg·m²."""
    motor_inductance_h: float = 4.98e-3
    """[L_m] H. Recorded for completeness; the 4-state model neglects it (see module docstring)."""
    arm_rod_radius_m: float = 0.003
    """[rod_rad] m."""
    pendulum_radius_m: float = 0.0045
    """[p_rad] m."""
    pendulum_length_m: float = 0.126
    """[L_p] m."""
    arm_length_m: float = 0.103
    """[L_r] pivot-to-pivot arm length, m."""
    pendulum_mass_kg: float = 0.024
    """[m_p] kg."""
    arm_mass_kg: float = 0.095
    """[m_r] kg."""
    arm_damping_nms: float = 0.001
    """[D_r] viscous damping on the arm, N·m·s/rad."""
    pendulum_damping_nms: float = 8e-6
    """[D_p] viscous damping on the pendulum, N·m·s/rad."""
    gear_ratio: float = 1.0
    """[n] motor-to-arm gear ratio."""
    gravity_m_s2: float = 9.81
    """[g] m/s²."""
    voltage_limit_v: float = VOLTAGE_LIMIT_V
    """Amplifier saturation: |V| ≤ this, V."""
    arm_limit_rad: float = math.radians(ARM_TRAVEL_DEG)
    """Hardware arm travel limit |θ| ≤ this, rad (±150°)."""
    encoder_counts_per_rev: int = 2048
    """Both encoders' resolution, counts per revolution."""

    def __post_init__(self) -> None:
        require_positive(
            self,
            "motor_resistance_ohm",
            "torque_constant_nm_per_a",
            "pendulum_radius_m",
            "arm_rod_radius_m",
            "pendulum_length_m",
            "arm_length_m",
            "pendulum_mass_kg",
            "arm_mass_kg",
            "gear_ratio",
            "gravity_m_s2",
            "voltage_limit_v",
            "arm_limit_rad",
        )
        require_non_negative(
            self,
            "motor_damping_nms",
            "back_emf_constant_vs_per_rad",
            "motor_inertia_kgm2",
            "motor_inductance_h",
            "arm_damping_nms",
            "pendulum_damping_nms",
        )
        require_int(self, "encoder_counts_per_rev", minimum=1)
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"QubeParameters.name must be a non-empty string, got {self.name!r}")

    # Inertias exactly as the tutorial computes them.
    @property
    def pendulum_inertia_pivot_kgm2(self) -> float:
        """J_p = m_p (p_rad²/4 + L_p²/12) + m_p (L_p/2)², about the pendulum pivot."""
        return _rod_inertia_about_end(self.pendulum_mass_kg, self.pendulum_radius_m, self.pendulum_length_m)

    @property
    def arm_inertia_axis_kgm2(self) -> float:
        """J_r = m_r (rod_rad²/4 + L_r²/12) + m_r (L_r/2)², about the motor axis."""
        return _rod_inertia_about_end(self.arm_mass_kg, self.arm_rod_radius_m, self.arm_length_m)

    @property
    def pendulum_axial_inertia_kgm2(self) -> float:
        """J_a = m_p p_rad²/2, about the pendulum's own long axis."""
        return self.pendulum_mass_kg * self.pendulum_radius_m**2 / 2

    @property
    def pendulum_com_m(self) -> float:
        """l = L_p / 2, pivot to centre of mass."""
        return self.pendulum_length_m / 2

    @property
    def swing_up_energy_j(self) -> float:
        """Potential energy from hanging to upright, 2 m_p g l [J]."""
        return 2 * self.pendulum_mass_kg * self.gravity_m_s2 * self.pendulum_com_m

    def constants(self) -> QubeConstants:
        """The lumped coefficients the equations of motion use (computed once per parameter set)."""
        return _lumped_constants(self)

    def without_losses(self) -> QubeParameters:
        """Same geometry with all damping and back-EMF removed (an energy-conserving plant)."""
        return replace(
            self,
            name=f"{self.name}-lossless",
            motor_damping_nms=0.0,
            back_emf_constant_vs_per_rad=0.0,
            arm_damping_nms=0.0,
            pendulum_damping_nms=0.0,
        )


class QubeConstants(NamedTuple):
    """Lumped coefficients of the equations of motion (see module docstring for symbols)."""

    m11_base: float  # J_r + n²J_m + m_p L_r² + J_a        [kg·m²]
    delta: float  # Δ = J_p − J_a                          [kg·m²]
    coupling: float  # c = m_p L_r l                       [kg·m²]
    pendulum_inertia: float  # J_p                         [kg·m²]
    torque_per_volt: float  # n K_t / R_m                  [N·m/V]
    arm_viscous: float  # D_r + n²μ_m + n²K_t K_b/R_m      [N·m·s/rad]
    pendulum_viscous: float  # D_p                         [N·m·s/rad]
    gravity_torque: float  # m_p g l                       [N·m]

    @property
    def pendulum_frequency_rad_s(self) -> float:
        """ω_p = √(m_p g l / J_p): the pendulum's small-swing natural frequency about its pivot [rad/s]."""
        return math.sqrt(self.gravity_torque / self.pendulum_inertia)


DYNAMICS_FIELDS = (
    "motor_resistance_ohm",
    "motor_damping_nms",
    "torque_constant_nm_per_a",
    "back_emf_constant_vs_per_rad",
    "motor_inertia_kgm2",
    "arm_rod_radius_m",
    "pendulum_radius_m",
    "pendulum_length_m",
    "arm_length_m",
    "pendulum_mass_kg",
    "arm_mass_kg",
    "arm_damping_nms",
    "pendulum_damping_nms",
    "gear_ratio",
    "gravity_m_s2",
)
"""The :class:`QubeParameters` fields the equations of motion read (through :class:`QubeConstants`), in
the class's order. The others are a name, the neglected inductance, limits and the encoder resolution."""


def _rod_inertia_about_end(mass: Any, radius: Any, length: Any) -> Any:
    """m (r²/4 + L²/12) + m (L/2)²: a solid cylinder about an axis across it through one end [kg·m²]."""
    return mass * (radius * radius / 4 + length * length / 12) + mass * (length / 2) ** 2


def _lumped_constants(p: Any) -> QubeConstants:
    """:class:`QubeConstants` of anything with the :data:`DYNAMICS_FIELDS` as attributes (floats, or
    numpy arrays of one plant per element: the arithmetic is elementwise)."""
    n = p.gear_ratio
    jp = _rod_inertia_about_end(p.pendulum_mass_kg, p.pendulum_radius_m, p.pendulum_length_m)
    ja = p.pendulum_mass_kg * p.pendulum_radius_m**2 / 2
    com = p.pendulum_length_m / 2
    return QubeConstants(
        m11_base=_rod_inertia_about_end(p.arm_mass_kg, p.arm_rod_radius_m, p.arm_length_m)
        + n * n * p.motor_inertia_kgm2
        + p.pendulum_mass_kg * p.arm_length_m**2
        + ja,
        delta=jp - ja,
        coupling=p.pendulum_mass_kg * p.arm_length_m * com,
        pendulum_inertia=jp,
        torque_per_volt=n * p.torque_constant_nm_per_a / p.motor_resistance_ohm,
        arm_viscous=p.arm_damping_nms
        + n * n * p.motor_damping_nms
        + n * n * p.torque_constant_nm_per_a * p.back_emf_constant_vs_per_rad / p.motor_resistance_ohm,
        pendulum_viscous=p.pendulum_damping_nms,
        gravity_torque=p.pendulum_mass_kg * p.gravity_m_s2 * com,
    )


def batch_constants(params: QubeParameters, values: Mapping[str, Any]) -> QubeConstants:
    """The constants of a batch of plants: ``params`` with the named :data:`DYNAMICS_FIELDS` replaced by
    ``values`` (numpy arrays of shape (N,), one plant per element), every coefficient an array of shape
    (N,) or a float where nothing it depends on varies. :func:`accelerations`, :func:`rk4_step` and
    :func:`integrate_batch` broadcast them. Not validated: the values are the caller's (e.g. positive
    factors times a valid set). With no values, ``params.constants()``."""
    unknown = sorted(set(values) - set(DYNAMICS_FIELDS))
    if unknown:
        raise ConfigError(f"not parameters of the QUBE's dynamics: {unknown}; known: {list(DYNAMICS_FIELDS)}")
    fields = {name: getattr(params, name) for name in DYNAMICS_FIELDS}
    return _lumped_constants(SimpleNamespace(**{**fields, **values}))


TUTORIAL = QubeParameters()
"""The tutorial's parameter set, identified on a real rig (default profile)."""

COURSEWARE = replace(
    TUTORIAL,
    name="courseware",
    motor_resistance_ohm=8.4,
    torque_constant_nm_per_a=0.042,
    back_emf_constant_vs_per_rad=0.042,
    motor_inertia_kgm2=4e-6,
    motor_inductance_h=1.16e-3,
    arm_mass_kg=0.095,
    arm_length_m=0.085,
    pendulum_mass_kg=0.024,
    pendulum_length_m=0.129,
    arm_damping_nms=0.0015,
    pendulum_damping_nms=0.0005,
)
"""Quanser's QUBE-Servo 2 courseware values (R_m 8.4 Ω, k_t = k_m = 0.042, L_m 1.16 mH, L_r 0.085 m,
L_p 0.129 m, D_r 0.0015, D_p 0.0005). Values the courseware does not list (motor shaft damping, rod
and pendulum radii) keep the tutorial's. A policy trained on one profile and run on the other meets a
real sim-to-real gap."""

PROFILES: dict[str, QubeParameters] = {TUTORIAL.name: TUTORIAL, COURSEWARE.name: COURSEWARE}


def profile(name: str) -> QubeParameters:
    """A named parameter profile: ``"tutorial"`` (default) or ``"courseware"``."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(f"unknown QUBE profile {name!r}; known: {sorted(PROFILES)}") from None


def parameters_from(value: QubeParameters | str | Mapping[str, Any]) -> QubeParameters:
    """A parameter set from what a config file says of a plant: a profile name, a
    :class:`QubeParameters`, or a mapping of its fields on top of a profile — the one named by the
    mapping's ``profile`` key, else by its ``name`` if that is a profile's (``{name: courseware}``
    means the courseware values), else the tutorial's. The mapping is what a config file, an
    export's resolved env config or ``rl-hil identify``'s identification.json holds, so a rig's own
    values are written without code. Raises :class:`ConfigError` naming the unknown profile or field."""
    if isinstance(value, QubeParameters):
        return value
    if isinstance(value, str):
        return profile(value)
    if isinstance(value, Mapping):
        values = dict(value)
        named = values.get("name")
        base = profile(values.pop("profile", named if isinstance(named, str) and named in PROFILES else "tutorial"))
        return from_mapping(QubeParameters, values, base)
    raise ConfigError(
        f"a QUBE plant is a profile name ({sorted(PROFILES)}) or a mapping of QubeParameters fields, got {value!r}"
    )


def accelerations(
    theta_dot: Any,
    alpha: Any,
    alpha_dot: Any,
    voltage: Any,
    k: QubeConstants,
    sin: Callable[[Any], Any] = math.sin,
    cos: Callable[[Any], Any] = math.cos,
) -> tuple[Any, Any]:
    """(θ̈, α̈) [rad/s²] from the equations of motion; θ itself does not enter.

    Works on Python floats (default ``math`` sin/cos: the fast path for one env) and on numpy
    arrays (pass ``np.sin, np.cos``: a batch of envs) with the same arithmetic.
    """
    m11_base, delta, coupling, jp, torque_per_volt, arm_viscous, pend_viscous, gravity_torque = k
    s = sin(alpha)
    c = cos(alpha)
    sc = s * c
    m11 = m11_base + delta * s * s
    m12 = coupling * c
    f1 = torque_per_volt * voltage - arm_viscous * theta_dot - 2.0 * delta * sc * theta_dot * alpha_dot
    f1 = f1 + coupling * s * alpha_dot * alpha_dot
    f2 = delta * sc * theta_dot * theta_dot + gravity_torque * s - pend_viscous * alpha_dot
    det = m11 * jp - m12 * m12
    return (jp * f1 - m12 * f2) / det, (m11 * f2 - m12 * f1) / det


def rk4_step(
    theta: Any,
    alpha: Any,
    theta_dot: Any,
    alpha_dot: Any,
    voltage: Any,
    dt: float,
    k: QubeConstants,
    sin: Callable[[Any], Any] = math.sin,
    cos: Callable[[Any], Any] = math.cos,
) -> tuple[Any, Any, Any, Any]:
    """One classic Runge–Kutta-4 step of length ``dt`` [s] with the voltage held constant."""
    h2 = 0.5 * dt
    a1, b1 = accelerations(theta_dot, alpha, alpha_dot, voltage, k, sin, cos)
    td2, ad2 = theta_dot + h2 * a1, alpha_dot + h2 * b1
    a2, b2 = accelerations(td2, alpha + h2 * alpha_dot, ad2, voltage, k, sin, cos)
    td3, ad3 = theta_dot + h2 * a2, alpha_dot + h2 * b2
    a3, b3 = accelerations(td3, alpha + h2 * ad2, ad3, voltage, k, sin, cos)
    td4, ad4 = theta_dot + dt * a3, alpha_dot + dt * b3
    a4, b4 = accelerations(td4, alpha + dt * ad3, ad4, voltage, k, sin, cos)
    h6 = dt / 6.0
    return (
        theta + h6 * (theta_dot + 2.0 * (td2 + td3) + td4),
        alpha + h6 * (alpha_dot + 2.0 * (ad2 + ad3) + ad4),
        theta_dot + h6 * (a1 + 2.0 * (a2 + a3) + a4),
        alpha_dot + h6 * (b1 + 2.0 * (b2 + b3) + b4),
    )


def integrate(
    state: tuple[float, float, float, float],
    voltage: float,
    period_s: float,
    substeps: int,
    k: QubeConstants,
) -> tuple[float, float, float, float]:
    """Advance one control period with ``substeps`` RK4 steps (scalar fast path)."""
    th, al, td, ad = state
    dt = period_s / substeps
    for _ in range(substeps):
        th, al, td, ad = rk4_step(th, al, td, ad, voltage, dt, k)
    return th, al, td, ad


def integrate_batch(
    state: np.ndarray, voltage: np.ndarray, period_s: float, substeps: int, k: QubeConstants
) -> np.ndarray:
    """Advance a batch, ``state`` of shape (4, N) and ``voltage`` of shape (N,), by one control period."""
    th, al, td, ad = state
    dt = period_s / substeps
    for _ in range(substeps):
        th, al, td, ad = rk4_step(th, al, td, ad, voltage, dt, k, np.sin, np.cos)
    return np.stack((th, al, td, ad))


def derivative(state: np.ndarray, voltage: float, params: QubeParameters) -> np.ndarray:
    """ds/dt of the full state [θ, α, θ̇, α̇] (for checking and linearization, not the fast path)."""
    th, al, td, ad = (float(x) for x in state)
    v = float(np.clip(voltage, -params.voltage_limit_v, params.voltage_limit_v))
    thdd, aldd = accelerations(td, al, ad, v, params.constants())
    return np.array([td, ad, thdd, aldd])


def mass_matrix(alpha: float, params: QubeParameters) -> np.ndarray:
    k = params.constants()
    s, c = math.sin(alpha), math.cos(alpha)
    return np.array([[k.m11_base + k.delta * s * s, k.coupling * c], [k.coupling * c, k.pendulum_inertia]])


def mechanical_energy(state: np.ndarray, params: QubeParameters) -> float:
    """Kinetic plus potential energy [J]; potential zero at pivot height, +m_p g l upright."""
    th, al, td, ad = (float(x) for x in state)
    qd = np.array([td, ad])
    kinetic = 0.5 * float(qd @ mass_matrix(al, params) @ qd)
    return kinetic + params.constants().gravity_torque * math.cos(al)


def pendulum_energy(alpha: Any, alpha_dot: Any, params: QubeParameters, cos: Callable[[Any], Any] = math.cos) -> Any:
    """Energy of the pendulum alone about its pivot with the arm at rest, zero upright [J].

    E_p = ½ J_p α̇² + m_p g l (cos α − 1): −2 m_p g l hanging at rest, 0 at rest upright. The
    energy swing-up regulates this to zero.
    """
    k = params.constants()
    return 0.5 * k.pendulum_inertia * alpha_dot * alpha_dot + k.gravity_torque * (cos(alpha) - 1.0)


def motor_current(voltage: float, theta_dot: float, params: QubeParameters) -> float:
    """Armature current at quasi-static equilibrium, i = (V − n K_b θ̇) / R_m [A] (inductance neglected)."""
    back_emf = params.gear_ratio * params.back_emf_constant_vs_per_rad * theta_dot
    return (voltage - back_emf) / params.motor_resistance_ohm


def wrap_angle(angle: Any) -> Any:
    """Map an angle to [−π, π) (scalar or array); angles already in range come back unchanged."""
    if isinstance(angle, float):
        return angle if -math.pi <= angle < math.pi else (angle + math.pi) % (2.0 * math.pi) - math.pi
    angle = np.asarray(angle, dtype=float)
    inside = (angle >= -math.pi) & (angle < math.pi)
    return np.where(inside, angle, (angle + math.pi) % (2.0 * math.pi) - math.pi)


def linearize_upright(params: QubeParameters = TUTORIAL) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A, B) of ds/dt = A s + B V about s = 0 (upright, at rest), analytically.

    At α = 0: M₀ = [[m11_base, c], [c, J_p]], f ≈ [g_V V − D θ̇, m_p g l α − D_p α̇].
    """
    k = params.constants()
    m0 = np.array([[k.m11_base, k.coupling], [k.coupling, k.pendulum_inertia]])
    m0_inv = np.linalg.inv(m0)
    stiffness = np.array([[0.0, 0.0], [0.0, k.gravity_torque]])  # ∂f/∂[θ, α]
    damping = np.array([[-k.arm_viscous, 0.0], [0.0, -k.pendulum_viscous]])  # ∂f/∂[θ̇, α̇]
    A = np.zeros((4, 4))
    A[0:2, 2:4] = np.eye(2)
    A[2:4, 0:2] = m0_inv @ stiffness
    A[2:4, 2:4] = m0_inv @ damping
    B = np.zeros((4, 1))
    B[2:4, 0] = m0_inv @ np.array([k.torque_per_volt, 0.0])
    return A, B


class QubePlant:
    """Stateful QUBE simulation: holds the state as floats and steps one control period at a time.

    ``step(voltage)`` saturates to ±voltage_limit_v, integrates ``substeps`` RK4 steps over
    ``period_s`` and returns the new state tuple (θ, α, θ̇, α̇). Angles are not wrapped: θ is the
    physical arm angle, α accumulates full turns (use :func:`wrap_angle`).
    """

    def __init__(self, params: QubeParameters = TUTORIAL, period_s: float = 0.01, substeps: int = 10):
        if isinstance(period_s, bool) or not isinstance(period_s, (int, float)) or not 0 < period_s < math.inf:
            raise ConfigError(f"QubePlant.period_s must be > 0, got {period_s!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError(f"QubePlant.substeps must be an integer >= 1, got {substeps!r}")
        self.params = params
        self.period_s = float(period_s)
        self.substeps = substeps
        self._k = params.constants()
        self.state: tuple[float, float, float, float] = (0.0, math.pi, 0.0, 0.0)

    def reset(self, state: tuple[float, float, float, float] | np.ndarray = (0.0, math.pi, 0.0, 0.0)) -> None:
        values = tuple(float(x) for x in state)
        if len(values) != 4 or not all(math.isfinite(x) for x in values):
            raise ValueError(f"QUBE state must be 4 finite numbers, got {state!r}")
        self.state = values  # type: ignore[assignment]

    def step(self, voltage: float) -> tuple[float, float, float, float]:
        limit = self.params.voltage_limit_v
        v = min(max(float(voltage), -limit), limit)
        self.state = integrate(self.state, v, self.period_s, self.substeps, self._k)
        return self.state


__all__ = [
    "COURSEWARE",
    "PROFILES",
    "DYNAMICS_FIELDS",
    "TUTORIAL",
    "QubeConstants",
    "QubeParameters",
    "QubePlant",
    "accelerations",
    "batch_constants",
    "derivative",
    "integrate",
    "integrate_batch",
    "linearize_upright",
    "mass_matrix",
    "mechanical_energy",
    "pendulum_energy",
    "profile",
    "rk4_step",
    "wrap_angle",
]
