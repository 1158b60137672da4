"""Fine-tuning in a simulation of the identified rig (rl_hil.sim2real.identified_sim): outputs, the kept agent,
the replay memory, errors. Short runs (a few 50-step episodes); the full loop is bench/finetune_loop.py."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_loop_bag import lockstep_bag

from rl_hil.agents.export import load_policy
from rl_hil.cli import main
from rl_hil.config.checks import ConfigError
from rl_hil.envs.qube import OBSERVATION_NAMES
from rl_hil.sim2real.identification import FITTED_PARAMETERS
from rl_hil.sim2real.identified_sim import SimFinetuneOptions, _Best, finetune_in_simulation, randomization_around
from rl_hil.sim2real.td3bc import FinetuneError
from rl_hil.training.deploy import agent_from_checkpoint
from rl_hil.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
SAVED_AGENT = ROOT / "models" / "ddpg_qube" / "agent.pt"
PPO_AGENT = ROOT / "models" / "ppo_qube" / "agent.pt"
RIG = {"transport_delay_s": 0.02, "dead_zone_v": 0.3, "coulomb_friction_nm": 0.002}
SHORT = {"episodes": 2, "episode_steps": 50, "evaluation_every": 1, "evaluation_episodes": 1, "evaluation_steps": 50}


def _dataset(n: int = 120, episodes: int = 2, **overrides) -> SimpleNamespace:
    rng = np.random.default_rng(0)
    theta, alpha = rng.uniform(-1, 1, n), rng.uniform(-math.pi, math.pi, n)
    obs = np.stack(
        [np.sin(theta), np.cos(theta), np.sin(alpha), np.cos(alpha), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)], -1
    ).astype(np.float32)
    values = dict(
        observations=obs,
        actions=rng.uniform(-1, 1, (n, 1)).astype(np.float32),
        rewards=rng.normal(0, 0.1, n).astype(np.float32),
        next_observations=np.roll(obs, -1, axis=0),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        episode_ids=np.repeat(np.arange(episodes), n // episodes),
        observation_names=OBSERVATION_NAMES,
        env_id="rl_hil/QubeSwingUp-v0",
        bag_paths=(),
    )
    values.update(overrides)
    return SimpleNamespace(**values)


def _scripted_evaluations(monkeypatch, values):
    """Trainer.evaluate returns ``values`` in turn (the start agent's first)."""
    scores = iter(values)
    monkeypatch.setattr(Trainer, "evaluate", lambda self: next(scores))


def test_outputs_carry_the_rigs_env_config_and_provenance(tmp_path):
    result = finetune_in_simulation(SAVED_AGENT, _dataset(), tmp_path / "out", SHORT, env_config=RIG)
    for name in ("checkpoint.pt", "policy.npz", "finetune_report.json", "finetune.png"):
        assert (tmp_path / "out" / name).is_file()
    assert (tmp_path / "out" / "sim_training" / "episodes.csv").is_file()
    assert not (tmp_path / "out" / "sim_training" / "checkpoint.pt").exists()
    _, config, env, payload = agent_from_checkpoint(result.checkpoint)
    assert payload["agent_state"]["buffer"] is None
    assert payload["finetuned"][-1]["method"] == "identified_simulation"
    assert payload["finetuned"][-1]["from_checkpoint"] == str(SAVED_AGENT)
    assert env.config.transport_delay_s == 0.02 and env.config.dead_zone_v == 0.3
    assert config.env_config["plant"] == "tutorial"  # the checkpoint's own keys stay
    policy = load_policy(result.export)
    assert policy.metadata["env_config_resolved"]["coulomb_friction_nm"] == 0.002
    summary = result.summary
    assert summary["episodes"] == 2 and summary["env_steps"] == 100 and len(summary["episode_rewards"]) == 2
    assert summary["prefilled_transitions"] == 120
    assert [e["episode"] for e in summary["evaluations"]] == [60, 61, 62]  # the start agent's, then each episode's


def test_the_start_agent_is_kept_when_no_trained_agent_scores_higher(tmp_path, monkeypatch):
    _scripted_evaluations(monkeypatch, [10.0, 1.0, 2.0])
    result = finetune_in_simulation(SAVED_AGENT, _dataset(), tmp_path / "out", SHORT, env_config=RIG)
    assert result.summary["kept_start_agent"] and result.summary["best_episode"] == 60
    obs = _dataset(n=8).observations
    start = load_policy(ROOT / "models" / "ddpg_qube" / "policy.npz")
    np.testing.assert_array_equal(load_policy(result.export)(obs), start(obs))


def test_the_best_evaluated_agent_is_kept_not_the_last(tmp_path, monkeypatch):
    _scripted_evaluations(monkeypatch, [0.0, 5.0, 1.0])
    options = {**SHORT, "episodes": 2}
    result = finetune_in_simulation(SAVED_AGENT, _dataset(), tmp_path / "out", options, env_config=RIG)
    assert result.summary["best_episode"] == 61 and not result.summary["kept_start_agent"]
    _, _, _, payload = agent_from_checkpoint(result.checkpoint)
    assert payload["episode"] == 61
    assert payload["total_steps"] == 60_000 + 50  # the kept agent's steps: one 50-step episode after the start


def test_without_prefill_the_replay_memory_starts_empty(tmp_path):
    result = finetune_in_simulation(
        SAVED_AGENT, _dataset(), tmp_path / "out", {**SHORT, "prefill_logged": False}, env_config=RIG
    )
    assert result.summary["prefilled_transitions"] == 0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {
                "observations": np.zeros((0, 6), np.float32),
                "actions": np.zeros((0, 1), np.float32),
                "rewards": np.zeros(0, np.float32),
                "next_observations": np.zeros((0, 6), np.float32),
                "terminated": np.zeros(0, bool),
                "truncated": np.zeros(0, bool),
                "episode_ids": np.zeros(0, int),
            },
            "no transitions",
        ),
        ({"observation_names": ("a", "b", "c", "d", "e", "f")}, "observation layout"),
    ],
)
def test_bad_datasets_are_refused_and_nothing_is_written(tmp_path, overrides, message):
    out = tmp_path / "out"
    with pytest.raises(FinetuneError, match=message):
        finetune_in_simulation(SAVED_AGENT, _dataset(**overrides), out, SHORT, env_config=RIG)
    assert not out.exists()
    assert not list(tmp_path.iterdir())  # no staging or scratch directory left behind either


def test_an_env_config_the_env_refuses_is_a_clear_error(tmp_path):
    with pytest.raises(FinetuneError, match="transport_delay_s"):
        finetune_in_simulation(SAVED_AGENT, _dataset(), tmp_path / "out", SHORT, env_config={"transport_delay_s": -1})
    assert not (tmp_path / "out").exists()


def _fit(log_std: dict[str, float]) -> SimpleNamespace:
    """What randomization_around reads of an identification."""
    return SimpleNamespace(log_std=log_std, coulomb_friction_nm=0.001, dead_zone_v=0.2, transport_delay_s=0.004)


def test_the_randomization_spans_the_fits_uncertainty_within_its_floor_and_cap():
    sigmas = dict.fromkeys(FITTED_PARAMETERS, 0.001)
    sigmas.update(motor_resistance_ohm=0.05, arm_damping_nms=5.0, coulomb_friction_nm=0.01, dead_zone_v=0.2)
    ranges = randomization_around(_fit(sigmas), SimFinetuneOptions())
    plant = ranges["plant"]
    assert set(plant) == set(FITTED_PARAMETERS)
    assert plant["motor_resistance_ohm"] == pytest.approx([math.exp(-0.1), math.exp(0.1)])  # 2 sigma
    assert plant["arm_damping_nms"] == pytest.approx([math.exp(-0.3), math.exp(0.3)])  # capped
    assert plant["arm_length_m"] == pytest.approx([math.exp(-0.05), math.exp(0.05)])  # floored
    assert ranges["coulomb_friction_nm"] == pytest.approx([0.001 * math.exp(-0.3), 0.001 * math.exp(0.3)])
    assert ranges["dead_zone_v"] == pytest.approx([0.2 * math.exp(-0.4), 0.2 * math.exp(0.4)])
    assert ranges["transport_delay_s"] == pytest.approx([0.002, 0.006])
    from rl_hil.envs.qube import QubeSwingUpEnv

    assert QubeSwingUpEnv({"randomization": ranges}).config.randomization.active  # an env takes it as it is


def test_agents_are_ranked_by_their_statistic_then_by_how_much_they_stay_upright():
    best = _Best()
    agent = SimpleNamespace(state_dict=lambda include_buffer: {"id": len(best.evaluations)})
    best.consider(agent, 40.0, 0, {"mean_upright_fraction": 0.85})
    best.consider(agent, 40.0, 1, {"mean_upright_fraction": 0.90})  # as many successes, faster: better
    best.consider(agent, 39.0, 2, {"mean_upright_fraction": 0.95})  # a start fewer: worse
    best.consider(agent, 40.0, 3, {"mean_upright_fraction": 0.88})
    assert best.episode == 1 and best.state == {"id": 2} and best.best_entry["mean_upright_fraction"] == 0.90


def test_a_ppo_agent_is_retrained_warm_started_for_a_step_budget_randomized_around_the_fit(tmp_path):
    fit = SimpleNamespace(
        **vars(_fit(dict.fromkeys((*FITTED_PARAMETERS, "coulomb_friction_nm", "dead_zone_v"), 0.01))),
        env_config=lambda: dict(RIG),
        as_dict=lambda: {"transport_delay_s": 0.02, "candidates": []},
    )
    # one PPO update; one discount: one retraining, in this process (the fit here does not pickle)
    options = {"env_steps": 16_384, "evaluation_episodes": 2, "evaluation_steps": 100, "discount_factors": [0]}
    result = finetune_in_simulation(PPO_AGENT, _dataset(), tmp_path / "out", options, identification=fit)
    summary = result.summary
    assert summary["agent"] == "ppo" and summary["prefilled_transitions"] == 0  # no replay memory to fill
    # the budget is checked as episodes end, so the run stops within the rollout that crosses it
    assert 16_384 <= summary["env_steps"] < 2 * 16_384
    assert (
        summary["evaluations"][0]["env_steps"] == 0 and summary["evaluations"][-1]["env_steps"] == summary["env_steps"]
    )
    assert summary["replay"] is None  # a dataset built in memory: no bag to replay
    _, config, env, payload = agent_from_checkpoint(result.checkpoint)
    assert config.env_config["randomization"]["transport_delay_s"] == [0.002, 0.006]
    assert config.evaluator.env_config["randomization"] == {}  # evaluations score the fit itself
    assert config.evaluator.upright_within_s == 5.0
    assert config.agent_options.discount_factor == 0.99  # the checkpoint's (discount_factor 0 keeps it)
    assert env.config.transport_delay_s == 0.02 and env.config.randomization.active
    trained = payload["agent_state"]["networks"]["actor"]["log_std"]
    assert float(trained.exp()) == pytest.approx(0.5, rel=0.2)  # restarted at 0.5 (one update moves it little)


@pytest.mark.parametrize(
    ("field", "value"),
    [("episodes", 0), ("episode_steps", 0), ("evaluation_every", 0), ("exploration_std", -0.1), ("prefill_logged", 1),
     ("env_steps", 0), ("initial_std", -1.0), ("upright_within_s", 0.0), ("randomize", "yes"),
     ("plant_floor", 0.5), ("max_wall_time_s", 0.0), ("final_learn_rate_fraction", 1.5),
     ("discount_factors", (0.99, 1.0)), ("discount_factors", ()), ("discount_factors", "0.99"), ("discount_factors", [True])],
)  # fmt: skip
def test_options_are_validated(field, value):
    with pytest.raises(ConfigError, match=field):
        SimFinetuneOptions(**{field: value})


def test_rl_hil_finetune_runs_either_method_on_a_bag(tmp_path, monkeypatch, capsys):
    """The command's plumbing, both methods, on a real loop bag (the fit and the evaluator stubbed:
    their own tests are in test_identification.py and above)."""
    import rl_hil.sim2real.identification

    bag = tmp_path / "bag"
    lockstep_bag(bag, episodes=1, episode_s=2.0, seed=0, exploration_std_v=1.0)
    td3bc = ["finetune", str(SAVED_AGENT), str(bag), "--method", "td3bc", "--updates", "10"]
    assert main([*td3bc, "--out", str(tmp_path / "td3bc")]) == 0
    assert "action shift" in capsys.readouterr().out

    class Fit:
        def env_config(self):
            return dict(RIG)

        def as_dict(self):
            return {"transport_delay_s": RIG["transport_delay_s"], "candidates": []}

    monkeypatch.setattr(rl_hil.sim2real.identification, "identify_dataset", lambda dataset, options=None: Fit())
    _scripted_evaluations(monkeypatch, [1.0, 2.0])
    out = tmp_path / "sim"
    argv = [
        "finetune",
        str(SAVED_AGENT),
        str(bag),
        "--sim-episodes",
        "1",
        "--sim-episode-steps",
        "50",
        "--no-randomization",
    ]  # fmt: skip (identified-sim is the default method)
    assert main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "delay 20 ms" in printed and "the start agent scored 1, the kept one 2" in printed
    assert load_policy(out / "policy.npz").metadata["env_config_resolved"]["transport_delay_s"] == 0.02
    assert json.loads((out / "finetune_report.json").read_text())["env_steps"] == 50
    assert main([*argv, "--sim-exploration-std", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert "exploration_std" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert main([*argv, "--sim-discount-factors", "0.99", "1", "--out", str(tmp_path / "bad")]) == 2
    assert "discount_factors" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_the_energy_term_aims_at_the_identified_pendulums_upright_energy():
    """The reward's ω_p is the fitted pendulum's (a rig's upright energy), not the training plant's."""
    import torch

    from rl_hil.plants.qube import parameters_from, profile
    from rl_hil.sim2real.identified_sim import _training_config

    payload = torch.load(PPO_AGENT, map_location="cpu", weights_only=False)
    assert payload["config"]["env_config"]["reward"]["energy"] > 0  # the recipe has the term
    shorter = {"profile": "tutorial", "pendulum_length_m": 0.107, "pendulum_mass_kg": 0.0276}
    raw, _, _ = _training_config(PPO_AGENT, payload, {"plant": shorter}, None, SimFinetuneOptions())
    frequency = raw["env_config"]["reward"]["pendulum_frequency_rad_s"]
    assert frequency == pytest.approx(parameters_from(shorter).constants().pendulum_frequency_rad_s)
    assert frequency == pytest.approx(11.7, abs=0.05)  # the tutorial pendulum's is 10.80
    assert profile("tutorial").constants().pendulum_frequency_rad_s == pytest.approx(10.8016, abs=1e-4)
    # the recipe's other reward weights are kept
    assert {k: raw["env_config"]["reward"][k] for k in ("energy", "alpha", "theta")} == {
        "energy": 2.0,
        "alpha": 0.1,
        "theta": 0.003,
    }


def test_ppo_learn_rates_can_fall_linearly_over_the_budget(tmp_path, monkeypatch):
    """``final_learn_rate_fraction``: the rates fall from the checkpoint's towards that fraction of
    it as the step budget is spent (the kept agent here is the last: its rates are the lowest)."""
    import torch

    fit = SimpleNamespace(
        **vars(_fit(dict.fromkeys((*FITTED_PARAMETERS, "coulomb_friction_nm", "dead_zone_v"), 0.01))),
        env_config=lambda: dict(RIG),
        as_dict=lambda: {"transport_delay_s": 0.02, "candidates": []},
    )
    _scripted_evaluations(monkeypatch, range(100))  # every evaluation beats the last: the last is kept
    options = {
        "env_steps": 2 * 16_384,
        "evaluation_episodes": 2,
        "evaluation_steps": 100,
        "final_learn_rate_fraction": 0.5,
        "discount_factors": [0],  # one retraining, in this process: the scripted evaluations reach it
    }
    result = finetune_in_simulation(PPO_AGENT, _dataset(), tmp_path / "out", options, identification=fit)
    start = torch.load(PPO_AGENT, map_location="cpu", weights_only=False)["agent_state"]["optimizers"]
    kept = torch.load(result.checkpoint, map_location="cpu", weights_only=False)["agent_state"]["optimizers"]
    done = min(1.0, result.summary["env_steps"] / (2 * 16_384))
    for name in ("actor", "critic"):
        first, last = start[name]["param_groups"][0]["lr"], kept[name]["param_groups"][0]["lr"]
        assert last < first and last >= 0.5 * first - 1e-12
        assert last == pytest.approx(first * (1 - 0.5 * done), rel=0.2)  # set per episode, so up to one episode behind


def test_a_discount_factor_of_its_own_sets_ppos_retraining_horizon():
    import torch

    from rl_hil.sim2real.identified_sim import _training_config

    payload = torch.load(PPO_AGENT, map_location="cpu", weights_only=False)
    raw, config, _ = _training_config(
        PPO_AGENT, payload, dict(RIG), None, SimFinetuneOptions(discount_factors=(0.995,))
    )
    assert raw["agent_options"]["DiscountFactor"] == 0.995 and config.agent_options.discount_factor == 0.995
    raw, config, _ = _training_config(PPO_AGENT, payload, dict(RIG), None, SimFinetuneOptions(discount_factors=(0,)))
    assert config.agent_options.discount_factor == payload["config"]["agent_options"]["DiscountFactor"] == 0.99


def test_a_single_discount_is_read_as_a_tuple_and_each_discount_is_retrained_once():
    import torch

    from rl_hil.sim2real.identified_sim import _discounts

    assert SimFinetuneOptions(discount_factors=0.995).discount_factors == (0.995,)
    assert SimFinetuneOptions(discount_factors=[0, 0.995]).discount_factors == (0.0, 0.995)
    ppo = torch.load(PPO_AGENT, map_location="cpu", weights_only=False)
    assert _discounts(ppo, SimFinetuneOptions()) == (0.99, 0.995)  # 0: the checkpoint's own
    assert _discounts(ppo, SimFinetuneOptions(discount_factors=(0, 0.99, 0.995))) == (0.99, 0.995)
    ddpg = torch.load(SAVED_AGENT, map_location="cpu", weights_only=False)
    assert _discounts(ddpg, SimFinetuneOptions()) == (0.0,)  # off-policy agents: one retraining, their own discount


def test_the_retraining_kept_is_the_best_by_statistic_then_upright_fraction_ties_to_the_first():
    from rl_hil.sim2real.identified_sim import kept_candidate

    def run(evaluation, upright=None):
        best = {"evaluation": evaluation}
        if upright is not None:
            best["mean_upright_fraction"] = upright
        return {"best": best}

    assert kept_candidate([run(40, 0.906), run(40, 0.912)]) == 1  # as many successes, upright longer
    assert kept_candidate([run(40, 0.898), run(39, 0.95)]) == 0  # a success fewer loses
    assert kept_candidate([run(40, 0.9), run(40, 0.9)]) == 0  # a tie keeps the checkpoint's discount
    assert kept_candidate([run(3.0), run(5.0), run(4.0)]) == 1  # no upright fraction: the statistic alone


def test_ppo_is_retrained_once_per_discount_side_by_side_and_the_best_is_written(tmp_path, monkeypatch):
    import rl_hil.sim2real.identified_sim as identified_sim

    # One retraining at a time here: make test runs two workers, and two more CPU-bound processes
    # beside them starve the real-time tests of the other worker (a missed deadline, a watchdog).
    monkeypatch.setattr(identified_sim, "_cores", lambda: 1)
    options = {"env_steps": 16_384, "evaluation_episodes": 2, "evaluation_steps": 100}  # default: 0 and 0.995
    out = tmp_path / "out"
    result = finetune_in_simulation(PPO_AGENT, _dataset(), out, options, env_config=RIG)
    summary = result.summary
    runs = summary["retrainings"]
    assert [r["discount_factor"] for r in runs] == [0.99, 0.995] and sum(r["kept"] for r in runs) == 1
    kept = next(r for r in runs if r["kept"])
    assert summary["discount_factor"] == kept["discount_factor"] and summary["best"] == kept["best"]
    assert list(summary["options"]["discount_factors"]) == [0.0, 0.995]
    assert all(r["env_steps"] >= 16_384 for r in runs)  # each trained its own budget
    assert json.loads(result.report.read_text())["retrainings"] == runs
    _, config, _, payload = agent_from_checkpoint(result.checkpoint)
    assert config.agent_options.discount_factor == kept["discount_factor"]
    assert load_policy(result.export).metadata["checkpoint"] == str(out / "checkpoint.pt")  # not the scratch copy
    assert (out / "sim_training" / "episodes.csv").is_file() and (out / "finetune.png").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no scratch left
    from rl_hil.cli.finetune import sim_summary

    assert "retrained side by side: discount 0.99 " in sim_summary({**summary, "identified": None})
    single = finetune_in_simulation(PPO_AGENT, _dataset(), tmp_path / "one", {**options, "discount_factors": [0.995]},
                                    env_config=RIG).summary  # fmt: skip
    # one discount: the report has the same shape, its one retraining kept
    assert single["discount_factor"] == 0.995 and [r["kept"] for r in single["retrainings"]] == [True]
    assert list(single["options"]["discount_factors"]) == [0.995]
    assert "side by side" not in sim_summary({**single, "identified": None})


def test_a_config_the_retrainings_would_refuse_fails_before_any_process_starts(tmp_path, monkeypatch):
    import subprocess

    def no_process(*args, **kwargs):
        raise AssertionError("a retraining process was started")

    monkeypatch.setattr(subprocess, "Popen", no_process)
    options = {"env_steps": 16_384, "discount_factors": [0, 0.995]}
    with pytest.raises(FinetuneError, match="transport_delay_s"):
        finetune_in_simulation(PPO_AGENT, _dataset(), tmp_path / "out", options, env_config={"transport_delay_s": -1})
    fit = SimpleNamespace(  # a fit that cannot be handed to another process (its methods are lambdas)
        **vars(_fit(dict.fromkeys((*FITTED_PARAMETERS, "coulomb_friction_nm", "dead_zone_v"), 0.01))),
        env_config=lambda: dict(RIG),
        as_dict=lambda: {"transport_delay_s": 0.02, "candidates": []},
    )
    with pytest.raises(FinetuneError, match="processes of their own.*one discount"):
        finetune_in_simulation(PPO_AGENT, _dataset(), tmp_path / "out", options, identification=fit)
    assert not list(tmp_path.iterdir())


def test_the_first_retraining_to_fail_stops_the_others_and_fails_the_call(tmp_path):
    import pickle
    import time

    from rl_hil.sim2real.identified_sim import _run_side_by_side

    class Sleeper:  # unpickled, it sleeps 30 s: a retraining still running when the other fails
        def __reduce__(self):
            return (time.sleep, (30,))

    dirs = [tmp_path / "a", tmp_path / "b"]
    started = time.perf_counter()
    with pytest.raises(FinetuneError, match="the retraining with first failed: .*UnpicklingError"):
        _run_side_by_side([b"not a pickle", pickle.dumps(Sleeper())], dirs, ["first", "second"])
    assert time.perf_counter() - started < 25  # the second was stopped, not waited for
    assert not any((d / "summary.pkl").exists() for d in dirs)
