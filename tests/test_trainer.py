"""The training workflow end to end on a tiny config: train, log, checkpoint, resume, export, CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from rl_hil.agents.export import load_policy
from rl_hil.cli import main
from rl_hil.cli.validate import policy_target
from rl_hil.config.checks import ConfigError
from rl_hil.training.config import train_config_from_mapping
from rl_hil.training.deploy import agent_from_checkpoint, export_checkpoint
from rl_hil.training.trainer import Trainer, load_checkpoint


def tiny(tmp_path, agent="ddpg", episodes=4, **training):
    env = {"rl_hil/QubeSwingUp-v0": {"episode_steps": 40}, "rl_hil/DCMotorDQN-v0": {"episode_steps": 40}}
    env_id = "rl_hil/DCMotorDQN-v0" if agent == "dqn" else "rl_hil/QubeSwingUp-v0"
    options = {"SampleTime": 0.01, "MiniBatchSize": 16, "warmup_steps": 20}
    if agent == "dqn":
        options["critic"] = [{"fc": 16}, {"leaky_relu": 0.01}]
    else:
        options["actor"] = [{"fc": 16}, {"relu": None}]
        options["critic"] = {
            "observation_path": [{"fc": 16}],
            "action_path": [{"fc": 16}],
            "common_path": [{"relu": None}],
        }
    return {
        "env_id": env_id,
        "env_config": env[env_id],
        "agent": agent,
        "seed": 5,
        "output_dir": str(tmp_path),
        "agent_options": options,
        "training_options": {"MaxEpisodes": episodes, "MaxStepsPerEpisode": 40, "StopTrainingCriteria": "None",
                             "SaveAgentCriteria": "None", "Plots": "training-progress", **training},
    }  # fmt: skip


def train(raw, out, resume=None, **kwargs):
    trainer = Trainer(train_config_from_mapping(raw), raw, out, progress=False, checkpoint_every=1, **kwargs)
    if resume is not None:
        trainer.resume(resume)
    return trainer, trainer.run()


def parameters(agent):
    return [p.detach().clone() for net in agent.networks.values() for p in net.parameters()]


@pytest.fixture(scope="module")
def ddpg_run(tmp_path_factory):
    """(trainer, result) of tiny()'s DDPG run of 4 episodes, trained once for the tests that only read it."""
    out = tmp_path_factory.mktemp("ddpg_run")
    return train(tiny(out), out)


@pytest.mark.parametrize("agent", ["ddpg", "dqn"])
def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path, agent):
    torch.set_num_threads(1)
    straight, _ = train(tiny(tmp_path / "a", agent, episodes=4), tmp_path / "a")
    first, _ = train(tiny(tmp_path / "b", agent, episodes=2), tmp_path / "b")
    resumed, result = train(
        tiny(tmp_path / "b", agent, episodes=4), tmp_path / "b", resume=tmp_path / "b" / "checkpoint.pt"
    )
    assert result.episodes == 4 and result.total_steps == 160
    for a, b in zip(parameters(straight.agent), parameters(resumed.agent), strict=True):
        assert torch.equal(a, b)
    log_a = [json.loads(line)["EpisodeReward"] for line in (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()]
    log_b = [json.loads(line)["EpisodeReward"] for line in (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()]
    assert log_a == log_b


def test_checkpoint_holds_what_resume_and_deploy_need(ddpg_run):
    _, result = ddpg_run
    out = result.checkpoint.parent
    payload = load_checkpoint(result.checkpoint)
    assert payload["env_id"] == "rl_hil/QubeSwingUp-v0" and payload["episode"] == 4
    assert {"rl_hil", "torch", "numpy", "gymnasium", "python", "cpu", "cpu_capability", "mkl_cbwr"} <= set(
        payload["versions"]
    )
    assert payload["versions"]["cpu"] and payload["versions"]["cpu_capability"]
    assert payload["agent_state"]["buffer"] is not None and payload["config"]["seed"] == 5
    assert (out / "training.png").stat().st_size > 5_000
    assert len((out / "episodes.csv").read_text().splitlines()) == 5


def test_stop_criterion_ends_training(tmp_path):
    _, result = train(
        tiny(tmp_path, episodes=50, StopTrainingCriteria="GlobalStepCount", StopTrainingValue=120), tmp_path
    )
    assert result.status == "stopped" and result.total_steps == 120 and result.episodes == 3


@pytest.mark.parametrize("agent", ["ddpg", "dqn"])
def test_export_matches_the_trained_agent(tmp_path, agent):
    _, result = train(tiny(tmp_path, agent), tmp_path)
    path = export_checkpoint(result.checkpoint, tmp_path / "policy.npz")
    policy = load_policy(path)
    trained, config, env, _ = agent_from_checkpoint(result.checkpoint)
    assert policy.env_id == config.env_id and policy.sample_time_s == 0.01
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = env.observation_space.sample() if agent == "dqn" else rng.uniform(-1, 1, 6).astype(np.float32)
        expected = trained.act(obs, explore=False)
        got = policy(obs)
        if agent == "dqn":
            assert int(got) == int(expected)
        else:
            np.testing.assert_allclose(got, expected, atol=1e-5)


def test_cli_train_and_export(tmp_path, capsys):
    config = tmp_path / "run.yaml"
    config.write_text(yaml.safe_dump(tiny(tmp_path / "config_output_dir", episodes=2)))
    assert main(["train", str(config), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "2 episodes" in out and (tmp_path / "out" / "policy.npz").exists()
    assert not (tmp_path / "config_output_dir").exists()  # --out overrides the config's output_dir
    shipped = load_checkpoint(tmp_path / "out" / "agent.pt")  # the saved agent: no replay memory
    full = load_checkpoint(tmp_path / "out" / "checkpoint.pt")
    assert shipped["agent_state"]["buffer"] is None and full["agent_state"]["buffer"] is not None
    for name, state in full["agent_state"]["networks"].items():
        for key, tensor in state.items():
            assert torch.equal(shipped["agent_state"]["networks"][name][key], tensor)
    assert main(["export", str(tmp_path / "out" / "checkpoint.pt"), "--out", str(tmp_path / "p2")]) == 0
    assert load_policy(tmp_path / "p2" / "policy.npz").env_id == "rl_hil/QubeSwingUp-v0"
    (tmp_path / "out" / "policy.npz").unlink()
    assert main(["export", str(tmp_path / "out" / "checkpoint.pt")]) == 0  # default: next to the checkpoint
    assert (tmp_path / "out" / "policy.npz").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**tiny(tmp_path), "training_options": {"MaxEpisodez": 3}}))
    assert main(["train", str(bad)]) == 2
    assert "MaxEpisodez" in capsys.readouterr().err


def test_ctrl_c_saves_and_stops(tmp_path):
    """SIGINT mid-run: the trainer finishes the step, saves a checkpoint and reports 'interrupted'."""
    import signal
    import time

    config = tmp_path / "run.yaml"
    config.write_text(yaml.safe_dump(tiny(tmp_path / "out", episodes=100000)))
    process = subprocess.Popen(
        [sys.executable, "-m", "rl_hil.cli", "train", str(config), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    log = tmp_path / "out" / "episodes.jsonl"
    try:
        deadline = time.monotonic() + 90.0
        while not (log.exists() and log.read_text().count("\n") >= 2):  # training is under way
            assert process.poll() is None and time.monotonic() < deadline, "training did not start"
            time.sleep(0.1)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, stderr
    assert stdout.startswith("interrupted")
    assert load_checkpoint(tmp_path / "out" / "checkpoint.pt")["episode"] >= 2


def test_the_options_mapping_table_in_docs_is_current():
    from pathlib import Path

    from rl_hil.training.options_table import options_table

    doc = (Path(__file__).resolve().parents[1] / "docs" / "toolbox_options.md").read_text()
    assert options_table() in doc


def test_cli_validate_runs_a_policy_and_its_baseline_on_every_scenario(ddpg_run, tmp_path, capsys):
    _, result = ddpg_run
    export = export_checkpoint(result.checkpoint, tmp_path / "policy.npz")
    out = tmp_path / "sim"
    assert main(["validate", str(result.checkpoint), "--out", str(out)]) == 0
    document = json.loads((out / "sim.json").read_text())
    assert document["policy"] == str(result.checkpoint) and document["env_id"] == "rl_hil/QubeSwingUp-v0"
    rows = document["rows"]
    scenarios = {r["scenario"] for r in rows}
    assert scenarios == {"nominal", "randomized starts", "courseware profile", "actuator noise 0.2 V"}
    assert {(r["scenario"], r["controller"]) for r in rows} == {
        (s, c) for s in scenarios for c in ("policy", "baseline")
    }
    assert all("successes" in r for r in rows) and (out / "sim_nominal.png").exists()
    # The export is validated as the same policy on the same env: what validate runs of either file.
    from_checkpoint, from_export = policy_target(result.checkpoint), policy_target(export)
    assert from_export[1:] == from_checkpoint[1:] == ("rl_hil/QubeSwingUp-v0", {"episode_steps": 40})
    observations = np.random.default_rng(0).uniform(-1, 1, (20, 6)).astype(np.float32)
    for obs in observations:
        np.testing.assert_allclose(from_export[0](obs), from_checkpoint[0](obs), atol=1e-5)
    for missing in ("missing.npz", "missing.pt"):  # each suffix's loader, through the command
        assert main(["validate", str(tmp_path / missing)]) == 2
        assert "rl-hil validate: " in capsys.readouterr().err


def test_resume_cuts_a_log_that_ran_ahead_of_its_checkpoint(tmp_path):
    raw = tiny(tmp_path, episodes=2)
    train(raw, tmp_path)
    log = tmp_path / "episodes.jsonl"
    ahead = json.loads(log.read_text().splitlines()[-1])
    for extra in (3, 4):  # episodes logged after the last checkpoint, then a crash
        log.write_text(log.read_text() + json.dumps({**ahead, "episode": extra}) + "\n")
    _, result = train(tiny(tmp_path, episodes=4), tmp_path, resume=tmp_path / "checkpoint.pt")
    episodes = [json.loads(line)["episode"] for line in log.read_text().splitlines()]
    assert episodes == [1, 2, 3, 4] and result.episodes == 4
    assert len((tmp_path / "episodes.csv").read_text().splitlines()) == 5


def test_a_new_run_into_a_used_directory_replaces_its_log(tmp_path):
    train(tiny(tmp_path, episodes=3), tmp_path)
    _, result = train(tiny(tmp_path, episodes=2), tmp_path)  # not resumed: a run of its own
    episodes = [json.loads(line)["episode"] for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert episodes == [1, 2] and result.episodes == 2
    assert len((tmp_path / "episodes.csv").read_text().splitlines()) == 3


def test_agent_sample_time_must_match_the_env(tmp_path):
    from rl_hil.config.checks import ConfigError

    raw = tiny(tmp_path)
    raw["agent_options"]["SampleTime"] = 1.0
    with pytest.raises(ConfigError, match="SampleTime"):
        Trainer(train_config_from_mapping(raw), raw, tmp_path, progress=False)


def test_export_carries_what_a_policy_node_checks(ddpg_run, tmp_path):
    _, result = ddpg_run
    meta = load_policy(export_checkpoint(result.checkpoint, tmp_path / "p.npz")).metadata
    assert meta["observation_function"] == "rl_hil.envs.qube:qube_observation"
    resolved = meta["env_config_resolved"]
    assert resolved["observation"]["theta_dot_max_rad_s"] == 30.0 and resolved["episode_steps"] == 40
    assert "voltage_limit_v" in meta["action_to_voltage"]


# --- evaluator (rlEvaluator) -------------------------------------------------------------------------


def with_evaluator(raw, **evaluator):
    return {**raw, "evaluator": {"EvaluationFrequency": 2, "NumEpisodes": 3, "RandomSeeds": 50, **evaluator}}


def test_evaluator_runs_greedy_episodes_without_changing_training(ddpg_run, tmp_path):
    plain, _ = ddpg_run  # the same config without the evaluator
    raw = with_evaluator(tiny(tmp_path / "b", episodes=4), EvaluationStatisticType="MinEpisodeReward",
                         max_steps_per_episode=25, env_config={"initial_noise": 0.3})  # fmt: skip
    evaluated, result = train(raw, tmp_path / "b")
    # the evaluation draws nothing from the agent and stores nothing: training is the same run
    for a, b in zip(parameters(plain.agent), parameters(evaluated.agent), strict=True):
        assert torch.equal(a, b)
    assert evaluated.agent.buffer.size == plain.agent.buffer.size == 160
    stats = [r.EvaluationStatistic for r in result.records]
    assert stats[0] is None and stats[2] is None and stats[1] is not None and stats[3] is not None
    # the statistic is the minimum over 3 greedy 25-step episodes from seeds 50, 51, 52 of the eval env
    env = evaluated.eval_env
    assert env.config.initial_noise == 0.3 and evaluated.env.config.initial_noise == 0.05
    returns = []
    for seed in (50, 51, 52):
        obs, _ = env.reset(seed=seed)
        total = 0.0
        for _ in range(25):
            obs, reward, *_ = env.step(evaluated.agent.act(obs, explore=False))
            total += reward
        returns.append(total)
    assert stats[3] == pytest.approx(min(returns), rel=1e-9)
    logged = [json.loads(line) for line in (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()]
    assert [row["EvaluationStatistic"] for row in logged] == stats


def test_evaluation_statistic_stops_and_saves_only_when_an_evaluation_ran(tmp_path):
    raw = with_evaluator(
        tiny(tmp_path, episodes=6, StopTrainingCriteria="EvaluationStatistic", StopTrainingValue=-1e9,
             SaveAgentCriteria="EvaluationStatistic", SaveAgentValue=-1e9),
        EvaluationFrequency=3,
    )  # fmt: skip
    _, result = train(raw, tmp_path)
    assert result.status == "stopped" and result.episodes == 3  # met at the first evaluation, not before
    assert sorted(p.name for p in (tmp_path / "savedAgents").iterdir()) == ["agent_episode_3.pt"]


@pytest.mark.parametrize(("consecutive", "stopped_at"), [(1, 2), (2, 5), (3, 6)])
def test_consecutive_evaluations_stop_on_a_success_that_held(tmp_path, consecutive, stopped_at):
    raw = with_evaluator(tiny(tmp_path, episodes=8, StopTrainingCriteria="EvaluationStatistic", StopTrainingValue=20),
                         EvaluationFrequency=1, consecutive_evaluations=consecutive)  # fmt: skip
    trainer = Trainer(train_config_from_mapping(raw), raw, tmp_path, progress=False)
    statistics = iter([5.0, 20.0, 18.0, 20.0, 20.0, 20.0, 20.0, 20.0])
    trainer.evaluate = lambda: next(statistics)  # the statistics a run's evaluations returned
    result = trainer.run()
    assert result.status == "stopped" and result.episodes == stopped_at
    assert [r.EvaluationStatistic for r in result.records] == [5.0, 20.0, 18.0, 20.0, 20.0, 20.0][:stopped_at]
    with pytest.raises(ConfigError, match="consecutive_evaluations"):
        train_config_from_mapping(with_evaluator(raw, consecutive_evaluations=0))


@pytest.mark.parametrize(("num_environments", "episodes", "every_steps", "evaluated"), [
    (1, 8, 100, [3, 5, 8]),  # 40-step episodes end at 120, 200, 320: the first ends past 100, 200, 300
    (4, 16, 300, [8, 16]),  # four episodes end together every 160 steps: at 320 and 640, once per round
])  # fmt: skip
def test_evaluation_every_steps_counts_env_steps_not_episodes(tmp_path, num_environments, episodes, every_steps,
                                                              evaluated):  # fmt: skip
    raw = with_evaluator(tiny(tmp_path, episodes=episodes, num_environments=num_environments),
                         EvaluationFrequency=1, evaluation_every_steps=every_steps, NumEpisodes=1,
                         max_steps_per_episode=5)  # fmt: skip
    _, result = train(raw, tmp_path)
    assert [r.episode for r in result.records if r.EvaluationStatistic is not None] == evaluated


@pytest.mark.parametrize("num_environments", [1, 3])
def test_max_wall_time_stops_at_the_first_episode_end_past_it(tmp_path, num_environments):
    """The single-env loop and the vector loop stop on wall time, checked when an episode ends; the
    sleep in the callback (inside the trainer's clock) makes the time pass whatever the machine's speed."""
    import time

    limit_s = 0.5
    raw = tiny(tmp_path, episodes=1000, max_wall_time_s=limit_s, num_environments=num_environments)
    trainer = Trainer(train_config_from_mapping(raw), raw, tmp_path, progress=False, checkpoint_every=1000)
    result = trainer.run(on_episode=lambda record: time.sleep(0.15))
    walls = [r.WallTime_s for r in result.records]
    assert result.status == "max_wall_time" and result.episodes < 1000
    assert walls[-1] >= limit_s and all(w < limit_s for w in walls[:-1])
    assert load_checkpoint(result.checkpoint)["episode"] == result.episodes  # the final checkpoint is written


@pytest.mark.parametrize("value", [0, -1.0, "10"])
def test_max_wall_time_must_be_positive_or_null(tmp_path, value):
    from rl_hil.config.checks import ConfigError

    assert train_config_from_mapping(tiny(tmp_path)).training_options.max_wall_time_s is None
    with pytest.raises(ConfigError, match="max_wall_time_s"):
        train_config_from_mapping(tiny(tmp_path, max_wall_time_s=value))


@pytest.mark.parametrize(
    ("kind", "expected"),
    [("MeanEpisodeReward", 2.0), ("MedianEpisodeReward", 1.0), ("MaxEpisodeReward", 6.0), ("MinEpisodeReward", -1.0)],
)
def test_evaluation_statistics(kind, expected):
    from rl_hil.training.options import EvaluatorOptions

    assert EvaluatorOptions(evaluation_statistic_type=kind).statistic([1.0, -1.0, 6.0]) == expected


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"training_options": {"StopTrainingCriteria": "EvaluationStatistic"}}, "there is no evaluator"),
        ({"evaluator": {"NumEpisodes": 0}}, "num_episodes"),
        ({"evaluator": {"EvaluationStatisticType": "best"}}, "evaluation_statistic_type"),
        ({"evaluator": {"Frequency": 2}}, "has no option"),
        ({"evaluator": {"env_config": [1]}}, "env_config"),
    ],
)
def test_evaluator_config_errors_name_the_field(tmp_path, change, message):
    from rl_hil.config.checks import ConfigError

    raw = tiny(tmp_path)
    if "training_options" in change:
        raw["training_options"] = {**raw["training_options"], **change["training_options"]}
    else:
        raw.update(change)
    with pytest.raises(ConfigError, match=message):
        train_config_from_mapping(raw)


def test_training_flushes_subnormals_and_clears_the_flag_after(tmp_path):
    def flushed() -> bool:
        return bool((torch.tensor([1e-38], dtype=torch.float32) * 0.5).item() == 0.0)

    seen = []
    trainer = Trainer(train_config_from_mapping(tiny(tmp_path, episodes=2)), {}, tmp_path, progress=False)
    trainer.run(on_episode=lambda record: seen.append(flushed()))
    assert seen == [True, True]  # fast arithmetic while training
    assert not flushed()  # IEEE subnormals again for everything else in the process


def test_validation_starts_hanging_even_when_training_used_exploring_starts():
    from rl_hil.evaluation.compare import scenarios

    for scenario in scenarios("rl_hil/QubeSwingUp-v0", {"plant": "tutorial", "exploring_starts": True}):
        assert scenario.env_config["exploring_starts"] is False, scenario.name


def test_the_exploring_starts_config_evaluates_from_hanging(tmp_path):
    """The evaluator inherits the training env_config; the shipped config turns exploring starts back off."""
    from pathlib import Path

    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "config/train/ddpg_qube_exploring.yaml").read_text())
    raw["agent_options"]["ExperienceBufferLength"] = 1000
    trainer = Trainer(train_config_from_mapping(raw), raw, tmp_path, progress=False)
    assert trainer.env.config.exploring_starts is True
    assert trainer.eval_env.config.exploring_starts is False and trainer.eval_env.config.initial_noise == 0.3


@pytest.mark.parametrize("agent", ["dqn", "ddpg"])
def test_off_policy_agents_train_on_n_environments(tmp_path, agent):
    """NumEnvironments 4: the motor env through gymnasium's SyncVectorEnv, the QUBE through its numpy
    batch env; every sub-env's episodes are records, the agent saw every env step and learned."""
    raw = tiny(tmp_path, agent=agent, episodes=8, num_environments=4)
    raw["agent_options"]["gradient_steps_per_env_step"] = 0.5
    trainer, result = train(raw, tmp_path)
    assert result.status == "max_episodes" and result.episodes == 8
    assert result.total_steps == 2 * 4 * 40  # two rounds of four 40-step episodes
    assert [r.episode for r in result.records] == list(range(1, 9))
    assert all(r.EpisodeSteps == 40 for r in result.records)
    assert trainer.agent.num_env_steps == result.total_steps
    # updates start once the buffer holds warmup_steps (20) experiences: 0.5 per env step after that
    assert trainer.agent.num_updates == pytest.approx(0.5 * (result.total_steps - 20), abs=2)


def test_a_swing_up_successes_evaluation_stops_a_ppo_run_and_runs_once_per_step(tmp_path):
    raw = tiny(tmp_path, agent="ddpg", episodes=12, num_environments=4)
    raw["agent"] = "ppo"
    raw["agent_options"] = {"SampleTime": 0.01, "ExperienceHorizon": 10, "MiniBatchSize": 20}
    raw["evaluator"] = {"EvaluationFrequency": 2, "NumEpisodes": 2, "EvaluationStatisticType": "SwingUpSuccesses",
                        "max_steps_per_episode": 50}  # fmt: skip
    trainer, result = train(raw, tmp_path)
    evaluated = [r for r in result.records if r.EvaluationStatistic is not None]
    # four episodes end together each round: one evaluation per round, on the round's last record
    assert [r.episode for r in evaluated] == [4, 8, 12]
    assert all(r.EvaluationStatistic in (0.0, 1.0, 2.0) for r in evaluated)
    assert trainer.last_trials["starts"] == 2
