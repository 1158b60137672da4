"""rl_hil.sim2real.identification: the plant, arm friction, dead zone and delay fitted to logged runs come back
as the board that produced them (real-style and plain); the board and the fit share one actuator
model; bad logs and options are refused with a message."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_loop_bag import POLICY, lockstep_bag

from rl_hil.board.virtual_qube import RealStyleConfig, VirtualQubeConfig
from rl_hil.cli import main
from rl_hil.config.checks import ConfigError
from rl_hil.data.dataset import build_dataset
from rl_hil.envs.qube import QubeSwingUpEnv
from rl_hil.plants.actuator import coulomb_friction_volts, dead_zone
from rl_hil.plants.qube import COURSEWARE, TUTORIAL, QubeParameters
from rl_hil.sim2real.identification import (
    FITTED_PARAMETERS,
    Identification,
    IdentificationError,
    IdentificationOptions,
    format_identification,
    identify,
    identify_dataset,
)

REAL_STYLE = RealStyleConfig(enabled=True)  # courseware plant, 2 mN·m friction, 0.3 V dead zone, 0.5-count noise, 20 ms
FAST = IdentificationOptions(
    delay_steps=(0, 1, 2, 3), refine_delay=False, start_profiles=("tutorial",),
    max_windows=100, screening_windows=30, search_windows=40, screening_evaluations=15, max_evaluations=40,
)  # fmt: skip
"""Fewer windows, delays, starts and evaluations than the defaults, to keep the tests short: every fit
starts from the tutorial profile, also the one of the courseware-based board (the harder start). The
screening fits stop after 15 evaluations: enough to tell the right delay from the others, and the final
fit takes it from there (with 25 the fitted values were the same within 0.1 %)."""
HALF_PERIOD = RealStyleConfig(enabled=True, transport_delay_s=0.015)
"""A delay between two whole periods: only the sub-step search finds it."""


def _per_gravity(params: QubeParameters) -> dict[str, float]:
    """The lumped coefficients up to the common scale that the dynamics cannot see."""
    k = params.constants()
    return {name: getattr(k, name) / k.gravity_torque for name in k._fields}


def _log_explored_runs(path: Path, real_style: RealStyleConfig) -> Path:
    """One minute of explored runs on a board (6 episodes of 10 s, exploration σ = 1 V) into ``path``."""
    lockstep_bag(
        path, episodes=6, episode_s=10.0, seed=3, exploration_std_v=1.0, device=VirtualQubeConfig(real_style=real_style)
    )
    return path


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The logs of the real-style and the plain board, shared by the module's fits."""
    root = tmp_path_factory.mktemp("identify")
    return {name: _log_explored_runs(root / name, real_style) for name, real_style in
            (("real_style", REAL_STYLE), ("plain", RealStyleConfig()))}  # fmt: skip


@pytest.fixture(scope="module")
def fits(logged: dict[str, Path]) -> dict[str, Identification]:
    return {name: identify_dataset(build_dataset([logged[name]], POLICY)[0], FAST) for name in ("real_style", "plain")}


@pytest.mark.slow  # its own 15 ms board's logs and fit (~40 s): out of make test, run with RUN_SLOW=1
def test_the_sub_step_delay_search_finds_a_delay_between_whole_periods(tmp_path: Path) -> None:
    dataset, _ = build_dataset([_log_explored_runs(tmp_path / "half_period", HALF_PERIOD)], POLICY)
    options = dataclasses.replace(FAST, refine_delay=True, delay_steps=(1, 2))
    result = identify_dataset(dataset, options)
    assert result.transport_delay_s == pytest.approx(HALF_PERIOD.transport_delay_s, abs=1.01e-3)
    assert result.rms_counts < 1.0
    searched = [c.delay_substeps for c in result.candidates if c.windows == options.search_windows]
    assert len(searched) >= 3 and len(set(searched)) == len(searched)  # climbed, each delay fitted once
    fitted, truth = _per_gravity(result.params), _per_gravity(COURSEWARE)
    for name in truth:
        assert fitted[name] == pytest.approx(truth[name], rel=0.05), name


def test_the_fit_recovers_the_real_style_board(fits: dict[str, Identification]) -> None:
    result = fits["real_style"]
    fitted, truth = _per_gravity(result.params), _per_gravity(COURSEWARE)
    for name in truth:
        assert fitted[name] == pytest.approx(truth[name], rel=0.04), name
    assert result.coulomb_friction_nm == pytest.approx(REAL_STYLE.coulomb_friction_nm, rel=0.15)
    assert result.dead_zone_v == pytest.approx(REAL_STYLE.dead_zone_v, abs=0.06)
    assert result.transport_delay_s == pytest.approx(REAL_STYLE.transport_delay_s, abs=1e-9)
    # At the encoders' quantization and noise: the model explains the logs.
    assert result.rms_counts < 1.0
    # Each fitted value comes with its standard error, and the board's value lies within 3 of them.
    assert set(result.log_std) == {*FITTED_PARAMETERS, "coulomb_friction_nm", "dead_zone_v"}
    assert all(0.0 < sigma < 1.0 for sigma in result.log_std.values())
    for name in FITTED_PARAMETERS:
        error = math.log(getattr(result.params, name) / getattr(COURSEWARE, name))
        assert abs(error) <= 3 * result.log_std[name], (name, error, result.log_std[name])
    assert (
        abs(math.log(result.coulomb_friction_nm / REAL_STYLE.coulomb_friction_nm))
        <= 3 * result.log_std["coulomb_friction_nm"]
    )
    # The whole-period screening saw a much worse fit at every other delay.
    screened = {c.delay_substeps: c.rms_counts for c in result.candidates if c.windows == FAST.screening_windows}
    assert all(rms > 2 * result.rms_counts for delay, rms in screened.items() if delay != 20)
    text = format_identification(result)
    assert all(name in text for name in FITTED_PARAMETERS) and "transport_delay_s" in text
    # Its env_config (also in the JSON) is a simulation of the rig: plant and actuator effects.
    env_config = json.loads(json.dumps(result.as_dict()["env_config"]))
    simulated = QubeSwingUpEnv(env_config).config
    assert simulated.parameters == result.params
    assert simulated.delay_substeps == 20
    assert (simulated.dead_zone_v, simulated.coulomb_friction_nm) == (result.dead_zone_v, result.coulomb_friction_nm)


def test_a_rig_whose_pendulum_is_heavier_than_its_profiles_is_fitted_through_its_arm_mass(tmp_path: Path) -> None:
    """The pendulum mass is not fitted; the arm mass (fitted) carries the inertia ratio it moves, so
    the dynamics' ratios come back though no profile has the rig's masses."""
    heavier = {"pendulum_mass_kg": 0.0276, "pendulum_length_m": 0.1071, "motor_resistance_ohm": 26.04}
    rig = RealStyleConfig(enabled=True, profile="tutorial", parameters=heavier, transport_delay_s=0.01)
    result = identify_dataset(build_dataset([_log_explored_runs(tmp_path / "bag", rig)], POLICY)[0], FAST)
    fitted, truth = _per_gravity(result.params), _per_gravity(rig.plant_parameters)
    for name in truth:  # without the arm mass fitted the coupling came back 7 % off (docs/finetune.md)
        assert fitted[name] == pytest.approx(truth[name], rel=0.04), name
    assert result.rms_counts < 1.0


def test_the_fit_of_a_plain_board_finds_the_tutorial_plant_and_no_actuator_effects(
    fits: dict[str, Identification],
) -> None:
    result = fits["plain"]
    fitted, truth = _per_gravity(result.params), _per_gravity(TUTORIAL)
    for name in truth:
        assert fitted[name] == pytest.approx(truth[name], rel=0.04, abs=1e-4), name
    assert result.transport_delay_s == 0.0
    assert result.coulomb_friction_nm < 2e-4 and result.dead_zone_v < 0.03
    assert result.rms_counts < 0.6  # quantization only: no encoder noise on this board
    payload = result.as_dict()
    assert set(payload["parameters"]) == set(FITTED_PARAMETERS)
    assert payload["parameters"]["motor_resistance_ohm"]["fitted"] == result.params.motor_resistance_ohm
    # The identified plant is an env config a run can train or validate on.
    plant = json.loads(json.dumps(payload["plant"]))
    assert QubeSwingUpEnv({"plant": plant}).config.parameters == result.params


def test_rl_hil_identify_prints_the_fit_and_writes_json(logged: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "identified" / "identification.json"
    quick = ["--horizon-steps", "10", "--max-windows", "60", "--delay-steps", "2"]
    assert main(["identify", str(logged["real_style"]), "--policy", str(POLICY), "--out", str(out.parent), *quick]) == 0
    printed = capsys.readouterr().out
    assert "dead_zone_v" in printed and str(out) in printed
    payload = json.loads(out.read_text())
    assert payload["transport_delay_s"] == pytest.approx(0.02)
    assert payload["bags"] == [str(logged["real_style"])] and payload["candidates"]


def test_rl_hil_identify_refuses_a_bag_that_is_not_a_loop_bag(tmp_path: Path, capsys) -> None:
    (tmp_path / "empty").mkdir()
    assert main(["identify", str(tmp_path / "empty"), "--policy", str(POLICY)]) == 2
    assert "rl-hil identify:" in capsys.readouterr().err


def _synthetic(samples: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    states = np.zeros((samples, 4))
    states[:, 0] = np.cumsum(rng.normal(0, 0.01, samples))
    states[:, 1] = math.pi + 0.1 * np.sin(np.arange(samples) * 0.1)
    return states, rng.uniform(-5, 5, samples), np.zeros(samples, dtype=int)


def test_logs_without_enough_windows_are_refused_with_what_to_do() -> None:
    states, volts, episodes = _synthetic(samples=60)
    with pytest.raises(IdentificationError, match="windows .* log longer runs"):
        identify(states, volts, episodes, 0.01)
    # Many short episodes are no better: a window never crosses an episode boundary.
    states, volts, _ = _synthetic(samples=400)
    with pytest.raises(IdentificationError, match="windows"):
        identify(states, volts, np.arange(400) // 20, 0.01)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda s, v, e: (s[:, :1], v, e), "shape"),
        (lambda s, v, e: (s, v[:-1], e), "one row per sample"),
        (lambda s, v, e: (np.where(np.arange(len(s))[:, None] == 5, np.nan, s), v, e), "finite"),
        (lambda s, v, e: (s, np.where(np.arange(len(v)) == 7, np.inf, v), e), "finite"),
    ],
)
def test_malformed_logs_are_refused(edit, match: str) -> None:
    with pytest.raises(IdentificationError, match=match):
        identify(*edit(*_synthetic()), 0.01)


def test_a_bad_sample_time_is_refused() -> None:
    with pytest.raises(IdentificationError, match="sample_time_s"):
        identify(*_synthetic(), 0.0)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"delay_steps": ()}, "delay_steps"),
        ({"delay_steps": (1, -1)}, "delay_steps"),
        ({"start_profiles": ("lab",)}, "unknown QUBE profile"),
        ({"horizon_steps": 0}, "horizon_steps"),
        ({"max_windows": 5}, "max_windows"),
    ],
)
def test_bad_options_name_the_field(change: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        dataclasses.replace(IdentificationOptions(), **change)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-15.0, 15.0, allow_nan=False),
    st.floats(0.0, 1.0, allow_nan=False),
    st.floats(-50.0, 50.0, allow_nan=False),
)
def test_the_boards_scalar_actuator_path_and_the_fits_array_path_agree(volts: float, zone: float, rate: float) -> None:
    scalar = dead_zone(volts, zone)
    array = dead_zone(np.array([volts]), zone)
    assert array[0] == scalar
    assert abs(scalar) <= abs(volts) and (scalar == 0.0 or math.copysign(1.0, scalar) == math.copysign(1.0, volts))
    friction = coulomb_friction_volts(rate, 0.002, 0.005)
    assert coulomb_friction_volts(np.array([rate]), 0.002, 0.005)[0] == pytest.approx(friction, rel=1e-15, abs=1e-300)
    assert abs(friction) <= 0.002 / 0.005 and (friction == 0.0 or (friction > 0) == (rate > 0))


def test_no_delay_a_fit_can_try_reaches_a_command_of_another_episode() -> None:
    from rl_hil.sim2real.identification import _Model, _windows

    states, volts, _ = _synthetic(samples=300)
    episodes = np.repeat([0, 1, 2], 100)
    options = IdentificationOptions(delay_steps=(1, 3), horizon_steps=10)
    windows = _windows(states[:, :2], volts, episodes, options)
    assert len(windows.starts) > 0
    longest = (max(options.delay_steps) + 1) * options.substeps - 1  # the sub-step search's upper end
    for delay in (0, longest):
        model = _Model(TUTORIAL, delay, windows, options, 0.01, 2048)
        used = model.command_index  # (sub-steps, windows): the sample whose command acts
        assert (episodes[used] == episodes[windows.starts][None, :]).all()
        predicted = windows.starts[:, None] + np.arange(options.horizon_steps + 1)[None, :]
        assert (episodes[predicted] == episodes[windows.starts][:, None]).all()
