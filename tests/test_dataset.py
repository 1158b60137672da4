"""rl_hil.data.dataset: transitions rebuilt from loop bags carry the env's observations, actions and
rewards for the logged states; episodes split at cutoffs, gaps and re-arms; terminated only on the
arm limit; every dropped message counted by reason; bad bags and policies refused with a clear
message and nothing written."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_loop_bag import POLICY, lockstep_bag, message_stamp_ns, policy_copy, rewrite_bag

from rl_hil.agents.export import load_policy
from rl_hil.bag import SplitBagWriter
from rl_hil.cli import main
from rl_hil.data.dataset import build_dataset
from rl_hil.data.loop_bag import read_loop_bag
from rl_hil.data.summary import format_summary, summarize
from rl_hil.data.transitions import DatasetError, TransitionDataset
from rl_hil.envs.qube import QubeSwingUpEnv, qube_observation, qube_reward
from rl_hil.plants.qube import wrap_angle
from rl_hil.safety.cutoffs import SafetyLimits, cutoff_code

STEP_NS = 10_000_000


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    plain = lockstep_bag(root / "plain", episode_s=2.5, seed=1)  # swings up after about 1.8 s
    assert plain[0].cutoff is None and plain[0].steps == 250 and plain[0].time_to_upright_s is not None
    arm = lockstep_bag(root / "arm", episode_s=2.0, safety=SafetyLimits(arm_limit_deg=math.degrees(0.5)))
    assert arm[0].cutoff == "arm_limit"
    noisy = lockstep_bag(root / "noisy", episode_s=0.5, exploration_std_v=0.5, safety=SafetyLimits(voltage_band_v=14.0))
    assert noisy[0].cutoff is None
    return {"plain": root / "plain", "arm": root / "arm", "noisy": root / "noisy"}


def _env() -> QubeSwingUpEnv:
    return QubeSwingUpEnv(load_policy(POLICY).metadata["env_config"])


def test_transitions_are_the_envs_on_the_logged_states(bags: dict[str, Path]) -> None:
    dataset, report = build_dataset([bags["plain"]], POLICY)
    log = read_loop_bag(bags["plain"])
    n = log.samples - 1
    assert len(dataset) == n and report.samples_read == report.samples_kept == log.samples
    assert [span[1:] for span in dataset.episodes()] == [(0, n, False)]
    assert not dataset.terminated.any() and dataset.truncated.tolist() == [False] * (n - 1) + [True]
    assert dict(report.episode_ends) == {"end_of_bag": 1} and not report.dropped

    env = _env()
    cfg = env.config
    states, next_states = log.sample_states[:-1], log.sample_states[1:]
    np.testing.assert_array_equal(dataset.states, states)
    np.testing.assert_array_equal(dataset.next_states, next_states)
    np.testing.assert_array_equal(dataset.observations, qube_observation(*states.T, cfg.observation))
    np.testing.assert_array_equal(dataset.next_observations, qube_observation(*next_states.T, cfg.observation))
    np.testing.assert_array_equal(dataset.actions, [env.action_from_voltage(v) for v in log.command_v[:-1]])
    rewards = [qube_reward(*(float(x) for x in s), float(v), cfg.reward) for s, v in zip(next_states, log.command_v)]
    np.testing.assert_array_equal(dataset.rewards, np.float32(rewards))
    # ... and that function is the documented one: r = −(q_θ min(|θ|,π)² + q_α α² + q_θ̇ θ̇² + q_α̇ α̇² + r_V V²) + flag·upright
    w, (th, al, td, ad), v = cfg.reward, next_states.T, log.command_v[:-1]
    by_hand = -(
        w.theta * np.minimum(np.abs(th), math.pi) ** 2
        + w.alpha * wrap_angle(al) ** 2
        + w.theta_dot * td**2
        + w.alpha_dot * ad**2
        + w.voltage * v**2
    ) + w.flag * (np.abs(wrap_angle(al)) < w.upright_band_rad)
    np.testing.assert_allclose(dataset.rewards, by_hand, rtol=1e-6, atol=1e-7)
    assert dataset.rewards.max() == pytest.approx(1.0, abs=0.01), "the run swings up: the flag is earned"
    np.testing.assert_array_equal(dataset.raw_actions, log.detail_raw_action[:-1])
    np.testing.assert_array_equal(dataset.stamps_ns, log.sample_stamp_ns[:-1])
    np.testing.assert_allclose(dataset.dt_s, 0.01, rtol=1e-9)
    assert dataset.observations.dtype == np.float32 and dataset.actions.shape == (n, 1)
    assert dataset.env_id == "rl_hil/QubeSwingUp-v0" and dataset.observation_names == tuple(env.observation_names)


def test_action_is_the_command_sent_with_exploration_noise(bags: dict[str, Path]) -> None:
    dataset, _ = build_dataset([bags["noisy"]], POLICY)
    actor_v = 12.0 * dataset.raw_actions
    assert np.max(np.abs(dataset.requested_v - actor_v)) > 0.1, "the noise is in the requested voltage"
    np.testing.assert_allclose(dataset.command_v, np.clip(dataset.requested_v, -12.0, 12.0), atol=1e-12)
    np.testing.assert_allclose(dataset.actions[:, 0], dataset.command_v / 12.0, atol=1e-7)


def test_arm_limit_terminates_and_the_penalty_follows_the_env_config(bags: dict[str, Path], tmp_path: Path) -> None:
    dataset, report = build_dataset([bags["arm"]], POLICY)
    log = read_loop_bag(bags["arm"])
    first_cut = int(np.argmax(log.detail_cutoff_code != 0))
    assert log.detail_cutoff_code[first_cut] == cutoff_code("arm_limit")
    assert abs(log.sample_states[first_cut, 0]) > 0.5
    assert len(dataset) == first_cut, "transitions up to the sample that hit the limit"
    assert dataset.terminated.tolist() == [False] * (first_cut - 1) + [True] and not dataset.truncated.any()
    assert dict(report.episode_ends) == {"arm_limit": 1} and dict(report.cutoff_events) == {"arm_limit": 1}
    assert report.not_controlled["cutoff_arm_limit"] == log.samples - first_cut
    np.testing.assert_array_equal(dataset.next_states[-1], log.sample_states[first_cut])

    resolved = dict(load_policy(POLICY).metadata["env_config_resolved"], terminate_on_safety_limits=True)
    penalized = policy_copy(tmp_path / "terminating.npz", env_config_resolved=resolved)
    charged, _ = build_dataset([bags["arm"]], penalized)
    np.testing.assert_array_equal(charged.rewards[:-1], dataset.rewards[:-1])
    assert charged.rewards[-1] == pytest.approx(dataset.rewards[-1] - 100.0)


def _faulty_copy(source: Path, target: Path) -> Path:
    """The plain run with a recorder's and a loop's troubles (sample k = k-th 10 ms sample):
    0–9 not answered (policy not active yet), 50 lost, 80 twice, a stale copy of 20 after 120,
    missed_deadline latched on 100–109 (0 V) and re-armed at 110, 130 non-finite."""
    first = read_loop_bag(source).sample_stamp_ns[0]
    kept = {}

    def edit(topic, bag_ns, msg):
        k = (message_stamp_ns(topic, msg) - first) // STEP_NS
        if topic == "/joint_states":
            kept.setdefault(k, msg)
            if k == 50:
                return []
            if k == 80:
                return [(topic, bag_ns, msg), (topic, bag_ns + 5, msg)]
            if k == 120:
                return [(topic, bag_ns, msg), (topic, bag_ns + 5, kept[20])]
            if k == 130:
                return [(topic, bag_ns, dataclasses.replace(msg, velocity=np.array([math.nan, 0.0])))]
        elif topic in ("/voltage_command", "/policy/detail"):
            if k < 10:
                return []
            if 100 <= k < 110 and topic == "/voltage_command":
                return [(topic, bag_ns, dataclasses.replace(msg, effort=np.array([0.0])))]
            if 100 <= k < 110:
                data = msg.data.copy()
                data[3], data[4] = 0.0, cutoff_code("missed_deadline")
                return [(topic, bag_ns, dataclasses.replace(msg, data=data))]
        return [(topic, bag_ns, msg)]

    return rewrite_bag(source, target, edit)


def test_episodes_split_at_gaps_cutoffs_and_rearms_and_drops_are_counted(bags: dict[str, Path], tmp_path: Path) -> None:
    bag = _faulty_copy(bags["plain"], tmp_path / "faulty")
    dataset, report = build_dataset([bag], POLICY)
    first = read_loop_bag(bags["plain"]).sample_stamp_ns[0]
    spans = dataset.episodes()
    starts = [int((dataset.stamps_ns[span.start] - first) // STEP_NS) for span in spans]
    lasts = [int((dataset.stamps_ns[span.stop - 1] - first) // STEP_NS) for span in spans]
    assert list(zip(starts, lasts)) == [(10, 48), (51, 99), (110, 128), (131, 248)]
    assert len(dataset) == 39 + 49 + 19 + 118
    assert not dataset.terminated.any() and dataset.truncated.sum() == 4
    assert np.all(dataset.truncated[[span.stop - 1 for span in spans]])
    assert dict(report.episode_ends) == {"gap": 2, "cutoff_missed_deadline": 1, "end_of_bag": 1}
    assert dict(report.dropped) == {
        "before_first_command": 10,
        "duplicate_stamp": 1,
        "out_of_order_stamp": 1,
        "non_finite_state": 1,
        "command_without_sample": 2,
        "detail_without_sample": 2,
    }
    assert dict(report.not_controlled) == {"cutoff_missed_deadline": 10}
    assert dict(report.cutoff_events) == {"missed_deadline": 1}
    assert dict(report.notes) == {"controlled_without_next_sample": 3}
    assert report.samples_read == 251 and report.samples_kept == 251 - 3 - 10
    assert dataset.episode_ids.tolist() == sorted(dataset.episode_ids.tolist())
    assert np.all(dataset.dt_s == pytest.approx(0.01))


def test_bags_in_order_split_or_not(bags: dict[str, Path], tmp_path: Path) -> None:
    split = rewrite_bag(bags["plain"], tmp_path / "split", max_split_duration_s=0.4)
    assert len(list(split.glob("*.mcap"))) >= 3
    whole, _ = build_dataset([bags["plain"]], POLICY)
    parts, _ = build_dataset([split], POLICY)
    np.testing.assert_array_equal(parts.observations, whole.observations)
    np.testing.assert_array_equal(parts.rewards, whole.rewards)
    both, report = build_dataset([bags["arm"], split], POLICY)
    assert both.bag_paths == (str(bags["arm"]), str(split))
    assert [span.episode_id for span in both.episodes()] == [0, 1]
    assert both.bag_index.tolist() == [0] * (len(both) - len(whole)) + [1] * len(whole)
    assert dict(report.episode_ends) == {"arm_limit": 1, "end_of_bag": 1}


def test_save_and_load(bags: dict[str, Path], tmp_path: Path) -> None:
    dataset, report = build_dataset([bags["arm"]], POLICY)
    path = dataset.save(tmp_path / "data" / "transitions.npz")
    assert [p.name for p in path.parent.iterdir()] == ["transitions.npz"], "no temporary file left"
    loaded = TransitionDataset.load(path)
    for field in dataclasses.fields(TransitionDataset):
        expected, got = getattr(dataset, field.name), getattr(loaded, field.name)
        if isinstance(expected, np.ndarray):
            np.testing.assert_array_equal(got, expected, err_msg=field.name)
            assert got.dtype == expected.dtype, field.name
        else:
            assert got == expected, field.name
    with pytest.raises(DatasetError, match="not a dataset file"):
        TransitionDataset.load(POLICY)


def test_summary_counts_coverage_and_drops(bags: dict[str, Path], tmp_path: Path) -> None:
    bag = _faulty_copy(bags["plain"], tmp_path / "faulty")
    dataset, report = build_dataset([bag, bags["arm"]], POLICY)
    summary = summarize(dataset, report)
    json.dumps(summary, allow_nan=False)
    counts = summary["counts"]
    assert counts["transitions"] == len(dataset) and counts["episodes"] == 5
    assert counts["terminated"] == 1 and counts["truncated"] == 4
    assert counts["duration_s"] == pytest.approx(0.01 * len(dataset))
    coverage = summary["coverage"]
    assert 0.0 < coverage["alpha_alpha_dot"] < 1.0 and 0.0 < coverage["theta_theta_dot"] < 1.0
    upright = np.abs(wrap_angle(dataset.states[:, 1])) < math.radians(10.0)
    assert coverage["upright_fraction"] == pytest.approx(upright.mean()) and upright.any()
    assert summary["ranges"]["theta_rad"] == [dataset.states[:, 0].min(), dataset.states[:, 0].max()]
    assert summary["cutoffs"] == {"arm_limit": 1, "missed_deadline": 1}
    assert summary["dropped"]["before_first_command"] == 10
    text = format_summary(summary)
    for line in ("transitions", "(wrap α, α̇)", "missed_deadline", "before_first_command", "arm_limit"):
        assert line in text


# -- bad input ------------------------------------------------------------------------------------


def _copy(bag: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(bag, tmp_path / bag.name))


def test_damaged_storage_is_named(bags: dict[str, Path], tmp_path: Path) -> None:
    bag = _copy(bags["plain"], tmp_path)
    (split,) = bag.glob("*.mcap")
    data = split.read_bytes()
    split.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=rf"bag {bag}: storage file {split.name} is truncated"):
        build_dataset([bags["arm"], bag], POLICY)
    split.write_bytes(np.random.default_rng(0).bytes(len(data)))
    with pytest.raises(DatasetError, match=rf"{split.name} is not an MCAP file"):
        build_dataset([bag], POLICY)


def test_missing_bag_and_missing_topic(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="does not exist"):
        build_dataset([tmp_path / "nowhere"], POLICY)
    with pytest.raises(DatasetError, match="not a rosbag2 bag"):
        build_dataset([tmp_path], POLICY)
    with SplitBagWriter(
        tmp_path / "two_topics",
        {"joint_states": "sensor_msgs/msg/JointState", "voltage_command": "sensor_msgs/msg/JointState"},
        fsync=False,
    ):
        pass
    with pytest.raises(DatasetError, match=r"has no topic /policy/detail"):
        build_dataset([tmp_path / "two_topics"], POLICY)
    with SplitBagWriter(
        tmp_path / "wrong_type",
        {
            "joint_states": "sensor_msgs/msg/JointState",
            "voltage_command": "std_msgs/msg/Float64",
            "policy/detail": "std_msgs/msg/Float64MultiArray",
        },
        fsync=False,
    ):
        pass
    with pytest.raises(DatasetError, match=r"/voltage_command is std_msgs/msg/Float64, the loop's is sensor_msgs"):
        build_dataset([tmp_path / "wrong_type"], POLICY)


def test_policy_files_that_do_not_fit(bags: dict[str, Path], tmp_path: Path) -> None:
    names = list(load_policy(POLICY).observation_names)
    swapped = policy_copy(tmp_path / "swapped.npz", observation_names=[names[1], names[0], *names[2:]])
    with pytest.raises(DatasetError, match=r"swapped.npz cannot be used: .*observation layout"):
        build_dataset([bags["plain"]], swapped)
    resolved = dict(load_policy(POLICY).metadata["env_config_resolved"], sample_time_s=0.002)
    fast = policy_copy(tmp_path / "fast.npz", sample_time_s=0.002, env_config_resolved=resolved)
    with pytest.raises(DatasetError, match=r"samples come every 10.000 ms, the policy .* runs every 2.000 ms"):
        build_dataset([bags["plain"]], fast)
    with pytest.raises(DatasetError, match="does not exist"):
        build_dataset([bags["plain"]], tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(DatasetError, match="junk.npz cannot be used: .*not a valid rl_hil policy file"):
        build_dataset([bags["plain"]], tmp_path / "junk.npz")


def test_empty_dataset_says_why(bags: dict[str, Path], tmp_path: Path) -> None:
    unanswered = rewrite_bag(
        bags["plain"], tmp_path / "unanswered", lambda t, b, m: [(t, b, m)] if t == "/joint_states" else []
    )
    with pytest.raises(
        DatasetError,
        match=r"no transitions in .*250 samples read, 0 kept; dropped: before_first_command 250.*policy node active",
    ):
        build_dataset([unanswered], POLICY)
    latched = rewrite_bag(
        bags["plain"],
        tmp_path / "latched",
        lambda t, b, m: [(t, b, dataclasses.replace(m, data=np.r_[m.data[:4], 4.0]) if t == "/policy/detail" else m)],
    )
    with pytest.raises(DatasetError, match=r"not controlled: cutoff_non_finite_action 250"):
        build_dataset([latched], POLICY)


# -- command line ---------------------------------------------------------------------------------


def test_cli_prints_and_writes(bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out_json, out_npz = tmp_path / "out" / "dataset.json", tmp_path / "out" / "transitions.npz"
    args = ["dataset", str(bags["plain"]), str(bags["arm"]), "--policy", str(POLICY)]
    assert main([*args, "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "transitions" in printed and "arm_limit" in printed
    assert json.loads(out_json.read_text())["counts"]["episodes"] == 2
    assert len(TransitionDataset.load(out_npz)) == json.loads(out_json.read_text())["counts"]["transitions"]
    assert sorted(p.name for p in out_json.parent.iterdir()) == ["dataset.json", "transitions.npz"]


def test_cli_error_writes_nothing(bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    code = main(
        [
            "dataset",
            str(tmp_path / "nowhere"),
            "--policy",
            str(POLICY),
            "--out",
            str(out),
        ]
    )
    assert code == 2 and "does not exist" in capsys.readouterr().err
    assert not out.exists()
