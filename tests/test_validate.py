"""Validation metrics, the motor LQT yardstick, and the CLI that prints them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rl_hil.cli import main
from rl_hil.control.adapters import MotorPolicy
from rl_hil.control.motor_lqt import MotorLQT
from rl_hil.envs.motor import DCMotorDQNEnv, DCMotorTrackingEnv
from rl_hil.evaluation.response import Trajectory, pendulum_metrics, simulate, tracking_metrics


def _motor_traj(speed: np.ndarray, reference: float, dt: float = 0.01) -> Trajectory:
    n = len(speed)
    return Trajectory(
        time_s=np.arange(n) * dt,
        observations=np.zeros((n, 2)),
        actions=np.zeros(n - 1),
        rewards=np.ones(n - 1),
        costs=np.full(n - 1, 0.5),
        voltages=np.full(n - 1, 3.0),
        signals={"speed": speed, "reference": np.full(n, reference)},
    )


def test_tracking_metrics_of_a_first_order_response():
    tau = 0.2
    t = np.arange(0, 5.0 + 1e-9, 0.001)
    y = 1.0 - np.exp(-t / tau)
    m = tracking_metrics(_motor_traj(y, 1.0, 0.001))
    assert m["rise_time_s"] == pytest.approx(tau * math.log(9), abs=2e-3)  # 10 %→90 % of 1 − e^{−t/τ}
    assert m["settling_time_s"] == pytest.approx(tau * math.log(50), abs=2e-3)  # 2 % band
    assert m["overshoot_pct"] == 0.0
    assert m["steady_state_error"] < 1e-9
    assert m["cumulative_cost"] == pytest.approx(0.5 * (len(t) - 1))


def test_tracking_metrics_measure_overshoot():
    t = np.arange(0, 10, 0.01)
    y = 1.0 - np.exp(-t) * np.cos(3 * t)
    m = tracking_metrics(_motor_traj(y, 1.0))
    assert m["overshoot_pct"] == pytest.approx(100 * np.max(y - 1.0), rel=1e-9)
    assert m["overshoot_pct"] > 10


def _qube_traj(alpha_deg: np.ndarray, dt: float = 0.01) -> Trajectory:
    n = len(alpha_deg)
    state = np.zeros((n, 4))
    state[:, 1] = np.radians(alpha_deg)
    state[:, 0] = np.radians(np.linspace(0, 90, n))
    return Trajectory(
        time_s=np.arange(n) * dt,
        observations=np.zeros((n, 6)),
        actions=np.zeros(n - 1),
        rewards=np.zeros(n - 1),
        costs=np.zeros(n - 1),
        voltages=np.linspace(-5, 7, n - 1),
        signals={"state": state},
    )


def test_pendulum_metrics_time_to_upright_requires_a_hold():
    alpha = np.full(1000, 180.0)
    alpha[100:120] = 5.0  # a 0.2 s pass through upright does not count
    alpha[300:] = 3.0  # upright from 3 s to the end
    m = pendulum_metrics(_qube_traj(alpha))
    assert m["time_to_upright_s"] == pytest.approx(3.0)
    assert m["held_to_end"] is True
    assert m["upright_fraction"] == pytest.approx((20 + 700) / 1000)
    assert m["max_abs_theta_deg"] == pytest.approx(90.0)
    assert m["max_abs_voltage_v"] == pytest.approx(7.0)


def test_pendulum_metrics_never_upright():
    m = pendulum_metrics(_qube_traj(np.full(500, -170.0)))
    assert math.isinf(m["time_to_upright_s"]) and m["held_to_end"] is False and m["upright_fraction"] == 0.0


@pytest.mark.parametrize("env_cls", [DCMotorDQNEnv, DCMotorTrackingEnv])
def test_lqt_tracks_a_unit_step_within_the_voltage_band(env_cls):
    env = env_cls({"reference": {"kind": "step", "amplitude": 1.0}, "episode_steps": 1000})
    traj = simulate(
        env,
        MotorPolicy(MotorLQT(env.config.motor, env.config.sample_time_s), env),
        seed=0,
        options={"speed_rad_s": 0.0},
    )
    m = tracking_metrics(traj)
    assert m["steady_state_error"] < 0.02
    assert 0.0 <= traj.voltages.min() and traj.voltages.max() <= 12.0
    assert m["rise_time_s"] < 1.0 and m["overshoot_pct"] < 5.0


def test_lqt_integral_action_removes_model_mismatch():
    """A controller designed for the nominal motor still settles on a motor with 30 % more friction."""
    from dataclasses import replace

    env = DCMotorTrackingEnv({"reference": {"kind": "step", "amplitude": 0.8}, "episode_steps": 1500})
    nominal = env.config.motor
    env_mismatch = DCMotorTrackingEnv(
        {
            "reference": {"kind": "step", "amplitude": 0.8},
            "episode_steps": 1500,
            "motor": {"viscous_friction_nms": 0.13},
        }
    )
    controller = MotorLQT(replace(nominal), env.config.sample_time_s)
    m = tracking_metrics(
        simulate(env_mismatch, MotorPolicy(controller, env_mismatch), seed=0, options={"speed_rad_s": 0.0})
    )
    assert m["steady_state_error"] < 1e-3


def test_cli_validate_motor_prints_rise_time_and_cost(tmp_path, capsys):
    assert main(["validate", "motor-lqt", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "rise_time_s" in out and "cumulative_cost" in out
    payload = json.loads((tmp_path / "motor_lqt.json").read_text())
    for metrics in payload["runs"].values():
        assert metrics["steady_state_error"] < 0.02
    assert (tmp_path / "motor_lqt.png").stat().st_size > 10_000


def test_cli_validate_swingup_writes_plot_and_metrics(tmp_path, capsys):
    assert main(["validate", "qube-swingup", "--out", str(tmp_path), "--profile", "tutorial"]) == 0
    payload = json.loads((tmp_path / "qube_swingup.json").read_text())
    assert list(payload["runs"]) == ["tutorial"]
    metrics = payload["runs"]["tutorial"]
    assert metrics["held_to_end"] and metrics["max_abs_theta_deg"] < 150
    assert (tmp_path / "qube_swingup.png").stat().st_size > 10_000
    assert "time_to_upright_s" in capsys.readouterr().out


def test_cli_rejects_unknown_baseline(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["validate", "nope"])
    assert exc.value.code == 2
    assert "invalid target 'nope'" in capsys.readouterr().err
