"""The lockstep loop (rl_hil.loop.lockstep): the shipped policy swings up on the board it trained against
and not on the real-style one, the bag holds every sample, command and detail in order, exploration
moves the requested voltage but never the logged actor output, cutoffs and device faults end at 0 V,
and the metrics from arrays mean what their docstring says. Each test runs in about a second."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import rl_hil.loop.lockstep as lockstep
from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil.envs.qube import QubeRewardWeights, qube_reward
from rl_hil.loop.lockstep import CUTOFF_TAIL_S, EPISODE_GAP_S, LockstepConfig, episode_metrics, run_episodes
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.safety.cutoffs import SafetyLimits, cutoff_code

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "models" / "ddpg_qube" / "policy.npz"
RATE_HZ = 100.0


def config(**fields) -> LockstepConfig:
    return from_mapping(LockstepConfig, {"policy_file": str(POLICY), **fields})


class Recorder:
    """Keeps what run_episodes records (the LoopBagWriter methods)."""

    def __init__(self) -> None:
        self.samples, self.commands, self.details, self.diagnostics = [], [], [], []

    def write_sample(self, sample, bag_time_ns):
        self.samples.append((sample, bag_time_ns))

    def write_command(self, stamp_ns, volts, bag_time_ns):
        self.commands.append((stamp_ns, volts, bag_time_ns))

    def write_detail(self, stamp_ns, raw_action, requested_v, command_v, code, bag_time_ns):
        self.details.append((stamp_ns, raw_action, requested_v, command_v, code, bag_time_ns))

    def write_diagnostics(self, name, level, message, values, bag_time_ns):
        self.diagnostics.append((name, level, message, dict(values), bag_time_ns))


@pytest.fixture(scope="module")
def runtime() -> PolicyRuntime:
    return PolicyRuntime.load(POLICY, control_rate_hz=RATE_HZ)


# -- sim-to-real gap ---------------------------------------------------------------------------------


def test_shipped_policy_swings_up_on_the_tutorial_board_and_not_on_the_real_style_one():
    tutorial = run_episodes(config(), episodes=2, episode_s=5.0, seed=0)
    real = run_episodes(config(device={"real_style": {"enabled": True}}), episodes=2, episode_s=5.0, seed=0)
    print("\ntutorial:", [(r.time_to_upright_s, round(r.upright_fraction, 3)) for r in tutorial])
    print("real-style:", [(r.time_to_upright_s, round(r.upright_fraction, 3)) for r in real])
    for result in tutorial:
        assert result.cutoff is None and result.steps == 500
        assert result.time_to_upright_s is not None and result.time_to_upright_s < 4.0
        assert result.held_to_end and result.upright_fraction > 0.4
    tutorial_fraction = np.mean([r.upright_fraction for r in tutorial])
    real_fraction = np.mean([r.upright_fraction for r in real])
    assert real_fraction < 0.5 * tutorial_fraction
    assert not any(r.held_to_end for r in real)
    assert np.mean([r.episode_return for r in real]) < np.mean([r.episode_return for r in tutorial])


def test_same_seed_same_run_and_other_seeds_other_starts():
    cfg = config(exploration_std_v=0.5, device={"real_style": {"enabled": True}})
    first, again = Recorder(), Recorder()
    a = run_episodes(cfg, 2, 0.5, seed=4, recorder=first)
    b = run_episodes(cfg, 2, 0.5, seed=4, recorder=again)
    assert a == b
    assert [d[:5] for d in first.details] == [d[:5] for d in again.details]
    c = run_episodes(cfg, 2, 0.5, seed=5)
    assert c[0].initial_state != a[0].initial_state
    for result in a:  # hanging at rest plus at most initial_noise on each entry
        theta, alpha, theta_dot, alpha_dot = result.initial_state
        assert max(abs(theta), abs(alpha - math.pi), abs(theta_dot), abs(alpha_dot)) <= 0.05


# -- the bag -------------------------------------------------------------------------------------------


def test_bag_holds_every_sample_command_and_detail_in_order(tmp_path, runtime):
    from rl_hil.bag.reader import message_counts
    from rl_hil.data.loop_bag import read_loop_bag
    from rl_hil.loop.report import count_checks, record_from_bag

    bag = tmp_path / "bag"
    results = run_episodes(config(), episodes=3, episode_s=1.0, seed=2, bag_path=bag)
    steps = sum(r.steps for r in results)
    assert steps == 300
    counts = message_counts(bag)
    assert counts["/joint_states"] == counts["/voltage_command"] == counts["/policy/detail"] == steps
    log = read_loop_bag(bag)
    assert not any(log.sample_problem)
    # stamps and sequences increase across the whole bag; episodes are apart by >= EPISODE_GAP_S
    assert np.all(np.diff(log.sample_stamp_ns) > 0) and np.all(np.diff(log.sample_sequence) > 0)
    for before, after in zip(results, results[1:]):
        assert after.first_stamp_ns - before.last_stamp_ns >= EPISODE_GAP_S * 1e9
    for result in results:
        inside = (log.sample_stamp_ns >= result.first_stamp_ns) & (log.sample_stamp_ns <= result.last_stamp_ns)
        assert inside.sum() == result.steps
        assert np.all(np.diff(log.sample_stamp_ns[inside]) == 10_000_000)  # every period, on the ns grid
        assert np.all(np.diff(log.sample_sequence[inside]) == 1)
    # one command and one detail per sample, with its stamp, in loop order (bag time)
    assert np.array_equal(log.command_stamp_ns, log.sample_stamp_ns)
    assert np.array_equal(log.detail_sample_stamps_ns(), log.sample_stamp_ns)
    assert np.all(log.sample_bag_ns < log.command_bag_ns) and np.all(log.command_bag_ns < log.detail_bag_ns)
    assert np.array_equal(log.command_v, log.detail_command_v)
    assert np.all(log.detail_cutoff_code == 0)
    # the logged raw action is the actor's output on the logged state (what replay recomputes)
    for k in range(0, steps, 37):
        assert log.detail_raw_action[k] == runtime.act(*log.sample_states[k])[0]
    # the nodes' published counters on diagnostics match the bag (as for a bringup run)
    record, diagnostics, malformed = record_from_bag(bag)
    assert not any(malformed.values()), malformed
    ok, lines = count_checks(counts, diagnostics)
    assert ok, lines


# -- exploration -----------------------------------------------------------------------------------------


def test_exploration_moves_requested_volts_not_the_logged_actor_output(runtime):
    quiet, noisy = Recorder(), Recorder()
    run_episodes(config(), 1, 1.0, seed=1, recorder=quiet)
    run_episodes(config(exploration_std_v=1.0, exploration_max_v=2.0), 1, 1.0, seed=1, recorder=noisy)
    for (_, raw, requested, commanded, code, _), _ in zip(quiet.details, quiet.samples, strict=True):
        assert requested == pytest.approx(12.0 * raw, abs=1e-12) and commanded == requested and code == 0
    noise = []
    for (_, raw, requested, commanded, code, _), (sample, _) in zip(noisy.details, noisy.samples, strict=True):
        assert raw == runtime.act(*sample.state)[0]  # the actor's own output on that sample
        noise.append(requested - runtime.act(*sample.state)[1])
        assert commanded == min(max(requested, -12.0), 12.0) and code == 0
    noise = np.array(noise)
    assert np.all(np.abs(noise) <= 2.0) and np.std(noise) > 0.3
    assert quiet.details[0][1] == noisy.details[0][1]  # same start, same first actor output


def test_exploration_at_saturation_is_clamped_not_cut_off_and_the_band_still_judges_the_actor():
    # The shipped actor saturates at ±12 V at once: noise pushing outward is clamped, not a cutoff.
    recorder = Recorder()
    (result,) = run_episodes(config(exploration_std_v=1.0), 1, 2.0, seed=0, recorder=recorder)
    assert result.cutoff is None
    beyond = [d for d in recorder.details if abs(d[2]) > 12.0]
    assert beyond and all(abs(d[3]) == 12.0 for d in beyond)  # asked beyond ±12 V, sent ±12 V
    # The band judges the actor's own volts: a band below the actor's first push still cuts off,
    # with exploration on or off, on the same sample.
    quiet, noisy = Recorder(), Recorder()
    band = {"voltage_band_v": 11.0}
    (off,) = run_episodes(config(safety=band), 1, 1.0, seed=0, recorder=quiet)
    (on,) = run_episodes(config(safety=band, exploration_std_v=1.0), 1, 1.0, seed=0, recorder=noisy)
    assert off.cutoff == on.cutoff == "voltage_band"
    first = [next(i for i, d in enumerate(r.details) if d[4]) for r in (quiet, noisy)]
    assert first[0] == first[1]


# -- cutoffs and faults: 0 V ---------------------------------------------------------------------------------


@pytest.fixture
def devices(monkeypatch):
    """The sim devices run_episodes makes (their board models stay inspectable after close)."""
    made = []
    create = lockstep.create_device

    def keep(device_config):
        device = create(device_config)
        made.append(device)
        return device

    monkeypatch.setattr(lockstep, "create_device", keep)
    return made


def test_arm_limit_cutoff_latches_zeroes_and_ends_the_episode_after_the_tail(devices):
    recorder = Recorder()
    cfg = config(safety={"arm_limit_deg": 20.0})
    (result,) = run_episodes(cfg, 1, 5.0, seed=0, recorder=recorder)
    assert result.cutoff == "arm_limit" and not result.held_to_end
    codes = [d[4] for d in recorder.details]
    latched_at = codes.index(cutoff_code("arm_limit"))
    assert latched_at > 0 and any(d[3] != 0.0 for d in recorder.details[:latched_at])
    assert result.steps == latched_at + 1 + round(CUTOFF_TAIL_S * RATE_HZ) == len(recorder.details)
    assert all(code == cutoff_code("arm_limit") for code in codes[latched_at:])
    assert all(volts == 0.0 for _, volts, _ in recorder.commands[latched_at:])
    assert abs(recorder.samples[latched_at][0].arm_angle_rad) > math.radians(20.0)
    errors = [d for d in recorder.diagnostics if d[1] == lockstep.DIAGNOSTIC_ERROR and d[0] == "lockstep/policy_node"]
    assert errors and errors[0][3]["latched_reason"] == "arm_limit"
    (device,) = devices
    assert not device.is_open and not device.device.amplifier_on  # closed: 0 V, amplifier off


def test_a_start_beyond_the_arm_limit_never_gets_voltage():
    recorder = Recorder()
    start = [(math.radians(151.0), math.pi, 0.0, 0.0), (0.0, math.pi, 0.0, 0.0)]
    first, second = run_episodes(config(), 2, 1.0, seed=0, initial_states=start, recorder=recorder)
    assert first.cutoff == "arm_limit" and first.steps == 1 + round(CUTOFF_TAIL_S * RATE_HZ)
    assert all(volts == 0.0 for _, volts, _ in recorder.commands[: first.steps])
    assert second.cutoff is None and second.initial_state == start[1]  # a fresh monitor per episode


def test_a_device_fault_ends_the_episode_at_zero_volts(devices):
    cfg = config(device={"faults": {"bus_off_after_s": 0.5}})
    (result,) = run_episodes(cfg, 1, 2.0, seed=0)
    assert result.device_fault is not None and "DeviceTimeoutError" in result.device_fault
    assert 0 < result.steps < 200
    (device,) = devices
    assert not device.is_open  # closed (0 V commanded; the bus is off, so the board's watchdog acts)


# -- metrics from arrays ---------------------------------------------------------------------------


def test_episode_metrics_definitions():
    t = np.arange(300) * 0.01 + 7.0  # any origin
    states = np.zeros((300, 4))
    states[:, 1] = np.where(np.arange(300) < 100, math.pi, 0.05)  # upright from sample 100 (1.00 s)
    states[:, 0] = np.linspace(0.0, 1.0, 300)
    volts = np.full(300, 2.0)
    result = episode_metrics(t, states, volts)
    assert result.time_to_upright_s == pytest.approx(1.0)
    assert result.upright_fraction == pytest.approx(200 / 300)
    assert result.max_abs_theta_deg == pytest.approx(math.degrees(1.0))
    assert result.held_to_end and result.cutoff is None and result.steps == 300
    weights = QubeRewardWeights()
    expected = sum(float(qube_reward(*states[k + 1], volts[k], weights)) for k in range(299))
    assert result.episode_return == pytest.approx(expected)
    assert not episode_metrics(t, states, volts, cutoff="arm_limit").held_to_end
    beyond = states.copy()
    beyond[-5:, 0] = math.radians(151.0)
    assert not episode_metrics(t, beyond, volts).held_to_end  # upright, but the arm is past its limit
    short = states.copy()
    short[-1, 1] = math.pi / 2  # falls at the very end
    assert not episode_metrics(t, short, volts).held_to_end
    late = states.copy()
    late[:250, 1] = math.pi  # upright only for the last 0.5 s: shorter than the 1 s hold
    assert not episode_metrics(t, late, volts).held_to_end
    never = episode_metrics(t, np.tile([0.0, math.pi, 0.0, 0.0], (300, 1)), volts)
    assert never.time_to_upright_s is None and never.upright_fraction == 0.0
    with pytest.raises(ValueError, match="differ in length"):
        episode_metrics(t, states[:-1], volts)


# -- configuration ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: run_episodes(config(), 0, 1.0, 0), "episodes must be an integer >= 1"),
        (lambda: run_episodes(config(), 1, -1.0, 0), "episode_s must be a finite time > 0"),
        (lambda: run_episodes(config(), 1, 1.0, -3), "seed must be an integer >= 0"),
        (lambda: run_episodes(config(), 2, 1.0, 0, initial_states=[(0.0, 3.0, 0.0, 0.0)]), "initial_states must be 2"),
        (lambda: run_episodes(config(), 1, 1.0, 0, bag_path="x", recorder=Recorder()), "not both"),
        (lambda: run_episodes(config(safety={"saturation_v": 13.0}), 1, 1.0, 0), "saturation_v 13.0 V exceeds"),
        (lambda: config(exploration_std_v=-1.0), "LockstepConfig.exploration_std_v must be >= 0"),
        (lambda: config(device={"plant": "motor"}), "must be 'pendulum'"),
        (lambda: config(device={"profile": "nope"}), "profile"),
        (lambda: run_episodes(config(control_rate_hz=50.0), 1, 1.0, 0), "does not match control_rate_hz"),
    ],
)
def test_bad_configuration_is_refused_with_a_clear_message(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_the_config_is_a_typed_dataclass_with_nested_sections():
    cfg = config(device={"real_style": {"enabled": True, "dead_zone_v": 0.5}}, safety={"voltage_band_v": 14.0})
    assert cfg.device.real_style.enabled and cfg.device.real_style.dead_zone_v == 0.5
    assert cfg.safety == dataclasses.replace(SafetyLimits(), voltage_band_v=14.0)
    with pytest.raises(ConfigError, match="no field"):
        config(nope=1)
