"""Layering: the library never imports rclpy (ROS lives in the nodes, which import rl_hil)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LIBRARY = REPO / "rl_hil"
LIBRARY_FILES = sorted(LIBRARY.rglob("*.py"))
# The virtual device is hardware, not ROS: it must not need rclpy either.
BRIDGE_FILES = sorted((REPO / "sim_bridge").rglob("*.py"))


def _rclpy_imports(source: str, filename: str) -> list[int]:
    """Line numbers of ``import rclpy[...]`` / ``from rclpy[...] import ...`` anywhere in a module."""
    lines = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            if any(alias.name == "rclpy" or alias.name.startswith("rclpy.") for alias in node.names):
                lines.append(node.lineno)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "rclpy" or node.module.startswith("rclpy."):
                lines.append(node.lineno)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None)) in (
            "import_module",
            "__import__",
        ):
            first = node.args[0] if node.args else None
            if isinstance(first, ast.Constant) and str(first.value).split(".")[0] == "rclpy":
                lines.append(node.lineno)
    return lines


def test_detector_finds_rclpy_imports() -> None:
    source = "import os\nimport rclpy\nfrom rclpy.node import Node\nimport rclpyx\nimportlib.import_module('rclpy')\n"
    assert _rclpy_imports(source, "<probe>") == [2, 3, 5]


def test_library_has_python_files() -> None:
    assert LIBRARY / "__init__.py" in LIBRARY_FILES
    assert len(LIBRARY_FILES) >= 5


@pytest.mark.parametrize("path", LIBRARY_FILES + BRIDGE_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_library_module_imports_rclpy(path: Path) -> None:
    assert _rclpy_imports(path.read_text(encoding="utf-8"), str(path)) == []


def test_importing_the_library_does_not_load_rclpy(tmp_path: Path) -> None:
    # A stand-in rclpy on the path, so the check bites even where ROS is not installed.
    (tmp_path / "rclpy").mkdir()
    (tmp_path / "rclpy" / "__init__.py").write_text("")
    code = (
        "import sys, rl_hil, rl_hil.envs, rl_hil.plants.qube, rl_hil.plants.dc_motor, rl_hil.envs.signals\n"
        "import rl_hil.hal.device, rl_hil.hal.can_backend, rl_hil.hal.sim_backend, rl_hil_sim_bridge.main\n"
        "import importlib.util\n"
        "assert importlib.util.find_spec('rclpy') is not None\n"
        "loaded = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))\n"
        "print(loaded)\n"
        "sys.exit(1 if loaded else 0)\n"
    )
    env = dict(os.environ)
    paths = [str(REPO), str(tmp_path)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip() == "[]"
