"""Rendering of the envs: gymnasium's checker and vector API, frames that show the state with the
plant's sign conventions, stepping unchanged by rendering, video recording, SB3's make_vec_env."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports pyplot: no window in tests

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rl_hil.envs import ENV_IDS, QubeSwingUpVectorEnv
from rl_hil.envs.render import QUBE_FRAME_PX

QUBE_ID = "rl_hil/QubeSwingUp-v0"
HANGING = (0.0, np.pi, 0.0, 0.0)
UPRIGHT = (0.0, 0.0, 0.0, 0.0)


def _frame_after(env: gym.Env, state: tuple[float, ...]) -> np.ndarray:
    env.reset(seed=0, options={"state": state})
    return env.render()


def _centroid(frame: np.ndarray, rgb: tuple[int, int, int], columns: slice) -> tuple[float, float]:
    """(x, y) pixel centroid, y downwards, of the pixels within 30 of ``rgb`` in ``columns``."""
    part = frame[:, columns].astype(int)
    ys, xs = np.nonzero(np.abs(part - np.array(rgb)).sum(axis=2) < 30)
    assert xs.size > 20, f"no {rgb} pixels drawn"
    return float(xs.mean()) + (columns.start or 0), float(ys.mean())


def _pixel_of_origin(env: gym.Env, axes_index: int) -> tuple[float, float]:
    figure = env.unwrapped._drawing.picture.figure
    x, y = figure.axes[axes_index].transData.transform((0.0, 0.0))
    return float(x), float(figure.bbox.height - y)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_gymnasium_env_checker_passes(env_id: str, render_mode: str | None) -> None:
    env = gym.make(env_id, render_mode=render_mode)
    check_env(env.unwrapped)  # also makes the env in every declared mode and renders it
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array", "human"]
    env.close()


def test_render_fps_is_one_over_the_sample_time() -> None:
    env = gym.make(QUBE_ID, config={"sample_time_s": 0.02}).unwrapped
    assert env.metadata["render_fps"] == pytest.approx(50.0)
    assert type(env).metadata["render_fps"] == pytest.approx(100.0)  # the class keeps its default


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gymnasium_make_vec_steps_and_renders(env_id: str) -> None:
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync", render_mode="rgb_array")
    obs, _ = envs.reset(seed=0)
    envs.action_space.seed(0)
    obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert obs.shape[0] == 2 and reward.shape == (2,) and terminated.shape == truncated.shape == (2,)
    frames = envs.render()
    assert len(frames) == 2 and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames)
    envs.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_frame_is_rgb_and_follows_the_state(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    env.action_space.seed(1)
    for _ in range(30):
        env.step(env.action_space.sample())
    assert not np.array_equal(env.render(), first)
    assert np.array_equal(env.render(), env.render())  # same state, same picture
    env.close()
    assert env._drawing is None


def test_qube_frame_hanging_differs_from_upright_with_the_plant_conventions() -> None:
    env = gym.make(QUBE_ID, render_mode="rgb_array").unwrapped
    hanging, upright = _frame_after(env, HANGING), _frame_after(env, UPRIGHT)
    assert hanging.shape == (QUBE_FRAME_PX[1], QUBE_FRAME_PX[0], 3)
    assert np.abs(hanging.astype(int) - upright.astype(int)).sum(axis=2).astype(bool).sum() > 1000
    pendulum_blue, arm_grey = (31, 119, 180), (38, 38, 38)
    side, top = slice(QUBE_FRAME_PX[0] // 2, None), slice(0, QUBE_FRAME_PX[0] // 2)
    px, py = _pixel_of_origin(env, 1)  # the pivot in the side view
    for alpha, above in ((0.3, True), (np.pi - 0.3, False)):  # α > 0 leans right, α = 0 is up
        x, y = _centroid(_frame_after(env, (0.0, alpha, 0.0, 0.0)), pendulum_blue, side)
        assert x > px + 5 and (y < py - 5 if above else y > py + 5)
    x, _ = _centroid(_frame_after(env, (0.0, -0.3, 0.0, 0.0)), pendulum_blue, side)
    assert x < px - 5
    ox, oy = _pixel_of_origin(env, 0)  # the motor axis in the top view; θ = 0 is drawn up
    x, y = _centroid(_frame_after(env, (0.8, np.pi, 0.0, 0.0)), arm_grey, top)
    assert x < ox - 5 and y < oy - 5  # θ > 0: counter-clockwise seen from above
    env.close()


def _run(env_id: str, render_mode: str | None, steps: int = 50) -> tuple[list, list, dict]:
    config = {"actuator_noise_std_v": 0.2}  # stepping draws from the env's generator
    env = gym.make(env_id, config=config, render_mode=render_mode).unwrapped
    env.action_space.seed(3)
    observations, rewards = [env.reset(seed=7)[0]], []
    for _ in range(steps):
        obs, reward, *_ = env.step(env.action_space.sample())
        observations.append(obs)
        rewards.append(reward)
        if render_mode is not None:
            env.render()
    assert (env._drawing is None) == (render_mode is None)  # no figure unless a mode is set
    state = env.np_random.bit_generator.state
    env.close()
    return observations, rewards, state


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_rendering_does_not_change_stepping(env_id: str) -> None:
    plain, rendered, human = _run(env_id, None), _run(env_id, "rgb_array"), _run(env_id, "human")
    for other in (rendered, human):
        np.testing.assert_array_equal(np.array(plain[0]), np.array(other[0]))
        assert plain[1] == other[1]
        assert plain[2] == other[2]


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_human_mode_draws_without_a_window_under_agg(env_id: str) -> None:
    env = gym.make(env_id, render_mode="human")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert env.render() is None
    assert env.unwrapped._drawing is not None
    env.close()


def test_without_render_mode_render_returns_nothing() -> None:
    env = gym.make(QUBE_ID).unwrapped
    env.reset(seed=0)
    assert env.render() is None and env._drawing is None


def test_vector_env_renders_each_sub_env() -> None:
    envs = QubeSwingUpVectorEnv(3, render_mode="rgb_array")
    assert envs.metadata["render_modes"] == ["rgb_array"]
    envs.reset(seed=0)
    envs.state[1] = [np.pi, 0.0, 1.0]
    frames = envs.render()
    assert len(frames) == 3 and all(f.shape == (QUBE_FRAME_PX[1], QUBE_FRAME_PX[0], 3) for f in frames)
    assert not np.array_equal(frames[0], frames[1]) and not np.array_equal(frames[1], frames[2])
    single = gym.make(QUBE_ID, render_mode="rgb_array").unwrapped
    np.testing.assert_array_equal(frames[0], _frame_after(single, tuple(envs.state[:, 0])))
    envs.close()
    assert QubeSwingUpVectorEnv(2).render() is None


@pytest.mark.parametrize("render_mode", ["human", "ansi"])
def test_vector_env_refuses_other_render_modes(render_mode: str) -> None:
    with pytest.raises(ValueError, match="render_mode must be one of None, 'rgb_array'; got"):
        QubeSwingUpVectorEnv(2, render_mode=render_mode)


def test_record_video_writes_a_file(tmp_path) -> None:
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = gym.make(QUBE_ID, config={"episode_steps": 20}, render_mode="rgb_array")
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda episode: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    assert [p for p in tmp_path.iterdir() if p.suffix == ".mp4" and p.stat().st_size > 0]


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_stable_baselines3_make_vec_env_builds_and_steps(env_id: str) -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    envs = make_vec_env(env_id, n_envs=2, seed=0)
    envs.reset()
    obs, reward, done, _ = envs.step(np.array([envs.action_space.sample() for _ in range(2)]))
    assert obs.shape[0] == 2 and reward.shape == (2,) and done.shape == (2,)
    envs.close()
