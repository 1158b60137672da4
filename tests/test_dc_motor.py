"""DC motor speed plant: ZOH exactness, DC gain, saturation, parameter validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from rl_hil.config.checks import ConfigError
from rl_hil.plants.dc_motor import DCMotorParameters, DCMotorPlant, continuous_model, discretize

PARAMS = DCMotorParameters()
TS = 0.01


def _continuous_step_response(params: DCMotorParameters, volts: float, times: np.ndarray) -> np.ndarray:
    """ω(t) from rest under a constant voltage, via expm of the augmented matrix [[A, B], [0, 0]].

    The matrices are written out here from the tutorial's equations, independently of the library.
    """
    J, b, K = params.rotor_inertia_kgm2, params.viscous_friction_nms, params.motor_constant
    R, L = params.armature_resistance_ohm, params.armature_inductance_h
    augmented = np.array(
        [
            [-b / J, K / J, 0.0],
            [-K / L, -R / L, 1.0 / L],
            [0.0, 0.0, 0.0],
        ]
    )
    z0 = np.array([0.0, 0.0, volts])
    return np.array([(expm(augmented * t) @ z0)[0] for t in times])


def test_continuous_model_matrices_are_the_tutorial_equations() -> None:
    model = continuous_model(PARAMS)
    np.testing.assert_array_equal(model.A, [[-10.0, 1.0], [-0.02, -2.0]])
    np.testing.assert_array_equal(model.B, [[0.0], [2.0]])
    np.testing.assert_array_equal(model.C, [[1.0, 0.0]])
    np.testing.assert_array_equal(model.D, [[0.0]])
    assert model.sample_time_s is None


def test_zoh_model_equals_continuous_step_response_at_sample_instants() -> None:
    model = discretize(continuous_model(PARAMS), TS)
    assert model.sample_time_s == TS
    n_steps = 500  # 0 .. 5 s
    x = np.zeros((2, 1))
    speeds = [float((model.C @ x)[0, 0])]
    for _ in range(n_steps):
        x = model.A @ x + model.B * 1.0
        speeds.append(float((model.C @ x)[0, 0]))
    times = np.arange(n_steps + 1) * TS
    expected = _continuous_step_response(PARAMS, 1.0, times)
    np.testing.assert_allclose(speeds, expected, rtol=0, atol=1e-9)
    assert expected[-1] > 0.9 * PARAMS.dc_gain  # the window covers most of the transient


def test_plant_step_equals_continuous_step_response() -> None:
    plant = DCMotorPlant(PARAMS, TS)
    plant.reset(0.0, 0.0)
    speeds = [0.0] + [plant.step(1.0) for _ in range(500)]
    expected = _continuous_step_response(PARAMS, 1.0, np.arange(501) * TS)
    np.testing.assert_allclose(speeds, expected, rtol=0, atol=1e-9)


def test_dc_gain_formula() -> None:
    K, b, R = 0.01, 0.1, 1.0
    assert PARAMS.dc_gain == pytest.approx(K / (b * R + K * K), rel=1e-15)
    assert PARAMS.max_speed_rad_s == pytest.approx(12.0 * K / (b * R + K * K), rel=1e-15)


@pytest.mark.parametrize("sample_time_s", [None, 0.01, 0.002, 0.001])
def test_model_dc_gain_equals_parameter_dc_gain(sample_time_s: float | None) -> None:
    model = continuous_model(PARAMS)
    if sample_time_s is not None:
        model = discretize(model, sample_time_s)
    assert model.dc_gain() == pytest.approx(PARAMS.dc_gain, rel=1e-12)


def test_plant_settles_at_1_199_rad_s_at_12_v() -> None:
    plant = DCMotorPlant(PARAMS, TS)
    plant.reset(0.0, 0.0)
    for _ in range(3000):  # 30 s; the slow pole is near −2 rad/s
        speed = plant.step(12.0)
    assert speed == pytest.approx(1.199, abs=1e-3)
    assert speed == pytest.approx(12.0 * PARAMS.dc_gain, rel=1e-9)


def test_reset_default_current_is_the_steady_state_at_that_speed() -> None:
    plant = DCMotorPlant(PARAMS, TS)
    speed = 0.5
    plant.reset(speed)
    volts = speed / PARAMS.dc_gain  # the voltage that holds this speed
    for _ in range(50):
        plant.step(volts)
    np.testing.assert_allclose(plant.state, [speed, PARAMS.viscous_friction_nms * speed / PARAMS.motor_constant])


@pytest.mark.parametrize(
    ("requested", "applied"),
    [(-5.0, 0.0), (-1e-9, 0.0), (0.0, 0.0), (6.0, 6.0), (12.0, 12.0), (12.5, 12.0), (1e6, 12.0)],
)
def test_plant_saturates_voltage_to_0_12(requested: float, applied: float) -> None:
    saturated, reference = DCMotorPlant(PARAMS, TS), DCMotorPlant(PARAMS, TS)
    assert saturated.saturate(requested) == applied
    for plant in (saturated, reference):
        plant.reset(0.3)
    for _ in range(20):
        assert saturated.step(requested) == reference.step(applied)


def test_discretize_rejects_bad_input() -> None:
    model = continuous_model(PARAMS)
    with pytest.raises(ValueError, match="already discrete"):
        discretize(discretize(model, TS), TS)
    for bad in (0.0, -0.01):
        with pytest.raises(ValueError, match="sample_time_s"):
            discretize(model, bad)


@pytest.mark.parametrize(
    "field", ["rotor_inertia_kgm2", "motor_constant", "armature_resistance_ohm", "armature_inductance_h"]
)
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "1.0", None])
def test_invalid_positive_parameter_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"DCMotorParameters\.{field}\b"):
        dataclasses.replace(PARAMS, **{field: value})


@pytest.mark.parametrize("field", ["viscous_friction_nms", "voltage_max_v"])
@pytest.mark.parametrize("value", [-0.1, math.nan, -math.inf, "x"])
def test_invalid_non_negative_parameter_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"DCMotorParameters\.{field}\b"):
        dataclasses.replace(PARAMS, **{field: value})


@pytest.mark.parametrize("value", [12.0, 13.0, math.nan, -math.inf, "0"])
def test_invalid_voltage_min_raises_naming_the_field(value: object) -> None:
    with pytest.raises(ConfigError, match=r"DCMotorParameters\.voltage_min_v\b"):
        dataclasses.replace(PARAMS, voltage_min_v=value)


def test_zero_friction_is_valid() -> None:
    assert DCMotorParameters(viscous_friction_nms=0.0).dc_gain == pytest.approx(1.0 / 0.01)
