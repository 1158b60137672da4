"""The YAML files in config/envs/ load into the registered envs and match the code's defaults."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import yaml

import rl_hil.envs  # noqa: F401  (registers the ids)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config" / "envs"


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.yaml")), ids=lambda p: p.name)
def test_env_yaml_builds_the_default_env(path):
    spec = yaml.safe_load(path.read_text())
    env = gym.make(spec["id"], config=spec["config"]).unwrapped
    default = gym.make(spec["id"]).unwrapped
    assert env.config == default.config


def test_every_registered_env_has_a_yaml():
    ids = {yaml.safe_load(p.read_text())["id"] for p in CONFIG_DIR.glob("*.yaml")}
    assert ids == set(rl_hil.envs.ENV_IDS)
