"""The install prefix as ROS 2 sees it: the ament index finds rl_hil, ``ros2 run rl_hil <node>`` finds
executables under lib/rl_hil, and they start on the interpreter rl_hil was installed into even from
a shell whose PATH knows nothing of the venv (a sourced ROS install puts its python3 first).

There is no ros2 CLI here; the lookup ``ros2 run`` does (ros2run.api.get_executable_paths: every
executable file under ``<prefix>/lib/<package>``, prefix from the ament index) is repeated instead.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from rl_hil import __version__
from rl_hil_nodes.ament import SOURCE_ROOT, data_files

PREFIX = Path(sys.prefix)
NODES = ("plant_node", "policy_node", "recorder")
DOMAIN_ID = "154"  # this engineer's range (150-159): subprocesses never meet another test's graph


def bare_env(**extra: str) -> dict[str, str]:
    """A shell with no venv on PATH (as after sourcing a ROS install), DDS on this host."""
    env = {
        "PATH": "/usr/bin:/bin",
        "HOME": os.environ.get("HOME", "/tmp"),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": DOMAIN_ID,
    }
    env.update(extra)
    return env


def executables(prefix: Path, package: str = "rl_hil") -> dict[str, Path]:
    """What ``ros2 run <package> <name>`` can start: executable files under <prefix>/lib/<package>."""
    found = {}
    for folder, dirs, files in os.walk(prefix / "lib" / package):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            path = Path(folder) / name
            if os.access(path, os.X_OK):
                found[name] = path
    return found


def test_every_data_file_is_in_the_install_prefix():
    missing = [
        str(PREFIX / dest / Path(name).name)
        for dest, files in data_files().items()
        for name in files
        if not (PREFIX / dest / Path(name).name).is_file()
    ]
    assert not missing, (
        f"not in {PREFIX}: {missing}; an editable install (make venv) skips data files, "
        "run `.venv/bin/python -m rl_hil_nodes.ament` after `pip install -e .`"
    )
    installed = yaml.safe_load((PREFIX / "share/rl_hil/config/plant_node.yaml").read_text())
    assert "ros__parameters" in installed["plant_node"]  # a copy made at install time: edits need a reinstall


def test_ament_index_finds_rl_hil_in_the_prefix(monkeypatch):
    from ament_index_python import get_package_prefix, get_package_share_directory, get_resource

    monkeypatch.setenv("AMENT_PREFIX_PATH", str(PREFIX))
    assert Path(get_package_prefix("rl_hil")) == PREFIX
    assert Path(get_package_share_directory("rl_hil")) == PREFIX / "share/rl_hil"
    assert (PREFIX / "share/rl_hil/package.xml").is_file()
    assert get_resource("packages", "rl_hil") == ("", str(PREFIX))


def test_ros2_run_finds_one_executable_per_node():
    assert set(executables(PREFIX)) == set(NODES)


def test_launchers_name_console_scripts_that_exist():
    import tomllib

    scripts = tomllib.loads((SOURCE_ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for node in NODES:
        text = (SOURCE_ROOT / "resource/lib" / node).read_text()
        script = text.rsplit("bin/", 1)[1].split('"', 1)[0]
        assert script in scripts and scripts[script] == f"rl_hil_nodes.{node}:main"


def test_plant_node_launcher_runs_on_the_install_interpreter_without_the_venv_on_path():
    launcher = executables(PREFIX)["plant_node"]
    done = subprocess.run([str(launcher), "--version"], env=bare_env(), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"rl_hil {__version__} plant_node"


def test_plant_node_starts_with_ros_args_and_stops_cleanly_on_sigint():
    launcher = executables(PREFIX)["plant_node"]
    process = subprocess.Popen(
        [str(launcher), "--ros-args", "-p", "backend:=sim", "-p", "control_rate_hz:=100.0"],
        env=bare_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines = []
    try:
        deadline = time.monotonic() + 60.0
        assert process.stdout is not None
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "ready (unconfigured)" in line:
                break
        assert any("ready (unconfigured)" in line for line in lines), "".join(lines)
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=20.0) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10.0)


def test_plant_node_refuses_an_out_of_range_parameter_by_name():
    launcher = executables(PREFIX)["plant_node"]
    done = subprocess.run(
        [str(launcher), "--ros-args", "-p", "voltage_limit_v:=20.0"], env=bare_env(), capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert "voltage_limit_v" in done.stderr


def test_a_regular_install_carries_the_same_layout_in_its_wheel(tmp_path):
    """``pip install .`` (a wheel, not editable) installs ``<name>.data/data/*`` into the prefix
    itself: every data file is there, the launchers with their executable bit. (Read from the wheel,
    not installed: pip would uninstall this environment's editable rl_hil to install it.)"""
    import zipfile

    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", "wheel", "--no-deps",
                    "--no-build-isolation", "-w", str(wheels), str(SOURCE_ROOT)], check=True, timeout=300, cwd=tmp_path)  # fmt: skip
    (wheel,) = wheels.glob("rl_hil-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        modes = {info.filename: info.external_attr >> 16 for info in archive.infolist()}
    data = f"rl_hil-{__version__}.data/data"
    for dest, files in data_files().items():
        for name in files:
            assert f"{data}/{dest}/{Path(name).name}" in modes
    for node in NODES:
        assert modes[f"{data}/lib/rl_hil/{node}"] & 0o111 == 0o111


@pytest.mark.parametrize("node", NODES)
def test_launchers_are_posix_shell_scripts_that_exec(node):
    text = (SOURCE_ROOT / "resource/lib" / node).read_text()
    assert text.startswith("#!/bin/sh\n") and "exec " in text
    assert os.access(SOURCE_ROOT / "resource/lib" / node, os.X_OK)


@pytest.mark.parametrize("node", ["plant_node", "policy_node", "recorder"])
def test_a_node_answers_help_without_starting_and_refuses_an_unknown_option(node: str, tmp_path) -> None:
    """``--help`` prints an example and exits 0 before ROS starts (no bag, no node); a typo exits 2."""
    command = [sys.executable, "-m", f"rl_hil_nodes.{node}"]
    shown = subprocess.run([*command, "--help"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert shown.returncode == 0 and "example:" in shown.stdout and "--ros-args" in shown.stdout
    refused = subprocess.run([*command, "--bogus"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert refused.returncode == 2 and "unrecognized arguments: --bogus" in refused.stderr
    assert list(tmp_path.iterdir()) == []  # the recorder made no bags/ folder
