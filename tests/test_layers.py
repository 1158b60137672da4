"""Layering: the library never imports rclpy (ROS lives in the nodes, which import rl_hil)."""

from __future__ import annotations

import ast
import os
import re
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


# -- the rooms' order ------------------------------------------------------------------------------

ROOM_ROW = re.compile(r"^\| `rl_hil/(\w+)(?:/|\.py)` \|.*\|\s*([^|]*?)\s*\|$")


def _documented_rooms() -> list[tuple[str, set[str]]]:
    """(room, rooms it may import) of each row of docs/contributing.md's layout table, in order."""
    rows = []
    for line in (REPO / "docs" / "contributing.md").read_text(encoding="utf-8").splitlines():
        match = ROOM_ROW.match(line)
        if match:
            listed = re.sub(r"\([^)]*\)", "", match.group(2)).replace("nothing of rl_hil", "")
            rows.append((match.group(1), {name.strip() for name in listed.split(",") if name.strip()}))
    return rows


def _room_imports() -> dict[str, set[str]]:
    """Room → the other rooms of rl_hil its modules import (lazy imports inside functions too)."""
    rooms = {p.name for p in LIBRARY.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    rooms |= {p.stem for p in LIBRARY.glob("*.py") if p.stem != "__init__"}
    found: dict[str, set[str]] = {room: set() for room in rooms}
    for path in LIBRARY_FILES:
        parts = path.relative_to(LIBRARY).parts
        if parts == ("__init__.py",):
            continue
        room = parts[0] if len(parts) > 1 else path.stem
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            modules = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
            elif isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            for module in modules:
                head, _, rest = module.partition(".")
                target = rest.split(".")[0]
                if head == "rl_hil" and target in rooms and target != room:
                    found[room].add(target)
    return found


def test_every_room_imports_only_the_rooms_above_it_that_its_row_lists() -> None:
    rows = _documented_rooms()
    imports = _room_imports()
    assert sorted(room for room, _ in rows) == sorted(imports), "a room of rl_hil without its row, or a stale row"
    above: set[str] = set()
    for room, listed in rows:
        actual = imports[room] - {"config"}  # config/ is the floor every room may use
        assert actual <= above, f"rl_hil/{room} imports {sorted(actual - above)}, which are not above it"
        assert actual == listed, f"rl_hil/{room}: the table lists {sorted(listed)}, the code imports {sorted(actual)}"
        above.add(room)
