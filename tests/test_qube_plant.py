"""QUBE-Servo 2 plant: physics invariants, linearization, conventions, parameter validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rl_hil.config.checks import ConfigError
from rl_hil.plants.qube import (
    COURSEWARE,
    PROFILES,
    TUTORIAL,
    QubeParameters,
    QubePlant,
    accelerations,
    derivative,
    linearize_upright,
    mechanical_energy,
    profile,
)

PROFILE_PARAMS = [pytest.param(TUTORIAL, id="tutorial"), pytest.param(COURSEWARE, id="courseware")]
ALPHA_30 = math.radians(30.0)


# --- energy ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_lossless_energy_drift_below_tenth_of_a_percent_of_swing_up_gap(params: QubeParameters) -> None:
    lossless = params.without_losses()
    plant = QubePlant(lossless)  # default Ts 0.01 s, 10 RK4 sub-steps
    assert (plant.period_s, plant.substeps) == (0.01, 10)
    plant.reset((0.0, ALPHA_30, 0.0, 0.0))
    e0 = mechanical_energy(np.array(plant.state), lossless)
    tolerance = 1e-3 * lossless.swing_up_energy_j
    worst = 0.0
    alphas = []
    for _ in range(1000):  # 10 s
        state = plant.step(0.0)
        alphas.append(state[1])
        worst = max(worst, abs(mechanical_energy(np.array(state), lossless) - e0))
    assert worst < tolerance
    # The run is not trivially at rest: the pendulum falls and swings through hanging.
    assert max(abs(math.cos(a) - 1.0) for a in alphas) > 1.5


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_energy_decreases_monotonically_with_losses(params: QubeParameters) -> None:
    plant = QubePlant(params)
    plant.reset((0.0, ALPHA_30, 0.0, 0.0))
    energies = [mechanical_energy(np.array(plant.state), params)]
    for _ in range(500):
        energies.append(mechanical_energy(np.array(plant.step(0.0)), params))
    steps = np.diff(energies)
    # At turning points the dissipation vanishes; allow integrator round-off far below the drift bound.
    assert np.all(steps <= 1e-9 * params.swing_up_energy_j)
    assert energies[-1] < energies[0] - 0.01 * params.swing_up_energy_j


def test_without_losses_removes_only_losses() -> None:
    lossless = TUTORIAL.without_losses()
    assert lossless.constants().arm_viscous == 0.0
    assert lossless.constants().pendulum_viscous == 0.0
    assert lossless.pendulum_mass_kg == TUTORIAL.pendulum_mass_kg
    assert lossless.motor_resistance_ohm == TUTORIAL.motor_resistance_ohm
    assert lossless.torque_constant_nm_per_a == TUTORIAL.torque_constant_nm_per_a


# --- linearization ---------------------------------------------------------------------------------


def _finite_difference_jacobians(params: QubeParameters, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    x0 = np.zeros(4)
    A = np.zeros((4, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        A[:, j] = (derivative(x0 + dx, 0.0, params) - derivative(x0 - dx, 0.0, params)) / (2 * h)
    B = ((derivative(x0, h, params) - derivative(x0, -h, params)) / (2 * h)).reshape(4, 1)
    return A, B


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_linearization_matches_finite_difference_jacobian(params: QubeParameters) -> None:
    A, B = linearize_upright(params)
    A_fd, B_fd = _finite_difference_jacobians(params)
    assert A.shape == (4, 4) and B.shape == (4, 1)
    assert np.max(np.abs(A - A_fd)) <= 1e-6 * np.max(np.abs(A))
    assert np.max(np.abs(B - B_fd)) <= 1e-6 * np.max(np.abs(B))
    # Entrywise too, wherever an entry is non-negligible.
    big = np.abs(A) > 1e-6 * np.max(np.abs(A))
    np.testing.assert_allclose(A[big], A_fd[big], rtol=1e-6)
    np.testing.assert_allclose(B[B != 0], B_fd[B != 0], rtol=1e-6)


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_upright_is_open_loop_unstable_with_exactly_one_unstable_pole(params: QubeParameters) -> None:
    A, _ = linearize_upright(params)
    eigenvalues = np.linalg.eigvals(A)
    assert np.sum(eigenvalues.real > 1e-9) == 1


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_linearization_is_controllable(params: QubeParameters) -> None:
    A, B = linearize_upright(params)
    controllability = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(4)])
    assert np.linalg.matrix_rank(controllability) == 4


# --- conventions and equilibria --------------------------------------------------------------------


@pytest.mark.parametrize("params", PROFILE_PARAMS)
@pytest.mark.parametrize("alpha", [0.0, math.pi, -math.pi], ids=["upright", "hanging+pi", "hanging-pi"])
def test_rest_at_upright_and_hanging_with_zero_volts_is_an_equilibrium(params: QubeParameters, alpha: float) -> None:
    state = np.array([0.3, alpha, 0.0, 0.0])
    np.testing.assert_allclose(derivative(state, 0.0, params), 0.0, atol=1e-12)
    plant = QubePlant(params)
    plant.reset(state)
    for _ in range(100):
        plant.step(0.0)
    np.testing.assert_allclose(plant.state, state, atol=1e-9)


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_positive_voltage_from_upright_rest_accelerates_arm_positive_and_pendulum_negative(
    params: QubeParameters,
) -> None:
    _, _, theta_ddot, alpha_ddot = derivative(np.zeros(4), 5.0, params)
    assert theta_ddot > 0
    assert alpha_ddot < 0  # the pendulum lags the arm: its tip leans against the arm's motion


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_positive_voltage_from_hanging_rest_accelerates_arm_positive(params: QubeParameters) -> None:
    _, _, theta_ddot, alpha_ddot = derivative(np.array([0.0, math.pi, 0.0, 0.0]), 5.0, params)
    assert theta_ddot > 0
    assert alpha_ddot > 0  # hanging, the lagging tip is on the other side: α grows from π


@pytest.mark.parametrize("params", PROFILE_PARAMS)
def test_plant_saturates_voltage(params: QubeParameters) -> None:
    start = (0.0, math.pi, 0.0, 0.0)
    results = []
    for volts in (params.voltage_limit_v, 100.0):
        plant = QubePlant(params)
        plant.reset(start)
        results.append(plant.step(volts))
    assert results[0] == results[1]
    np.testing.assert_array_equal(derivative(np.zeros(4), 50.0, params), derivative(np.zeros(4), 12.0, params))


def test_accelerations_scalar_and_array_paths_agree() -> None:
    k = TUTORIAL.constants()
    rng = np.random.default_rng(0)
    td, al, ad, v = rng.uniform(-5, 5, size=(4, 16))
    thdd, aldd = accelerations(td, al, ad, v, k, np.sin, np.cos)
    for j in range(16):
        s_thdd, s_aldd = accelerations(float(td[j]), float(al[j]), float(ad[j]), float(v[j]), k)
        assert s_thdd == pytest.approx(thdd[j], rel=1e-12, abs=1e-12)
        assert s_aldd == pytest.approx(aldd[j], rel=1e-12, abs=1e-12)


# --- parameters ------------------------------------------------------------------------------------


def test_tutorial_inertias_follow_the_tutorial_formulas() -> None:
    m_p, p_rad, L_p = 0.024, 0.0045, 0.126
    m_r, rod_rad, L_r = 0.095, 0.003, 0.103
    J_p = m_p * (p_rad**2 / 4 + L_p**2 / 12) + m_p * (L_p / 2) ** 2
    J_r = m_r * (rod_rad**2 / 4 + L_r**2 / 12) + m_r * (L_r / 2) ** 2
    assert TUTORIAL.pendulum_inertia_pivot_kgm2 == pytest.approx(J_p, rel=1e-14)
    assert TUTORIAL.arm_inertia_axis_kgm2 == pytest.approx(J_r, rel=1e-14)


def test_tutorial_profile_is_the_default_and_has_the_tutorial_values() -> None:
    assert QubeParameters() == TUTORIAL == profile("tutorial")
    expected = {
        "motor_resistance_ohm": 21.7,
        "motor_damping_nms": 3.08e-6,
        "torque_constant_nm_per_a": 0.042,
        "back_emf_constant_vs_per_rad": 0.0392,
        "motor_inertia_kgm2": 4e-6,
        "motor_inductance_h": 4.98e-3,
        "arm_rod_radius_m": 0.003,
        "pendulum_radius_m": 0.0045,
        "pendulum_length_m": 0.126,
        "arm_length_m": 0.103,
        "pendulum_mass_kg": 0.024,
        "arm_mass_kg": 0.095,
        "arm_damping_nms": 0.001,
        "pendulum_damping_nms": 8e-6,
        "gear_ratio": 1.0,
        "gravity_m_s2": 9.81,
        "voltage_limit_v": 12.0,
        "encoder_counts_per_rev": 2048,
    }
    assert {name: getattr(TUTORIAL, name) for name in expected} == expected
    assert TUTORIAL.arm_limit_rad == pytest.approx(math.radians(150.0))


def test_courseware_profile_values() -> None:
    assert profile("courseware") is COURSEWARE
    assert (COURSEWARE.motor_resistance_ohm, COURSEWARE.arm_length_m, COURSEWARE.pendulum_length_m) == (
        8.4,
        0.085,
        0.129,
    )
    assert (COURSEWARE.arm_damping_nms, COURSEWARE.pendulum_damping_nms) == (0.0015, 0.0005)
    assert COURSEWARE.torque_constant_nm_per_a == COURSEWARE.back_emf_constant_vs_per_rad == 0.042


def test_swing_up_energy_is_the_potential_gap_between_hanging_and_upright() -> None:
    up = mechanical_energy(np.zeros(4), TUTORIAL)
    down = mechanical_energy(np.array([0.0, math.pi, 0.0, 0.0]), TUTORIAL)
    assert up - down == pytest.approx(TUTORIAL.swing_up_energy_j, rel=1e-12)
    assert TUTORIAL.swing_up_energy_j == pytest.approx(2 * 0.024 * 9.81 * 0.063, rel=1e-12)


@pytest.mark.parametrize(
    "field",
    ["pendulum_mass_kg", "pendulum_length_m", "arm_mass_kg", "arm_length_m", "motor_resistance_ohm", "gravity_m_s2"],
)
@pytest.mark.parametrize("value", [0.0, -0.024, math.nan, math.inf, -math.inf, "0.024", None, True])
def test_invalid_positive_parameter_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"QubeParameters\.{field}\b"):
        dataclasses.replace(TUTORIAL, **{field: value})


@pytest.mark.parametrize("field", ["arm_damping_nms", "pendulum_damping_nms", "back_emf_constant_vs_per_rad"])
@pytest.mark.parametrize("value", [-1e-6, math.nan, math.inf, "x"])
def test_invalid_non_negative_parameter_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"QubeParameters\.{field}\b"):
        dataclasses.replace(TUTORIAL, **{field: value})


@pytest.mark.parametrize("value", [0, 2048.0, "2048"])
def test_invalid_encoder_resolution_raises_naming_the_field(value: object) -> None:
    with pytest.raises(ConfigError, match=r"QubeParameters\.encoder_counts_per_rev"):
        dataclasses.replace(TUTORIAL, encoder_counts_per_rev=value)


def test_zero_damping_is_valid() -> None:
    assert dataclasses.replace(TUTORIAL, arm_damping_nms=0.0).arm_damping_nms == 0.0


def test_unknown_profile_raises_naming_the_known_profiles() -> None:
    with pytest.raises(ConfigError) as excinfo:
        profile("nope")
    message = str(excinfo.value)
    assert "nope" in message
    for name in PROFILES:
        assert name in message


@pytest.mark.parametrize("substeps", [0, -1, 2.5, "10", True])
def test_plant_rejects_bad_substeps(substeps: object) -> None:
    with pytest.raises(ConfigError, match="substeps"):
        QubePlant(TUTORIAL, substeps=substeps)  # type: ignore[arg-type]


@pytest.mark.parametrize("period", [0.0, -0.01, math.nan, math.inf])
def test_plant_rejects_bad_period(period: float) -> None:
    with pytest.raises(ConfigError, match="period_s"):
        QubePlant(TUTORIAL, period_s=period)


@pytest.mark.parametrize("state", [(0.0, 0.0, 0.0), (0.0, math.nan, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0)])
def test_plant_reset_rejects_bad_state(state: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="4 finite numbers"):
        QubePlant(TUTORIAL).reset(state)  # type: ignore[arg-type]
