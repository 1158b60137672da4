"""The YAML files in config/ against the code: env configs build the registered envs' defaults; the
nodes' parameter files (and bringup's overrides) set only declared parameters, typed and in range;
docs/parameters.md is what the declarations generate."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import yaml

import rl_hil.envs  # noqa: F401  (registers the ids)
from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import check_values, defaults
from rl_hil.loop.node_parameters import NODE_PARAMETERS
from rl_hil.loop.parameters_doc import COMMAND, parameters_markdown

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


# -- node parameters: the YAML files and docs/parameters.md against the one declaration -----------

REPO = Path(__file__).resolve().parents[1]
NODE_FILES = {node: REPO / "config" / f"{node}.yaml" for node in NODE_PARAMETERS}


@pytest.mark.parametrize("node", sorted(NODE_FILES))
def test_node_yaml_sets_only_declared_parameters_in_range(node):
    spec = yaml.safe_load(NODE_FILES[node].read_text())
    assert list(spec) == [node]
    values = spec[node]["ros__parameters"]
    checked = check_values(NODE_PARAMETERS[node], values, owner=f"config/{node}.yaml")
    assert set(checked) == set(values)
    for p in NODE_PARAMETERS[node]:  # what rclpy takes from --params-file: a double written 100.0
        if p.name in values:
            assert type(values[p.name]) is (list if p.item_type is not None else p.type), p.name


NODE_FILE_OVERRIDES = {"policy_node": {"policy_file"}}
"""Entries of config/<node>.yaml that set something other than the declared default."""


@pytest.mark.parametrize("node", sorted(NODE_FILES))
def test_node_yaml_repeats_no_default_of_its_own(node):
    """The files are templates of the declarations: a default changed in the dataclass must not be
    silently overridden by a stale copy in the YAML bringup passes first."""
    values = yaml.safe_load(NODE_FILES[node].read_text())[node]["ros__parameters"]
    declared_defaults = defaults(NODE_PARAMETERS[node])
    differing = {
        name
        for name, value in values.items()
        if (tuple(value) if isinstance(value, list) else value) != declared_defaults[name]
    }
    assert differing == NODE_FILE_OVERRIDES.get(node, set())


@pytest.mark.parametrize("name", ["bringup.yaml", "bringup_quanser.yaml"])
def test_bringup_yaml_node_overrides_are_declared_parameters(name):
    spec = yaml.safe_load((REPO / "config" / name).read_text())
    for node, parameters in NODE_PARAMETERS.items():
        check_values(parameters, spec.get(node) or {}, owner=f"config/{name} {node}")


def test_the_quanser_bringup_config_runs_the_plant_node_on_the_board_and_starts_no_virtual_board(tmp_path):
    from rl_hil_nodes.run_description import load_config, prepare_run

    config = load_config(REPO / "config" / "bringup_quanser.yaml", {"output_dir": str(tmp_path)})
    assert config.real_board
    processes = prepare_run(config, tmp_path)
    assert [p.name for p in processes] == ["recorder", "plant_node", "policy_node"]
    wiring = yaml.safe_load((tmp_path / "plant_node.params.yaml").read_text())["plant_node"]["ros__parameters"]
    assert wiring["backend"] == "quanser" and "slcan_port_file" not in wiring
    with pytest.raises(ConfigError, match="leave device out"):
        load_config(REPO / "config" / "bringup_quanser.yaml", {"device": {"profile": "courseware"}})


def test_a_yaml_typo_or_out_of_range_value_is_refused():
    with pytest.raises(ConfigError, match="unknown parameter.*deadline_ms"):
        check_values(NODE_PARAMETERS["policy_node"], {"deadline_ms": 10.0})
    with pytest.raises(ConfigError, match=r"voltage_limit_v must lie in \[0, 12\]"):
        check_values(NODE_PARAMETERS["plant_node"], {"voltage_limit_v": 24.0})


def test_docs_parameters_md_is_generated_from_the_declarations():
    text = (REPO / "docs" / "parameters.md").read_text()
    assert text == parameters_markdown(), f"regenerate: {COMMAND}"


def test_every_node_parameter_has_a_meaning_and_builds_its_dataclass_defaults():
    for node, parameters in NODE_PARAMETERS.items():
        assert parameters and all(p.description for p in parameters), node
        assert check_values(parameters, defaults(parameters)) == defaults(parameters)
