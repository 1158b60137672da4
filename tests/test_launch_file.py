"""resource/launch/loop.launch.py starts what ``rl-hil bringup`` starts: the same processes in the
same order, the same executables and arguments, the same parameter files with the same content
(both take them from rl_hil_nodes.run_description). ros2 launch is not installed here: the file is
imported with small stand-ins for ``launch`` and ``launch_ros`` that record the actions it makes,
and bringup's processes are recorded instead of started."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
import types
from pathlib import Path

import pytest
import yaml

from rl_hil_nodes import bringup
from rl_hil_nodes.run_description import REPO, RunPaths, load_config

LAUNCH_FILE = REPO / "resource/launch/loop.launch.py"


class Recorded:
    """A launch action or description: what it was made with."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


def fake_module(name: str, **classes: type) -> types.ModuleType:
    module = types.ModuleType(name)
    for class_name, base in classes.items():
        setattr(module, class_name, type(class_name, (base,), {}))
    return module


@pytest.fixture
def launch_file(monkeypatch):
    """loop.launch.py imported against recording stand-ins of launch and launch_ros."""
    modules = {
        "launch": fake_module("launch", LaunchDescription=Recorded),
        "launch.actions": fake_module("launch.actions", DeclareLaunchArgument=Recorded, ExecuteProcess=Recorded,
                                      OpaqueFunction=Recorded),  # fmt: skip
        "launch_ros": fake_module("launch_ros"),
        "launch_ros.actions": fake_module("launch_ros.actions", LifecycleNode=Recorded, Node=Recorded),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("rl_hil_loop_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def launched(launch_file, out: Path) -> tuple[dict[str, str], list[Recorded]]:
    """(the declared arguments' defaults, the actions made for a run under ``out``)."""
    (entities,) = launch_file.generate_launch_description().args
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities[:-1]}
    opaque = entities[-1]
    assert type(opaque).__name__ == "OpaqueFunction"
    context = types.SimpleNamespace(launch_configurations={"config": "", "policy": "", "out": str(out)})
    return declared, opaque.kwargs["function"](context)


class StartedChild:
    """Stands in for bringup.Child: records the argv; the board 'writes' its terminal's path."""

    started: list[tuple[str, list[str]]] = []

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log_dir: Path) -> None:
        StartedChild.started.append((name, argv))
        if name == "virtual_qube":
            port_file = Path(argv[argv.index("--port-file") + 1])
            port_file.write_text("/dev/pts/99\n")

    def exited(self) -> int | None:
        return None


def started_by_bringup(monkeypatch, out: Path) -> tuple[Path, list[tuple[str, list[str]]]]:
    StartedChild.started = []
    monkeypatch.setattr(bringup, "Child", StartedChild)
    run = bringup.Bringup(load_config(REPO / "config/bringup.yaml", {"output_dir": str(out)}))
    run._start_children()
    return run.run_dir, StartedChild.started


def params_content(path: str, run_dir: Path) -> object:
    """A parameter file's content with its run directory written as RUN (the two runs differ there)."""
    return yaml.safe_load(Path(path).read_text().replace(str(run_dir), "RUN"))


def test_the_launch_file_starts_what_bringup_starts(launch_file, monkeypatch, tmp_path):
    declared, actions = launched(launch_file, tmp_path / "launch")
    assert set(declared) == {"config", "policy", "out"}
    launch_run = Path(actions[0].kwargs["cmd"][actions[0].kwargs["cmd"].index("--port-file") + 1]).parent
    bringup_run, started = started_by_bringup(monkeypatch, tmp_path / "bringup")
    names = [a.kwargs["name"] for a in actions]
    assert names == [name for name, _ in started] == ["virtual_qube", "recorder", "plant_node", "policy_node"]
    for action, (name, argv) in zip(actions, started, strict=True):
        if name == "virtual_qube":  # not a ROS node: the very command bringup runs
            assert type(action).__name__ == "ExecuteProcess"
            assert [a.replace(str(launch_run), "RUN") for a in action.kwargs["cmd"]] == [
                a.replace(str(bringup_run), "RUN") for a in argv
            ]
            continue
        assert type(action).__name__ == ("LifecycleNode" if name != "recorder" else "Node")
        assert action.kwargs["package"] == "rl_hil" and action.kwargs["executable"] == name
        assert argv[:4] == [sys.executable, "-m", f"rl_hil_nodes.{name}", "--ros-args"]
        bringup_files = argv[5::2]
        assert argv[4::2] == ["--params-file"] * len(bringup_files)
        launch_files = action.kwargs["parameters"]
        assert [Path(f).name for f in launch_files] == [Path(f).name for f in bringup_files]
        assert [params_content(f, launch_run) for f in launch_files] == [
            params_content(f, bringup_run) for f in bringup_files
        ]
        # ros2 launch finds the executable where ros2 run does: lib/rl_hil/<name>, installed from resource/lib
        assert (REPO / "resource/lib" / name).is_file()
    for run_dir in (launch_run, bringup_run):
        assert RunPaths(run_dir).key_file.stat().st_mode & 0o077 == 0  # both runs have their own key, 0600


def test_a_launch_argument_reaches_the_run(launch_file, tmp_path):
    policy = REPO / "models/ddpg_qube/policy.npz"
    (entities,) = launch_file.generate_launch_description().args
    context = types.SimpleNamespace(launch_configurations={"policy": str(policy), "out": str(tmp_path)})
    actions = entities[-1].kwargs["function"](context)
    policy_node = next(a for a in actions if a.kwargs["name"] == "policy_node")
    wiring = yaml.safe_load(Path(policy_node.kwargs["parameters"][-1]).read_text())
    assert wiring["policy_node"]["ros__parameters"]["policy_file"] == str(policy.resolve())
    assert Path(policy_node.kwargs["parameters"][-1]).parent.parent == tmp_path


def test_the_launch_file_is_installed_where_ros2_launch_finds_it():
    table = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    assert table["share/rl_hil/launch"] == ["resource/launch/loop.launch.py"]
