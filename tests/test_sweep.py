"""``rl-hil sweep``: seeds and ``--set`` parsed and checked before Ray starts, runs expanded, the
best run chosen, the table and files written; and one sweep on a local Ray of two workers whose
best run's config retrains the same agent."""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from rl_hil.cli import main
from rl_hil.config.checks import ConfigError
from rl_hil.training.config import load_yaml
from rl_hil.training.sweep import (
    ProgressBoard,
    Run,
    apply_overrides,
    best_run,
    expand_runs,
    parse_overrides,
    parse_seeds,
    plan_runs,
    progress_text,
    results_table,
    train_one,
    write_results,
)

REPO = Path(__file__).resolve().parents[1]
DQN_MOTOR = REPO / "config" / "train" / "dqn_motor.yaml"
RAY_MISSING = importlib.util.find_spec("ray") is None


@pytest.mark.parametrize(
    "spec, seeds",
    [("0-4", (0, 1, 2, 3, 4)), ("0,2,5", (0, 2, 5)), ("3", (3,)), ("0-2,7", (0, 1, 2, 7)), ("4-5", (4, 5))],
)
def test_seed_specs(spec: str, seeds: tuple[int, ...]) -> None:
    assert parse_seeds(spec) == seeds


@pytest.mark.parametrize("spec", ["", "a", "4-2", "-1", "1,1", "0-2,2", "1.5", "0-"])
def test_bad_seed_specs_are_refused_naming_the_spec(spec: str) -> None:
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds(spec)


def test_set_values_are_yaml_scalars_with_the_config_files_rules() -> None:
    overrides = parse_overrides(
        ["agent_options.MiniBatchSize=64,128", "env_config.plant=tutorial,courseware", "a.LearnRate=1e-4", "b.c=true"]
    )
    assert overrides == {
        "agent_options.MiniBatchSize": (64, 128),
        "env_config.plant": ("tutorial", "courseware"),
        "a.LearnRate": (1e-4,),
        "b.c": (True,),
    }
    assert isinstance(overrides["a.LearnRate"][0], float)


@pytest.mark.parametrize(
    "text, says",
    [
        ("noequals", "KEY=VALUE"),
        ("=3", "KEY=VALUE"),
        ("a=", "KEY=VALUE"),
        ("a..b=1", "dot path"),
        ("seed=1", "--seeds"),
        ("output_dir=x", "--out"),
        ("a={x: 1}", "not a scalar"),
        ("a=1,,2", "not a scalar"),
        ("a=[1", "not a YAML value"),
    ],
)
def test_bad_set_is_refused_with_what_was_expected(text: str, says: str) -> None:
    with pytest.raises(ConfigError, match=says):
        parse_overrides([text])


def test_a_key_set_twice_is_refused() -> None:
    with pytest.raises(ConfigError, match="given twice"):
        parse_overrides(["a.b=1", "a.b=2"])


def test_overrides_go_to_their_dot_paths_in_a_copy() -> None:
    raw = {"agent_options": {"MiniBatchSize": 128}, "evaluator": None, "seed": 0}
    result = apply_overrides(raw, {"agent_options.MiniBatchSize": 64, "evaluator.NumEpisodes": 2, "x.y.z": 1})
    assert result == {
        "agent_options": {"MiniBatchSize": 64},
        "evaluator": {"NumEpisodes": 2},
        "seed": 0,
        "x": {"y": {"z": 1}},
    }
    assert raw == {"agent_options": {"MiniBatchSize": 128}, "evaluator": None, "seed": 0}
    with pytest.raises(ConfigError, match="seed is 0 in the config, not a mapping"):
        apply_overrides(raw, {"seed.value": 1})


def test_runs_are_the_cross_product_named_after_what_varies(tmp_path: Path) -> None:
    overrides = {"agent_options.MiniBatchSize": (64, 128), "env_config.plant": ("tutorial",), "a.Rate": (1, 2)}
    runs = expand_runs((0, 1, 2), overrides)
    assert len(runs) == 2 * 1 * 2 * 3
    assert len({run.name for run in runs}) == len(runs)
    assert runs[0] == Run(
        "MiniBatchSize=64_Rate=1_seed0",
        0,
        {"agent_options.MiniBatchSize": 64, "env_config.plant": "tutorial", "a.Rate": 1},
    )
    assert [run.seed for run in runs[:3]] == [0, 1, 2]  # seeds vary fastest
    same_leaf = expand_runs((0,), {"agent_options.LearnRate": (1, 2), "critic.LearnRate": (3, 4)})
    assert same_leaf[0].name == "agent_options.LearnRate=1_critic.LearnRate=3_seed0"
    assert [run.name for run in expand_runs((3,), {})] == ["seed3"]


def test_planned_runs_carry_their_seed_and_directory(tmp_path: Path) -> None:
    raw = load_yaml(DQN_MOTOR)
    runs = expand_runs((0, 1), parse_overrides(["agent_options.MiniBatchSize=32,64"]))
    planned = plan_runs(raw, runs, tmp_path)
    assert [p.mapping["agent_options"]["MiniBatchSize"] for p in planned] == [32, 32, 64, 64]
    assert [p.mapping["seed"] for p in planned] == [0, 1, 0, 1]
    assert planned[2].output_dir == tmp_path / "runs" / "MiniBatchSize=64_seed0"
    assert planned[2].mapping["output_dir"] == str(planned[2].output_dir)
    assert planned[0].max_episodes == raw["training_options"]["MaxEpisodes"]
    assert raw["agent_options"]["MiniBatchSize"] == 128  # the file's mapping is untouched


@pytest.mark.parametrize(
    "override, says",
    [
        ("agent_options.MiniBatchSiz=64", "MiniBatchSiz"),
        ("training_options.Nope=1", "Nope"),
        ("nope=1", "nope"),
        ("env_config.nope=1", "nope"),
        ("training_options.MaxEpisodes=-3", "max_episodes"),
        ("agent=ppo2", "agent"),
    ],
)
def test_a_key_or_value_the_schema_refuses_names_the_run_and_the_key(tmp_path: Path, override: str, says: str) -> None:
    runs = expand_runs((0,), parse_overrides([override]))
    with pytest.raises(ConfigError, match=says) as error:
        plan_runs(load_yaml(DQN_MOTOR), runs, tmp_path)
    assert str(error.value).startswith("run seed0: ")


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--seeds", "2-1"], "--seeds"),
        (["--set", "agent_options.MiniBatchSiz=64"], "MiniBatchSiz"),
        (["--set", "seed=1,2"], "--seeds"),
        (["--workers", "0"], "--workers"),
        (["--workers", "2", "--address", "10.0.0.1:6379"], "--workers"),
    ],
)
def test_the_cli_refuses_bad_input_in_one_line_before_ray_starts(
    argv: list[str], says: str, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rl_hil.training.sweep_ray as sweep_ray

    def never(*args, **kwargs):
        raise AssertionError("Ray was started for a sweep refused at the edge")

    monkeypatch.setattr(sweep_ray, "sweep_on_ray", never)
    assert main(["sweep", str(DQN_MOTOR), "--out", str(tmp_path), *argv]) == 2
    message = capsys.readouterr().err
    assert message.startswith("rl-hil sweep: ") and says in message
    assert message.count("\n") == 1


def test_a_missing_config_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["sweep", str(tmp_path / "none.yaml"), "--out", str(tmp_path)]) == 2
    assert "none.yaml" in capsys.readouterr().err


def test_importing_the_sweep_starts_no_ray() -> None:
    code = "import sys, rl_hil.cli, rl_hil.training.sweep, rl_hil.training.sweep_ray; print('ray' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def _row(name: str, success: bool, best: float | None, steps: int, status: str = "max_episodes") -> dict:
    return {
        "name": name,
        "seed": 0,
        "overrides": {"agent_options.MiniBatchSize": 64},
        "status": status,
        "success": success,
        "best_evaluation": best,
        "last_evaluation": best,
        "total_steps": steps,
        "episodes": 3,
        "wall_time_s": 1.25,
        "checkpoint": f"/runs/{name}/checkpoint.pt",
        "error": None,
    }


def test_the_best_run_is_success_first_then_evaluation_then_fewer_steps() -> None:
    assert best_run([_row("a", False, 900.0, 10), _row("b", True, 10.0, 10)])["name"] == "b"
    assert best_run([_row("a", True, 5.0, 10), _row("b", True, 10.0, 99)])["name"] == "b"
    assert best_run([_row("a", True, 5.0, 10), _row("b", True, 5.0, 9)])["name"] == "b"
    assert best_run([_row("a", False, None, 10), _row("b", False, -1e6, 99)])["name"] == "b"
    failed = {**_row("f", False, None, 0, status="failed"), "checkpoint": None, "success": False}
    cancelled = {**_row("c", True, 1e9, 1, status="cancelled")}
    assert best_run([failed, cancelled, _row("a", False, None, 10)])["name"] == "a"
    assert best_run([failed]) is None and best_run([]) is None


def test_the_table_shows_every_run_the_best_and_errors() -> None:
    failed = {**_row("broken", False, None, 0, status="failed"), "error": "ConfigError: SampleTime"}
    rows = [_row("fast", True, 12.5, 400), _row("slow", False, -3.25, 900), failed]
    lines = results_table(rows, best="fast").splitlines()
    for header in ("run", "seed", "overrides", "wall s", "env steps", "episodes", "success", "last eval"):
        assert header in lines[0]
    assert lines[1].startswith("* fast") and "12.50" in lines[1] and "400" in lines[1] and "yes" in lines[1]
    assert lines[2].startswith("  slow") and "-3.25" in lines[2] and "MiniBatchSize=64" in lines[2]
    assert lines[3].startswith("  broken") and "failed" in lines[3]
    assert lines[4].strip() == "error: ConfigError: SampleTime"


def test_results_are_written_as_json_and_csv(tmp_path: Path) -> None:
    rows = [_row("a", True, 1.5, 10), _row("b", False, None, 20)]
    json_path, csv_path = write_results(tmp_path, Path("config.yaml"), rows, "a")
    document = json.loads(json_path.read_text())
    assert document["best"] == "a" and document["config"] == "config.yaml" and document["runs"] == rows
    with csv_path.open() as stream:
        table = list(csv.DictReader(stream))
    assert [r["name"] for r in table] == ["a", "b"]
    assert json.loads(table[0]["overrides"]) == {"agent_options.MiniBatchSize": 64}


def test_a_run_reports_its_first_record_its_evaluations_and_otherwise_twice_a_second() -> None:
    from rl_hil.training.sweep import ReportThrottle

    throttle = ReportThrottle(min_interval_s=0.5)
    plain, evaluated = {"EvaluationStatistic": None}, {"EvaluationStatistic": 4.0}
    sent = [throttle.due(record, t) for record, t in [
        (plain, 0.0), (plain, 0.1), (plain, 0.49), (evaluated, 0.52), (plain, 0.6), (plain, 1.02), (plain, 1.1),
    ]]  # fmt: skip
    assert sent == [True, False, False, True, False, True, False]  # the interval counts from the last sent


def test_progress_board_keeps_each_runs_latest_record() -> None:
    board = ProgressBoard()
    record = {"episode": 1, "TotalAgentSteps": 50, "EpisodeReward": -1.0, "AverageReward": -1.0}
    board.report("a", record)
    board.report("a", {**record, "episode": 2, "EvaluationStatistic": 3.5})
    assert board.snapshot()["a"]["episode"] == 2
    assert progress_text(board.snapshot()["a"], 5).startswith("episode 2/5, 50 steps")
    assert progress_text(board.snapshot()["a"], 5).endswith("eval 3.50")
    assert progress_text(None, 5) == "waiting"


def test_a_run_that_fails_gives_a_row_with_its_error(tmp_path: Path) -> None:
    """The trainer refuses an agent SampleTime that differs from the env's: that run's row says so."""
    runs = expand_runs((0,), parse_overrides(["agent_options.SampleTime=0.02"]))
    (planned,) = plan_runs(load_yaml(DQN_MOTOR), runs, tmp_path)
    row = train_one(planned)
    assert row["status"] == "failed" and row["success"] is False
    assert "SampleTime" in row["error"] and row["name"] == "seed0" and row["checkpoint"] is None


TINY = [
    "training_options.MaxEpisodes=2",
    "training_options.MaxStepsPerEpisode=50",
    "evaluator.EvaluationFrequency=1",
    "evaluator.NumEpisodes=1",
    "evaluator.max_steps_per_episode=50",
    "agent_options.MiniBatchSize=32",
]


def _episode_rewards(path: Path) -> list[float]:
    return [json.loads(line)["EpisodeReward"] for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.skipif(RAY_MISSING, reason="ray is not installed (ray==2.60.0, a dependency of rl-hil sweep)")
def test_a_sweep_on_a_local_ray_of_two_workers_keeps_the_best_run_which_retrains(tmp_path: Path) -> None:
    """In a process of its own (Ray is started there, on loopback: the sweep stops otherwise)."""
    out = tmp_path / "sweep"
    sets = [arg for value in TINY for arg in ("--set", value)]
    command = [sys.executable, "-m", "rl_hil.cli", "sweep", str(DQN_MOTOR), "--seeds", "0-1", *sets]
    result = subprocess.run(
        [*command, "--workers", "2", "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=180
    )
    assert result.returncode == 0, result.stdout + result.stderr
    document = json.loads((out / "sweep.json").read_text())
    rows = document["runs"]
    assert [row["name"] for row in rows] == ["seed0", "seed1"] and [row["seed"] for row in rows] == [0, 1]
    for row in rows:
        # StopTrainingValue 880 is not reached in 2 episodes: MaxEpisodes ends each run, no success.
        assert row["status"] == "max_episodes" and row["success"] is False, row
        assert row["episodes"] == 2 and row["total_steps"] == 100
        assert row["overrides"]["agent_options.MiniBatchSize"] == 32
        evaluations = [
            json.loads(line)["EvaluationStatistic"]
            for line in Path(row["checkpoint"]).with_name("episodes.jsonl").read_text().splitlines()
        ]
        assert row["last_evaluation"] == evaluations[-1] and row["best_evaluation"] == max(evaluations)
    best = max(rows, key=lambda row: row["best_evaluation"])
    assert document["best"] == best["name"]
    table = result.stdout.splitlines()
    assert any(line.startswith(f"* {best['name']} ") for line in table)
    assert sum(line.startswith(("* seed", "  seed")) for line in table) == 2
    for name in ("seed0", "seed1"):
        assert any(line.startswith(f"{name}: episode ") for line in table)  # progress from the actor
    with (out / "sweep.csv").open() as stream:
        assert [r["name"] for r in csv.DictReader(stream)] == ["seed0", "seed1"]

    kept = out / "best"
    for name in ("checkpoint.pt", "agent.pt", "policy.npz", "config.yaml", "episodes.jsonl"):
        assert (kept / name).is_file(), name
    config = load_yaml(kept / "config.yaml")
    assert config["seed"] == best["seed"] and config["training_options"]["MaxEpisodes"] == 2
    assert main(["train", str(kept / "config.yaml"), "--no-progress"]) == 0
    assert _episode_rewards(Path(config["output_dir"]) / "episodes.jsonl") == _episode_rewards(kept / "episodes.jsonl")
