"""QUBE baselines: LQR balance and energy swing-up on both parameter profiles, run through the env."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rl_hil.config.checks import ConfigError
from rl_hil.control.adapters import QubePolicy
from rl_hil.control.qube_baselines import (
    COURSEWARE_SWINGUP,
    TUTORIAL_SWINGUP,
    EnergySwingUp,
    QubeLQR,
    SwingUpConfig,
    default_swingup_config,
)
from rl_hil.envs.qube import QubeSwingUpEnv
from rl_hil.evaluation.response import pendulum_metrics, simulate
from rl_hil.plants.qube import COURSEWARE, TUTORIAL, profile

PROFILES = ["tutorial", "courseware"]
# Swing-up time budget per profile [s] (measured: tutorial 1.34–1.36 s, courseware 3.01–3.05 s on seeds 0..4).
TIME_BUDGET_S = {"tutorial": 1.5, "courseware": 3.3}


def _run(name: str, controller, **kwargs) -> dict:
    env = QubeSwingUpEnv({"plant": name})
    return pendulum_metrics(simulate(env, QubePolicy(controller, env), **kwargs))


@pytest.mark.parametrize("name", PROFILES)
def test_lqr_balances_from_ten_degrees(name):
    m = _run(name, QubeLQR(profile(name)), seed=0, options={"state": [0.0, math.radians(10.0), 0.0, 0.0]})
    assert m["held_to_end"]
    assert m["time_to_upright_s"] <= 0.05  # starts on the 10° band edge
    assert m["max_abs_voltage_v"] <= 12.0
    assert m["max_abs_theta_deg"] < 150.0


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("name", PROFILES)
def test_swing_up_from_hanging_holds_inside_arm_travel(name, seed):
    m = _run(name, EnergySwingUp(profile(name)), seed=seed)
    assert m["held_to_end"]
    assert m["time_to_upright_s"] < TIME_BUDGET_S[name]
    assert m["max_abs_theta_deg"] < 150.0
    assert m["max_abs_voltage_v"] <= 12.0


def test_default_config_is_per_profile():
    assert default_swingup_config(TUTORIAL) is TUTORIAL_SWINGUP
    assert default_swingup_config(COURSEWARE) is COURSEWARE_SWINGUP
    assert default_swingup_config(TUTORIAL.without_losses()) is TUTORIAL_SWINGUP
    assert EnergySwingUp(COURSEWARE).config is COURSEWARE_SWINGUP
    assert EnergySwingUp(TUTORIAL).config == SwingUpConfig()
    custom = dataclasses.replace(TUTORIAL_SWINGUP, energy_gain=1.0)
    assert EnergySwingUp(COURSEWARE, custom).config is custom


def test_without_the_travel_guard_the_courseware_arm_overruns():
    """Why the guard exists: the same gains without it let the courseware arm leave ±150°."""
    unguarded = dataclasses.replace(COURSEWARE_SWINGUP, arm_guard_rad=1e3)
    m = _run("courseware", EnergySwingUp(COURSEWARE, unguarded), seed=1, max_steps=600)
    assert m["max_abs_theta_deg"] > 150.0


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_travel_guard_brakes_with_full_reverse_voltage(direction):
    ctrl = EnergySwingUp(COURSEWARE)
    state = np.array([direction * math.radians(120.0), math.pi, direction * 10.0, 0.0])
    assert ctrl.voltage(state) == -direction * COURSEWARE.voltage_limit_v
    # Moving back towards the centre is not braked: the pump and centring act as usual.
    state[2] = -state[2]
    assert ctrl.voltage(state) != -direction * COURSEWARE.voltage_limit_v


def test_catch_and_release_hysteresis():
    ctrl = EnergySwingUp(TUTORIAL)
    cfg = ctrl.config
    between = 0.5 * (cfg.catch_angle_rad + cfg.release_angle_rad)
    ctrl.voltage(np.array([0.0, between, 0.0, 0.0]))
    assert not ctrl.balancing
    ctrl.voltage(np.array([0.0, 0.5 * cfg.catch_angle_rad, 0.0, 0.0]))
    assert ctrl.balancing
    ctrl.voltage(np.array([0.0, between, 0.0, 0.0]))
    assert ctrl.balancing
    ctrl.voltage(np.array([0.0, cfg.release_angle_rad + 0.01, 0.0, 0.0]))
    assert not ctrl.balancing
    ctrl.voltage(np.array([0.0, 0.0, 0.0, 0.0]))
    ctrl.reset()
    assert not ctrl.balancing


@pytest.mark.parametrize(
    "changes",
    [
        {"energy_gain": -1.0},
        {"arm_guard_rad": 0.0},
        {"arm_braking_rad_s2": 0.0},
        {"catch_angle_rad": math.radians(30.0), "release_angle_rad": math.radians(20.0)},
    ],
)
def test_swingup_config_rejects_bad_values(changes):
    with pytest.raises(ConfigError):
        SwingUpConfig(**changes)
