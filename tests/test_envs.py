"""Gymnasium envs: API conformance, seeding, config errors, observations, rewards, episode ends, vector env."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.config.checks import ConfigError
from rl_hil.envs import (
    ENV_IDS,
    DCMotorDQNEnv,
    DCMotorTrackingEnv,
    QubeSwingUpEnv,
    QubeSwingUpVectorEnv,
    observation_spec,
)
from rl_hil.envs.motor import (
    MotorObservationScales,
    MotorRewardWeights,
    decode_tracking_observation,
    motor_cost,
    motor_reward,
    tracking_observation,
)
from rl_hil.envs.qube import (
    QubeObservationScales,
    QubeRewardWeights,
    pendulum_energy_error,
    qube_cost,
    qube_observation,
    qube_reward,
    qube_state_from_observation,
)
from rl_hil.plants.qube import TUTORIAL, wrap_angle
from rl_hil.runtime.policy_runtime import SUPPORTED_ENV_IDS, resolve_function

QUBE_ID = "rl_hil/QubeSwingUp-v0"
DQN_ID = "rl_hil/DCMotorDQN-v0"
TRACKING_ID = "rl_hil/DCMotorTracking-v0"
HANGING = (0.0, math.pi, 0.0, 0.0)


# --- API conformance and seeding -------------------------------------------------------------------


def test_env_ids_are_the_three_tasks() -> None:
    assert set(ENV_IDS) == {QUBE_ID, DQN_ID, TRACKING_ID}
    for env_id in ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_passes_without_warnings(env_id: str) -> None:
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def _rollout(env_id: str, seed: int, steps: int = 300) -> tuple[np.ndarray, list, list, list]:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    observations, rewards, terminations, truncations = [obs], [], [], []
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        observations.append(obs)
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated)
        if terminated or truncated:
            obs, _ = env.reset()
            observations.append(obs)
    env.close()
    return np.array(observations), rewards, terminations, truncations


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_same_seed_reproduces_trajectory_bit_for_bit(env_id: str) -> None:
    first, second = _rollout(env_id, seed=42), _rollout(env_id, seed=42)
    assert first[0].tobytes() == second[0].tobytes()
    assert first[1:] == second[1:]
    other = _rollout(env_id, seed=43)
    assert first[0].tobytes() != other[0].tobytes()
    assert first[1] != other[1]


def test_vector_env_seed_reproduces_reset() -> None:
    a, b, c = (QubeSwingUpVectorEnv(4) for _ in range(3))
    obs_a, _ = a.reset(seed=5)
    obs_b, _ = b.reset(seed=5)
    obs_c, _ = c.reset(seed=6)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert not np.array_equal(obs_a, obs_c)


# --- config errors ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("env_id", "config", "field"),
    [
        (QUBE_ID, {"episode_steps": 0}, "QubeEnvConfig.episode_steps"),
        (QUBE_ID, {"episode_steps": 2.5}, "QubeEnvConfig.episode_steps"),
        (QUBE_ID, {"substeps": 0}, "QubeEnvConfig.substeps"),
        (QUBE_ID, {"sample_time_s": 0.0}, "QubeEnvConfig.sample_time_s"),
        (QUBE_ID, {"plant": "nope"}, "QubeEnvConfig.plant"),
        (QUBE_ID, {"plant": 5}, "QubeEnvConfig.plant"),
        (QUBE_ID, {"reward": {"alpha": -1}}, "QubeRewardWeights.alpha"),
        (QUBE_ID, {"reward": 3}, "QubeEnvConfig.reward"),
        (QUBE_ID, {"episod_steps": 5}, "episod_steps"),
        (QUBE_ID, {"reward": {"alpah": 1.0}}, "alpah"),
        (QUBE_ID, {"initial_noise": -0.1}, "QubeEnvConfig.initial_noise"),
        (QUBE_ID, {"initial_alpha_rad": math.nan}, "QubeEnvConfig.initial_alpha_rad"),
        (QUBE_ID, {"terminate_on_safety_limits": "yes"}, "QubeEnvConfig.terminate_on_safety_limits"),
        (QUBE_ID, {"observation": {"alpha_dot_max_rad_s": 0}}, "QubeObservationScales.alpha_dot_max_rad_s"),
        (TRACKING_ID, {"sample_time_s": -0.01}, "MotorEnvConfig.sample_time_s"),
        (DQN_ID, {"sample_time_s": -0.01}, "MotorEnvConfig.sample_time_s"),
        (TRACKING_ID, {"reference": {"kind": "square"}}, "ReferenceConfig.kind"),
        (DQN_ID, {"reference": {"kind": "square"}}, "ReferenceConfig.kind"),
        (DQN_ID, {"episode_steps": 0}, "MotorEnvConfig.episode_steps"),
        (DQN_ID, {"motor": {"rotor_inertia_kgm2": 0.0}}, "DCMotorParameters.rotor_inertia_kgm2"),
        (TRACKING_ID, {"reward": {"band": -0.02}}, "MotorRewardWeights.band"),
        (TRACKING_ID, {"episod_steps": 5}, "episod_steps"),
        (TRACKING_ID, {"actuator_noise_std_v": math.inf}, "MotorEnvConfig.actuator_noise_std_v"),
    ],
)
def test_invalid_config_raises_naming_the_field(env_id: str, config: dict, field: str) -> None:
    with pytest.raises(ConfigError) as excinfo:
        gym.make(env_id, config=config)
    assert field in str(excinfo.value)


def test_config_mapping_overrides_only_the_named_fields() -> None:
    env = gym.make(QUBE_ID, config={"episode_steps": 7, "reward": {"alpha": 2.0}, "plant": "courseware"}).unwrapped
    assert env.config.episode_steps == 7
    assert env.config.reward.alpha == 2.0
    assert env.config.reward.theta == QubeRewardWeights().theta
    assert env.params.name == "courseware"
    dqn = gym.make(DQN_ID, config={"episode_steps": 9}).unwrapped
    assert dqn.config.reward.error_rate == 0.0  # the DQN task's own default survives a partial mapping
    assert dqn.config.reference.kind == "step"


@pytest.mark.parametrize("cls", [DCMotorDQNEnv, DCMotorTrackingEnv, QubeSwingUpEnv])
def test_unknown_render_mode_is_refused(cls: type) -> None:
    with pytest.raises(ValueError, match="render_mode must be one of None, 'rgb_array', 'human'"):
        cls(render_mode="ansi")


# --- observations and actions ----------------------------------------------------------------------

QUBE_SCALES = QubeObservationScales()
MOTOR_SCALES = MotorObservationScales()
_ANGLE = st.floats(-math.pi + 1e-6, math.pi - 1e-6)


@settings(max_examples=100, deadline=None)
@given(
    theta=_ANGLE,
    alpha=_ANGLE,
    theta_dot=st.floats(-QUBE_SCALES.theta_dot_max_rad_s, QUBE_SCALES.theta_dot_max_rad_s),
    alpha_dot=st.floats(-QUBE_SCALES.alpha_dot_max_rad_s, QUBE_SCALES.alpha_dot_max_rad_s),
)
def test_qube_observation_round_trip(theta: float, alpha: float, theta_dot: float, alpha_dot: float) -> None:
    obs = qube_observation(theta, alpha, theta_dot, alpha_dot, QUBE_SCALES)
    assert obs.dtype == np.float32 and obs.shape == (6,)
    assert np.all(np.abs(obs) <= 1.0)
    back = qube_state_from_observation(obs, QUBE_SCALES)
    assert abs(wrap_angle(back[0] - theta)) < 1e-6
    assert abs(wrap_angle(back[1] - alpha)) < 1e-6
    assert back[2] == pytest.approx(theta_dot, abs=1e-7 * QUBE_SCALES.theta_dot_max_rad_s * 10)
    assert back[3] == pytest.approx(alpha_dot, abs=1e-7 * QUBE_SCALES.alpha_dot_max_rad_s * 10)


@settings(max_examples=50, deadline=None)
@given(state=st.lists(st.floats(-1e6, 1e6), min_size=4, max_size=4))
def test_qube_observation_stays_in_unit_box(state: list[float]) -> None:
    obs = qube_observation(*state, QUBE_SCALES)
    assert np.all(np.abs(obs) <= 1.0)
    assert obs in gym.spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)


def test_qube_observation_batches_on_the_last_axis() -> None:
    states = np.random.default_rng(0).uniform(-3, 3, size=(4, 5))
    batch = qube_observation(*states, QUBE_SCALES)
    assert batch.shape == (5, 6)
    for j in range(5):
        np.testing.assert_array_equal(batch[j], qube_observation(*states[:, j], QUBE_SCALES))
    np.testing.assert_allclose(qube_state_from_observation(batch, QUBE_SCALES).T, states, atol=1e-5)


def test_qube_observation_upright_and_hanging() -> None:
    np.testing.assert_array_equal(qube_observation(0.0, 0.0, 0.0, 0.0, QUBE_SCALES), [0, 1, 0, 1, 0, 0])
    hanging = qube_observation(*HANGING, QUBE_SCALES)
    assert hanging[3] == -1.0


@settings(max_examples=100, deadline=None)
@given(
    speed=st.floats(0.0, MOTOR_SCALES.speed_max_rad_s),
    reference=st.floats(0.0, MOTOR_SCALES.speed_max_rad_s),
    speed_rate=st.floats(-MOTOR_SCALES.rate_max_rad_s2, MOTOR_SCALES.rate_max_rad_s2),
    reference_rate=st.floats(-MOTOR_SCALES.rate_max_rad_s2, MOTOR_SCALES.rate_max_rad_s2),
)
def test_tracking_observation_round_trip_within_range(
    speed: float, reference: float, speed_rate: float, reference_rate: float
) -> None:
    obs = tracking_observation(speed, reference, speed_rate, reference_rate, MOTOR_SCALES)
    assert obs.dtype == np.float32 and obs.shape == (4,)
    assert np.all(np.abs(obs) <= 1.0)
    back = decode_tracking_observation(obs, MOTOR_SCALES)
    assert back["speed"] == pytest.approx(speed, abs=1e-6)
    assert back["reference"] == pytest.approx(reference, abs=1e-6)
    assert back["speed_rate"] == pytest.approx(speed_rate, abs=1e-6)
    assert back["reference_rate"] == pytest.approx(reference_rate, abs=1e-6)


@settings(max_examples=50, deadline=None)
@given(values=st.lists(st.floats(-1e6, 1e6), min_size=4, max_size=4))
def test_tracking_observation_is_clipped_to_unit_box(values: list[float]) -> None:
    obs = tracking_observation(*values, MOTOR_SCALES)
    assert np.all(np.abs(obs) <= 1.0)


def test_tracking_observation_end_points() -> None:
    obs = tracking_observation(0.0, MOTOR_SCALES.speed_max_rad_s, -MOTOR_SCALES.rate_max_rad_s2, 0.0, MOTOR_SCALES)
    np.testing.assert_array_equal(obs, [-1.0, 1.0, -1.0, 0.0])


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_each_env_declares_the_observation_it_returns(env_id: str) -> None:
    spec = observation_spec(env_id)
    env = gym.make(env_id).unwrapped
    assert env.observation_spec is spec
    assert tuple(env.observation_names) == spec.names and len(spec.units) == len(spec.names)
    assert env.observation_space.shape == (len(spec.names),)
    # the exported "module:function" names the very function the spec builds with
    assert resolve_function(spec.function_path) is spec.build
    obs, info = env.reset(seed=3)
    if env_id == QUBE_ID:
        inputs = tuple(info["state"])
    else:
        inputs = (info["speed_rad_s"], info["reference_rad_s"], 0.0, 0.0)[: len(spec.inputs)]
    scales = spec.scales(env.config)
    built = spec.build(*inputs) if scales is None else spec.build(*inputs, scales)
    np.testing.assert_array_equal(obs, built)


def test_the_spec_rebuilds_the_env_config_from_a_mapping_and_maps_actions_as_the_env() -> None:
    spec = observation_spec(QUBE_ID)
    config = spec.config({"plant": "courseware", "observation": {"theta_dot_max_rad_s": 25.0}})
    assert spec.scales(config) == QubeObservationScales(theta_dot_max_rad_s=25.0)
    env = QubeSwingUpEnv(config)
    assert spec.action_map(config) == env.action_map
    assert env.action_map == type(env.action_map).symmetric(config.parameters.voltage_limit_v)
    with pytest.raises(ValueError, match="action index"):
        observation_spec(DQN_ID).action_map(DCMotorDQNEnv().config)
    with pytest.raises(KeyError, match="not an rl_hil env id"):
        observation_spec("rl_hil/NoSuch-v0")


def test_only_envs_observed_from_the_joint_state_are_driven_by_the_runtime() -> None:
    assert SUPPORTED_ENV_IDS == tuple(i for i in ENV_IDS if observation_spec(i).from_joint_state) == (QUBE_ID,)


def test_dqn_env_has_1201_voltages_from_0_to_12_in_10_mv_steps() -> None:
    env = gym.make(DQN_ID).unwrapped
    assert isinstance(env, DCMotorDQNEnv)
    assert env.action_space == gym.spaces.Discrete(1201)
    assert env.voltages[0] == 0.0 and env.voltages[1] == 0.01 and env.voltages[-1] == 12.0
    np.testing.assert_allclose(env.voltages, 0.01 * np.arange(1201), rtol=0, atol=1e-12)
    for j in range(1201):
        assert env.action_from_voltage(env.voltages[j]) == j
    assert env.action_from_voltage(-3.0) == 0
    assert env.action_from_voltage(50.0) == 1200
    assert env.action_from_voltage(5.004) == 500


def test_dqn_action_index_applies_its_voltage() -> None:
    env = gym.make(DQN_ID).unwrapped
    env.reset(seed=0)
    for j in (0, 1, 600, 1200):
        _, _, _, _, info = env.step(j)
        assert info["voltage_v"] == pytest.approx(0.01 * j, abs=1e-12)
    with pytest.raises(ValueError, match="index"):
        env.step(1201)


@pytest.mark.parametrize("volts", [0.0, 3.3, 6.0, 12.0])
def test_tracking_action_from_voltage_inverts(volts: float) -> None:
    env = gym.make(TRACKING_ID).unwrapped
    assert isinstance(env, DCMotorTrackingEnv)
    env.reset(seed=0)
    action = env.action_from_voltage(volts)
    assert action in env.action_space
    _, _, _, _, info = env.step(action)
    assert info["voltage_v"] == pytest.approx(volts, abs=1e-5)


@pytest.mark.parametrize("volts", [-12.0, -4.5, 0.0, 7.25, 12.0])
def test_qube_action_from_voltage_inverts(volts: float) -> None:
    env = gym.make(QUBE_ID).unwrapped
    env.reset(seed=0)
    action = env.action_from_voltage(volts)
    assert action in env.action_space
    _, _, _, _, info = env.step(action)
    assert info["voltage_v"] == pytest.approx(volts, abs=1e-5)


# --- rewards ---------------------------------------------------------------------------------------

MOTOR_WEIGHTS = MotorRewardWeights()
QUBE_WEIGHTS = QubeRewardWeights()


@pytest.mark.parametrize(
    ("error", "flagged"),
    [
        (0.0, True),
        (0.02, True),
        (np.nextafter(0.02, 1.0), False),
        (-0.02, False),
        (np.nextafter(-0.02, 0.0), True),
        (0.5, False),
        (-0.5, False),
    ],
)
def test_motor_flag_band_is_half_open(error: float, flagged: bool) -> None:
    reward = motor_reward(error, 0.0, 0.0, MOTOR_WEIGHTS)
    assert reward == pytest.approx(
        -MOTOR_WEIGHTS.error * error * error + (MOTOR_WEIGHTS.flag if flagged else 0.0), abs=1e-12
    )


@pytest.mark.parametrize(
    ("alpha", "flagged"),
    [
        (0.0, True),
        (math.radians(9.99), True),
        (math.radians(-9.99), True),
        (math.radians(10.0) - 1e-12, True),
        (-math.radians(10.0) + 1e-12, True),
        (math.radians(10.0) + 1e-12, False),
        (-math.radians(10.0) - 1e-12, False),
        (math.radians(10.01), False),
        (2 * math.pi + 0.01, True),  # wrapped
        (-2 * math.pi - 0.01, True),
        (math.pi, False),
    ],
)
def test_qube_flag_inside_10_degrees(alpha: float, flagged: bool) -> None:
    reward = qube_reward(0.0, alpha, 0.0, 0.0, 0.0, QUBE_WEIGHTS)
    wrapped = float(wrap_angle(alpha))
    assert reward == pytest.approx(
        -QUBE_WEIGHTS.alpha * wrapped**2 + (QUBE_WEIGHTS.flag if flagged else 0.0), abs=1e-12
    )


@settings(max_examples=50, deadline=None)
@given(x=st.floats(-50.0, 50.0).filter(lambda v: abs(v) > 1e-3))
def test_motor_cost_terms_are_quadratic(x: float) -> None:
    weights = MotorRewardWeights(error=1.3, error_rate=0.7, voltage=0.2)
    for position in range(3):
        args = [0.0, 0.0, 0.0]
        args[position] = x
        single = motor_cost(*args, weights)
        args[position] = 2 * x
        assert motor_cost(*args, weights) == pytest.approx(4 * single, rel=1e-12)
        assert single > 0


@settings(max_examples=50, deadline=None)
@given(x=st.floats(-1.5, 1.5).filter(lambda v: abs(v) > 1e-3))
def test_qube_cost_terms_are_quadratic(x: float) -> None:
    weights = QubeRewardWeights(theta=0.3, alpha=1.1, theta_dot=0.05, alpha_dot=0.02, voltage=0.01, arm_penalty=0.0)
    for position in range(5):
        args = [0.0] * 5
        args[position] = x
        single = qube_cost(*args, weights)
        args[position] = 2 * x  # |2x| < π, so wrapping α changes nothing
        assert qube_cost(*args, weights) == pytest.approx(4 * single, rel=1e-12)
        assert single > 0


def test_pendulum_energy_error_is_minus_one_hanging_zero_upright_and_matches_the_plant() -> None:
    w = TUTORIAL.constants()
    omega = math.sqrt(w.gravity_torque / w.pendulum_inertia)
    assert QubeRewardWeights().pendulum_frequency_rad_s == pytest.approx(omega, rel=1e-4)
    assert pendulum_energy_error(math.pi, 0.0, omega) == pytest.approx(-1.0, abs=1e-12)
    assert pendulum_energy_error(-math.pi, 0.0, omega) == pytest.approx(-1.0, abs=1e-12)
    assert pendulum_energy_error(0.0, 0.0, omega) == 0.0
    # (E - E_up) / (2 m g l) with E = J_p α̇²/2 + m g l cos α, from the plant's own constants
    for alpha, alpha_dot in ((2.0, 3.0), (-0.4, -11.0), (math.pi, 21.6)):
        energy = w.pendulum_inertia * alpha_dot**2 / 2 + w.gravity_torque * math.cos(alpha)
        expected = (energy - w.gravity_torque) / (2 * w.gravity_torque)
        assert pendulum_energy_error(alpha, alpha_dot, omega) == pytest.approx(expected, rel=1e-12)
    # hanging, swung with exactly the upright energy: no energy error left
    assert pendulum_energy_error(math.pi, 2 * omega, omega) == pytest.approx(0.0, abs=1e-12)


def test_qube_energy_term_is_off_by_default_and_adds_its_weight_times_the_squared_error() -> None:
    state = (0.3, 2.5, 1.0, -4.0, 3.0)
    off = qube_cost(*state, QubeRewardWeights())
    on = qube_cost(*state, QubeRewardWeights(energy=0.1))
    e = pendulum_energy_error(state[1], state[3], QubeRewardWeights().pendulum_frequency_rad_s)
    assert on - off == pytest.approx(0.1 * e * e, rel=1e-12)
    assert qube_cost(0.0, 0.0, 0.0, 0.0, 0.0, QubeRewardWeights(energy=0.1)) == 0.0
    assert qube_cost(0.0, math.pi, 0.0, 0.0, 0.0, QubeRewardWeights(energy=0.1)) == pytest.approx(
        QubeRewardWeights().alpha * math.pi**2 + 0.1
    )
    with pytest.raises(ConfigError, match="energy"):
        QubeRewardWeights(energy=-0.1)
    with pytest.raises(ConfigError, match="pendulum_frequency_rad_s"):
        QubeRewardWeights(pendulum_frequency_rad_s=0.0)


def test_qube_arm_cost_is_bounded_and_the_limit_is_charged() -> None:
    w = QUBE_WEIGHTS
    limit = w.arm_limit_rad
    just_inside = qube_cost(limit - 1e-9, 0.0, 0.0, 0.0, 0.0, w)
    assert just_inside == pytest.approx(w.theta * (limit - 1e-9) ** 2, rel=1e-12)
    just_outside = qube_cost(limit + 1e-9, 0.0, 0.0, 0.0, 0.0, w)
    assert just_outside == pytest.approx(w.theta * (limit + 1e-9) ** 2 + w.arm_penalty, rel=1e-12)
    # A spun-up arm costs no more than one at ±π plus the penalty: the critic's targets stay bounded.
    for theta in (math.pi, -math.pi, 10.0, -250.0):
        assert qube_cost(theta, 0.0, 0.0, 0.0, 0.0, w) == pytest.approx(w.theta * math.pi**2 + w.arm_penalty)


def test_qube_reward_per_step_stays_within_its_documented_range() -> None:
    # worst: hanging, arm beyond its limit, rates at the observation bounds, 12 V; best: upright at rest
    w = QUBE_WEIGHTS
    worst = qube_reward(4.0, math.pi, 30.0, 40.0, 12.0, w)
    assert -1.2 < worst < -1.0
    assert qube_reward(0.0, 0.0, 0.0, 0.0, 0.0, w) == pytest.approx(w.flag)


def test_rewards_vectorize() -> None:
    errors = np.array([-0.5, -0.02, 0.0, 0.02, 0.5])
    batch = motor_reward(errors, 0.0, 1.0, MOTOR_WEIGHTS)
    np.testing.assert_array_equal(batch, [motor_reward(float(e), 0.0, 1.0, MOTOR_WEIGHTS) for e in errors])


def _motor_voltage_term(env, speed0: float, action) -> tuple[float, float]:
    """(reward minus its state terms, applied voltage) for one step from a fixed start."""
    _, info0 = env.reset(seed=1, options={"speed_rad_s": speed0})
    _, reward, _, _, info = env.step(action)
    ts = env.config.sample_time_s
    weights = env.config.reward
    error = info["reference_rad_s"] - info["speed_rad_s"]
    error_rate = (info["reference_rad_s"] - info0["reference_rad_s"]) / ts - (info["speed_rad_s"] - speed0) / ts
    state_terms = -motor_cost(error, error_rate, 0.0, weights) + weights.flag * (-weights.band < error <= weights.band)
    return reward - state_terms, info["voltage_v"]


@pytest.mark.parametrize("env_id", [DQN_ID, TRACKING_ID])
def test_motor_reward_charges_the_voltage_applied_over_the_last_step(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    low, high = (0, 1200) if env_id == DQN_ID else (np.array([-1.0], np.float32), np.array([1.0], np.float32))
    residual_low, v_low = _motor_voltage_term(env, 0.5, low)
    residual_high, v_high = _motor_voltage_term(env, 0.5, high)
    assert (v_low, v_high) == (0.0, 12.0)
    weights = env.config.reward
    assert residual_low == pytest.approx(-weights.voltage * v_low**2, abs=1e-9)
    assert residual_high == pytest.approx(-weights.voltage * v_high**2, abs=1e-9)
    assert residual_low - residual_high == pytest.approx(weights.voltage * 144.0, rel=1e-9)


def test_qube_reward_charges_the_voltage_applied_over_the_last_step() -> None:
    env = gym.make(QUBE_ID).unwrapped
    start = (0.1, 0.05, 0.2, -0.3)
    weights = env.config.reward
    residuals = {}
    for volts in (-12.0, 3.0, 12.0):
        env.reset(options={"state": start})
        _, reward, _, _, info = env.step(env.action_from_voltage(volts))
        th, al, td, ad = info["state"]
        assert info["voltage_v"] == pytest.approx(volts, abs=1e-5)
        upright = abs(wrap_angle(al)) < weights.upright_band_rad
        state_terms = -qube_cost(th, al, td, ad, 0.0, weights) + weights.flag * upright
        residuals[volts] = (reward - state_terms, info["voltage_v"])
    for residual, applied in residuals.values():
        assert residual == pytest.approx(-weights.voltage * applied**2, rel=1e-9)
    difference = residuals[3.0][0] - residuals[12.0][0]
    assert difference == pytest.approx(weights.voltage * (residuals[12.0][1] ** 2 - residuals[3.0][1] ** 2), rel=1e-9)


def test_qube_reward_near_upright_includes_flag() -> None:
    env = gym.make(QUBE_ID, config={"initial_alpha_rad": 0.0, "initial_noise": 0.0}).unwrapped
    env.reset(seed=0)
    _, reward, _, _, _ = env.step(np.zeros(1, np.float32))
    assert 0.99 * env.config.reward.flag < reward <= env.config.reward.flag


# --- episode ends ----------------------------------------------------------------------------------


def test_qube_truncates_at_2000_steps_and_never_terminates_in_sim() -> None:
    env = gym.make(QUBE_ID)
    env.reset(seed=0)
    action = np.ones(1, np.float32)  # full voltage: the arm runs far past its ±150° hardware limit
    beyond_limit = False
    for k in range(1, 2001):
        _, _, terminated, truncated, info = env.step(action)
        beyond_limit |= abs(info["state"][0]) > TUTORIAL.arm_limit_rad
        assert not terminated
        assert truncated == (k == 2000)
    assert beyond_limit


def test_qube_safety_limits_terminate_beyond_the_arm_limit() -> None:
    env = QubeSwingUpEnv({"terminate_on_safety_limits": True})
    limit = TUTORIAL.arm_limit_rad
    env.reset(options={"state": (limit - math.radians(5.0), math.pi, 0.0, 0.0)})
    for step in range(1, 200):  # noqa: B007 (read after the loop)
        _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
        assert terminated == (abs(info["state"][0]) > limit)
        assert not truncated
        if terminated:
            break
    assert terminated and step > 1  # it took driving to get there
    env.reset(options={"state": (-limit + math.radians(5.0), math.pi, 0.0, 0.0)})
    assert env.config.reward.termination_penalty == 100.0
    for _ in range(200):
        _, _, terminated, _, info = env.step(-np.ones(1, np.float32))
        if terminated:
            break
    assert terminated and info["state"][0] < -limit


def test_qube_termination_charges_its_penalty_once() -> None:
    limit = TUTORIAL.arm_limit_rad
    start = {"state": (limit - 1e-3, math.pi, 3.0, 0.0)}  # crossing the limit on the first step
    ending = QubeSwingUpEnv({"terminate_on_safety_limits": True})
    free = QubeSwingUpEnv()
    ending.reset(options=start)
    free.reset(options=start)
    _, r_end, terminated, _, _ = ending.step(np.ones(1, np.float32))
    _, r_free, free_terminated, _, _ = free.step(np.ones(1, np.float32))
    assert terminated and not free_terminated
    assert r_end == pytest.approx(r_free - ending.config.reward.termination_penalty, abs=1e-12)
    vec = QubeSwingUpVectorEnv(num_envs=2, config={"terminate_on_safety_limits": True})
    vec.reset(seed=0)
    vec.state = np.array([[limit - 1e-3, 0.0], [math.pi, math.pi], [3.0, 0.0], [0.0, 0.0]])
    _, rewards, terminated_vec, _, _ = vec.step(np.ones((2, 1), np.float32))
    assert terminated_vec.tolist() == [True, False]
    assert rewards[0] == pytest.approx(r_end, abs=1e-9) and rewards[1] > -1.0


@pytest.mark.parametrize("action", [1.5, -1.5])
def test_qube_safety_limits_terminate_on_out_of_band_action(action: float) -> None:
    env = QubeSwingUpEnv({"terminate_on_safety_limits": True})
    env.reset(options={"state": HANGING})
    _, _, terminated, _, info = env.step(np.array([action], np.float32))
    assert terminated and info["action_out_of_band"]
    assert abs(info["voltage_v"]) == 12.0  # still saturated
    env.reset(options={"state": HANGING})
    _, _, terminated, _, _ = env.step(np.array([1.0], np.float32))
    assert not terminated


def test_qube_out_of_band_action_does_not_terminate_in_sim() -> None:
    env = QubeSwingUpEnv()
    env.reset(options={"state": HANGING})
    _, _, terminated, _, info = env.step(np.array([1.5], np.float32))
    assert not terminated and info["action_out_of_band"]


@pytest.mark.parametrize(("env_id", "steps"), [(DQN_ID, 1000), (TRACKING_ID, 600)])
def test_motor_episodes_truncate_at_their_default_length(env_id: str, steps: int) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    for k in range(1, steps + 1):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (k == steps)


def test_motor_tracking_safety_limit_terminates_on_out_of_band_action() -> None:
    env = DCMotorTrackingEnv({"terminate_on_safety_limits": True})
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.array([1.5], np.float32))
    assert terminated and info["voltage_v"] == 12.0
    _, _, terminated, _, _ = env.step(np.array([1.0], np.float32))
    assert not terminated


def test_qube_reset_state_option() -> None:
    env = QubeSwingUpEnv()
    obs, info = env.reset(options={"state": (0.2, -0.1, 0.5, 1.0)})
    np.testing.assert_array_equal(info["state"], [0.2, -0.1, 0.5, 1.0])
    np.testing.assert_array_equal(obs, qube_observation(0.2, -0.1, 0.5, 1.0, env.config.observation))
    with pytest.raises(ValueError, match="4 finite numbers"):
        env.reset(options={"state": (0.0, math.nan, 0.0, 0.0)})


def test_qube_default_reset_is_near_hanging() -> None:
    env = QubeSwingUpEnv()
    for seed in range(20):
        _, info = env.reset(seed=seed)
        deviation = np.array(info["state"]) - np.array(HANGING)
        assert np.all(np.abs(deviation) <= env.config.initial_noise)


def test_qube_exploring_starts_spread_alpha_over_the_circle_and_leave_the_rest_as_it_was() -> None:
    plain = QubeSwingUpEnv({"initial_noise": 0.3})
    exploring = QubeSwingUpEnv({"initial_noise": 0.3, "exploring_starts": True})
    alphas = []
    for seed in range(200):
        _, a = plain.reset(seed=seed)
        _, b = exploring.reset(seed=seed)
        # θ and the rates are the draws a run without exploring starts makes, from the same seed
        np.testing.assert_array_equal(b["state"][[0, 2, 3]], a["state"][[0, 2, 3]])
        alphas.append(b["state"][1])
    alphas = np.array(alphas)
    assert np.all((alphas >= -math.pi) & (alphas < math.pi))
    # uniform over the circle: every quarter holds a fair share (200 draws, 50 expected per quarter)
    counts = np.histogram(alphas, bins=4, range=(-math.pi, math.pi))[0]
    assert counts.min() >= 30, counts
    vec = QubeSwingUpVectorEnv(num_envs=500, config={"exploring_starts": True})
    plain_vec = QubeSwingUpVectorEnv(num_envs=500)
    vec.reset(seed=3)
    plain_vec.reset(seed=3)
    assert np.histogram(vec.state[1], bins=4, range=(-math.pi, math.pi))[0].min() >= 90
    np.testing.assert_array_equal(vec.state[[0, 2, 3]], plain_vec.state[[0, 2, 3]])
    # a sub-env that ends is reset with exploring starts as well
    vec.steps[:] = vec.config.episode_steps - 1
    vec.step(np.zeros(500))
    assert np.histogram(vec.state[1], bins=4, range=(-math.pi, math.pi))[0].min() >= 90
    with pytest.raises(ConfigError, match="exploring_starts"):
        QubeSwingUpEnv({"exploring_starts": "yes"})


def test_qube_exploring_rates_draw_the_pendulum_rate_as_well_and_nothing_else_changes() -> None:
    rate = 10.0
    exploring = QubeSwingUpEnv({"exploring_starts": True})
    fast = QubeSwingUpEnv({"exploring_starts": True, "exploring_rate_rad_s": rate})
    rates = []
    for seed in range(200):
        _, a = exploring.reset(seed=seed)
        _, b = fast.reset(seed=seed)
        np.testing.assert_array_equal(b["state"][:3], a["state"][:3])  # θ, α, θ̇: the same draws
        rates.append(b["state"][3])
    rates = np.array(rates)
    assert np.all(np.abs(rates) <= rate) and rates.std() > rate / 3  # spread over ±rate, not ±noise
    vec = QubeSwingUpVectorEnv(num_envs=500, config={"exploring_starts": True, "exploring_rate_rad_s": rate})
    plain = QubeSwingUpVectorEnv(num_envs=500, config={"exploring_starts": True})
    vec.reset(seed=4)
    plain.reset(seed=4)
    np.testing.assert_array_equal(vec.state[:3], plain.state[:3])
    assert np.all(np.abs(vec.state[3]) <= rate) and vec.state[3].std() > rate / 3
    # without exploring starts the option draws nothing: the hanging start of every run
    np.testing.assert_array_equal(
        QubeSwingUpEnv({"exploring_rate_rad_s": rate}).reset(seed=1)[1]["state"],
        QubeSwingUpEnv().reset(seed=1)[1]["state"],
    )
    with pytest.raises(ConfigError, match="exploring_rate_rad_s"):
        QubeSwingUpEnv({"exploring_rate_rad_s": -1.0})


def test_qube_exploring_arm_starts_draw_the_arm_angle_and_rate_after_the_pendulum() -> None:
    arm, arm_rate = 2.0, 5.0
    config = {"exploring_starts": True, "exploring_rate_rad_s": 30.0}
    pendulum_only = QubeSwingUpEnv(config)
    with_arm = QubeSwingUpEnv({**config, "exploring_arm_rad": arm, "exploring_arm_rate_rad_s": arm_rate})
    starts = []
    for seed in range(200):
        _, a = pendulum_only.reset(seed=seed)
        _, b = with_arm.reset(seed=seed)
        np.testing.assert_array_equal(b["state"][[1, 3]], a["state"][[1, 3]])  # α, α̇: the same draws
        starts.append(b["state"])
    theta, theta_dot = np.array(starts)[:, 0], np.array(starts)[:, 2]
    assert np.all(np.abs(theta) <= arm) and theta.std() > arm / 3
    assert np.all(np.abs(theta_dot) <= arm_rate) and theta_dot.std() > arm_rate / 3
    vec_config = {**config, "exploring_arm_rad": arm, "exploring_arm_rate_rad_s": arm_rate}
    vec = QubeSwingUpVectorEnv(num_envs=500, config=vec_config)
    plain = QubeSwingUpVectorEnv(num_envs=500, config=config)
    vec.reset(seed=4)
    plain.reset(seed=4)
    np.testing.assert_array_equal(vec.state[[1, 3]], plain.state[[1, 3]])
    assert np.all(np.abs(vec.state[0]) <= arm) and vec.state[0].std() > arm / 3
    assert np.all(np.abs(vec.state[2]) <= arm_rate) and vec.state[2].std() > arm_rate / 3
    # without exploring starts the options draw nothing: the hanging start of every run
    np.testing.assert_array_equal(
        QubeSwingUpEnv({"exploring_arm_rad": arm, "exploring_arm_rate_rad_s": arm_rate}).reset(seed=1)[1]["state"],
        QubeSwingUpEnv().reset(seed=1)[1]["state"],
    )
    with pytest.raises(ConfigError, match="exploring_arm_rate_rad_s"):
        QubeSwingUpEnv({"exploring_arm_rate_rad_s": -1.0})
    with pytest.raises(ConfigError, match="below the arm limit"):  # a start beyond the limit is a run already over
        QubeSwingUpEnv({"exploring_arm_rad": 2.7})


def test_qube_exploring_fraction_starts_the_other_episodes_hanging() -> None:
    config = {"exploring_starts": True, "exploring_rate_rad_s": 30.0}
    noise = QubeSwingUpEnv().config.initial_noise
    single = np.array([QubeSwingUpEnv({**config, "exploring_fraction": 0.25}).reset(seed=seed)[1]["state"]
                       for seed in range(400)])  # fmt: skip
    vec = QubeSwingUpVectorEnv(num_envs=400, config={**config, "exploring_fraction": 0.25})
    vec.reset(seed=3)
    for states in (single, vec.state.T):
        hanging = np.all(np.abs(states - [0.0, math.pi, 0.0, 0.0]) <= noise, axis=1)
        assert 0.65 < hanging.mean() < 0.85  # three quarters start as evaluation does
        assert np.abs(states[~hanging, 3]).max() > 20.0  # the others explore, at the fast rates
    # 1 (the default) draws nothing more: the exploring run of a config without the option
    vec_all = QubeSwingUpVectorEnv(num_envs=400, config={**config, "exploring_fraction": 1.0})
    plain = QubeSwingUpVectorEnv(num_envs=400, config=config)
    vec_all.reset(seed=3)
    plain.reset(seed=3)
    np.testing.assert_array_equal(vec_all.state, plain.state)
    np.testing.assert_array_equal(QubeSwingUpEnv({**config, "exploring_fraction": 1.0}).reset(seed=2)[1]["state"],
                                  QubeSwingUpEnv(config).reset(seed=2)[1]["state"])  # fmt: skip
    for bad in (-0.1, 1.5, "half"):
        with pytest.raises(ConfigError, match="exploring_fraction"):
            QubeSwingUpEnv({**config, "exploring_fraction": bad})


# --- vector env ------------------------------------------------------------------------------------


def _scalar_envs(states: np.ndarray, config: dict | None = None) -> list[QubeSwingUpEnv]:
    envs = [QubeSwingUpEnv(config) for _ in range(states.shape[1])]
    for j, env in enumerate(envs):
        env.reset(options={"state": states[:, j]})
    return envs


def test_vector_env_matches_scalar_envs() -> None:
    n = 8
    vec = QubeSwingUpVectorEnv(num_envs=n)
    vec.reset(seed=0)
    rng = np.random.default_rng(1)
    states = rng.uniform(-1.0, 1.0, size=(4, n))
    states[1] += np.linspace(0.0, math.pi, n)  # from upright to hanging
    vec.state = states.copy()
    envs = _scalar_envs(states)
    for _ in range(300):
        actions = rng.uniform(-1.0, 1.0, size=(n, 1)).astype(np.float32)
        obs, reward, terminated, truncated, info = vec.step(actions)
        assert obs.shape == (n, 6) and obs in vec.observation_space
        assert "final_obs" not in info
        for j, env in enumerate(envs):
            s_obs, s_reward, s_terminated, s_truncated, _ = env.step(actions[j])
            np.testing.assert_allclose(vec.state[:, j], env.state, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(obs[j], s_obs, atol=1e-6)
            assert reward[j] == pytest.approx(s_reward, rel=1e-9, abs=1e-9)
            assert (terminated[j], truncated[j]) == (s_terminated, s_truncated)


def test_vector_env_same_step_autoreset_returns_final_obs_on_truncation() -> None:
    n, episode = 8, 5
    config = {"episode_steps": episode}
    vec = QubeSwingUpVectorEnv(num_envs=n, config=config)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    vec.reset(seed=0)
    states = vec.state.copy()
    envs = _scalar_envs(states, config)
    actions = np.full((n, 1), 0.5, np.float32)
    for k in range(1, episode + 1):
        obs, reward, terminated, truncated, info = vec.step(actions)
        scalar = [env.step(actions[j]) for j, env in enumerate(envs)]
        assert not np.any(terminated)
        if k < episode:
            assert not np.any(truncated) and "final_obs" not in info
    assert np.all(truncated)
    assert np.all(info["_final_obs"])
    for j in range(n):
        np.testing.assert_allclose(info["final_obs"][j], scalar[j][0], atol=1e-6)
        assert reward[j] == pytest.approx(scalar[j][1], rel=1e-9)
        assert scalar[j][3]  # the scalar env truncated on the same step
    # The returned observation opens the next episode: back near hanging, at rest within the noise.
    assert not np.allclose(obs, info["final_obs"])
    assert np.all(obs[:, 3] < -0.99)
    np.testing.assert_array_equal(vec.steps, 0)
    for k in range(1, episode + 1):
        _, _, _, truncated, _ = vec.step(actions)
        assert np.all(truncated) == (k == episode)


def test_vector_env_autoresets_only_the_ended_sub_envs() -> None:
    n = 4
    vec = QubeSwingUpVectorEnv(num_envs=n, config={"terminate_on_safety_limits": True})
    vec.reset(seed=0)
    states = vec.state.copy()
    envs = _scalar_envs(states, {"terminate_on_safety_limits": True})
    actions = np.array([[1.5], [0.2], [-0.3], [0.0]], np.float32)
    obs, _, terminated, truncated, info = vec.step(actions)
    np.testing.assert_array_equal(terminated, [True, False, False, False])
    assert not np.any(truncated)
    np.testing.assert_array_equal(info["_final_obs"], [True, False, False, False])
    s_obs = [env.step(actions[j])[0] for j, env in enumerate(envs)]
    np.testing.assert_allclose(info["final_obs"][0], s_obs[0], atol=1e-6)
    for j in range(1, n):
        np.testing.assert_allclose(obs[j], s_obs[j], atol=1e-6)
    assert vec.steps.tolist() == [0, 1, 1, 1]


@pytest.mark.parametrize("num_envs", [0, -1, 2.0, True])
def test_vector_env_rejects_bad_num_envs(num_envs: object) -> None:
    with pytest.raises(ConfigError, match="num_envs"):
        QubeSwingUpVectorEnv(num_envs=num_envs)  # type: ignore[arg-type]


def test_the_plant_can_be_a_mapping_of_parameters_on_top_of_a_named_profile() -> None:
    import dataclasses

    from rl_hil.plants.qube import COURSEWARE

    env = QubeSwingUpEnv({"plant": {"profile": "courseware", "motor_resistance_ohm": 8.36, "name": "identified"}})
    assert env.config.parameters == dataclasses.replace(COURSEWARE, motor_resistance_ohm=8.36, name="identified")
    # A full parameter set (an export's resolved env config, rl-hil identify's "plant") comes back as it was.
    full = dataclasses.asdict(env.config.parameters)
    assert QubeSwingUpEnv({"plant": full}).config.parameters == env.config.parameters
    # A name that is a profile's means that profile's values, not the tutorial's renamed.
    assert QubeSwingUpEnv({"plant": {"name": "courseware"}}).config.parameters == COURSEWARE
    with pytest.raises(ConfigError, match=r"QubeEnvConfig.plant: QubeParameters has no field\(s\) \['motor_ohm'\]"):
        QubeSwingUpEnv({"plant": {"motor_ohm": 8.4}})
    with pytest.raises(ConfigError, match="QubeEnvConfig.plant: unknown QUBE profile 'lab'"):
        QubeSwingUpEnv({"plant": {"profile": "lab"}})
    with pytest.raises(ConfigError, match="QubeParameters.motor_resistance_ohm"):
        QubeSwingUpEnv({"plant": {"motor_resistance_ohm": -1.0}})


# -- actuator effects: transport delay, dead zone, Coulomb friction ---------------------------------

EFFECTS = {"transport_delay_s": 0.03, "dead_zone_v": 0.3, "coulomb_friction_nm": 0.002}


def _voltage_rollout(config: dict, commands: list[float], start=(0.01, math.pi - 0.1, 0.0, 0.0)) -> np.ndarray:
    env = QubeSwingUpEnv(config)
    env.reset(options={"state": start})
    states = [env.state]
    for volts in commands:
        env.step([volts / 12.0])
        states.append(env.state)
    return np.array(states)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("transport_delay_s", -0.01),
        ("transport_delay_s", 0.0155),
        ("dead_zone_v", -0.1),
        ("coulomb_friction_nm", -1e-3),
    ],
)
def test_actuator_effects_reject_bad_values(field, value):
    with pytest.raises(ConfigError, match=field):
        QubeSwingUpEnv({field: value})


def test_a_delay_of_whole_periods_is_the_plain_plant_fed_zeros_first():
    rng = np.random.default_rng(3)
    commands = list(rng.uniform(-12.0, 12.0, 60))
    delayed = _voltage_rollout({"transport_delay_s": 0.03}, commands)
    plain = _voltage_rollout({}, [0.0, 0.0, 0.0, *commands[:-3]])
    np.testing.assert_array_equal(delayed, plain)  # same arithmetic, bit for bit


def test_zero_effects_keep_the_plain_integrator():
    commands = list(np.random.default_rng(4).uniform(-12.0, 12.0, 40))
    explicit = _voltage_rollout({"transport_delay_s": 0.0, "dead_zone_v": 0.0, "coulomb_friction_nm": 0.0}, commands)
    np.testing.assert_array_equal(explicit, _voltage_rollout({}, commands))


def test_a_command_inside_the_dead_zone_does_nothing():
    at_rest = (0.0, math.pi, 0.0, 0.0)
    states = _voltage_rollout({"dead_zone_v": 0.3}, [0.29] * 50, start=at_rest)
    np.testing.assert_allclose(states[-1], at_rest, atol=1e-12)  # sin(π) is 1e-16, not 0
    assert abs(_voltage_rollout({}, [0.29] * 50, start=at_rest)[-1][0]) > 1e-3  # the plain plant moves


def test_the_vector_env_applies_the_same_effects_with_a_sub_period_delay():
    config = {**EFFECTS, "transport_delay_s": 0.015}
    commands = np.random.default_rng(5).uniform(-12.0, 12.0, 80)
    venv = QubeSwingUpVectorEnv(3, config)
    venv.reset(seed=0)
    start = np.array([0.01, math.pi - 0.1, 0.0, 0.0])
    venv.state[:] = start[:, None]
    scalar = _voltage_rollout(config, list(commands), start=tuple(start))
    for k, volts in enumerate(commands):
        venv.step(np.full(3, volts / 12.0))
        np.testing.assert_allclose(venv.state, np.repeat(scalar[k + 1][:, None], 3, axis=1), atol=1e-9)


def test_the_vector_env_clears_the_commands_in_flight_of_an_env_that_resets():
    venv = QubeSwingUpVectorEnv(2, {**EFFECTS, "episode_steps": 5})
    venv.reset(seed=1)
    for _ in range(5):  # the fifth step truncates both and resets them in the same step
        venv.step(np.ones(2))
    assert np.all(venv._actuator.history == 0.0)


def _board_vs_env(board_effects: dict, env_effects: dict) -> float:
    """Max |angle| difference over 2 s between the virtual board (true state, no encoder noise) and
    the env, both fed the same random commands."""
    import dataclasses

    from rl_hil.board.virtual_qube import RealStyleConfig, VirtualQubeConfig
    from rl_hil.hal.device import DeviceConfig, create_device

    start = (0.01, math.pi - 0.1, 0.0, 0.0)
    board = VirtualQubeConfig(
        real_style=RealStyleConfig(enabled=True, profile="tutorial", encoder_noise_counts=0.0, **board_effects),
        state_rate_hz=100.0,
        initial_state=start,
        seed=0,
    )
    device = create_device(
        DeviceConfig(backend="sim", voltage_limit_v=12.0, sim={**dataclasses.asdict(board), "step_s": 0.01})
    )
    env = QubeSwingUpEnv({"plant": "tutorial", **env_effects})
    env.reset(options={"state": start})
    rng = np.random.default_rng(0)
    worst = 0.0
    device.open()
    try:
        device.enable()
        for k in range(200):
            device.read()
            worst = max(worst, float(np.abs(np.array(device.device.state[:2]) - np.array(env.state[:2])).max()))
            volts = float(rng.uniform(-12.0, 12.0)) if k % 20 < 10 else 0.5
            device.write_voltage(volts)
            env.step([volts / 12.0])
    finally:
        device.close()
    return worst


def test_the_env_with_the_boards_effects_tracks_the_real_style_board():
    """The training env's effects are the board's: with them the env follows the board as closely as
    the plain env follows the plain board (the HAL's timing adds a little), without one it does not."""
    none = {"transport_delay_s": 0.0, "dead_zone_v": 0.0, "coulomb_friction_nm": 0.0}
    baseline = _board_vs_env(none, none)
    matched = _board_vs_env(EFFECTS, EFFECTS)
    assert matched < 1.5 * baseline + 0.005
    for missing in EFFECTS:
        assert _board_vs_env(EFFECTS, {**EFFECTS, missing: 0.0}) > 5 * matched, missing
