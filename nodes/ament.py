"""The ROS 2 view of an install prefix, for editable installs: ``python -m rl_hil_nodes.ament``.

A regular install (``pip install .``, a wheel) puts the files of pyproject's
``[tool.setuptools.data-files]`` into the prefix: the ament index entry
(``share/ament_index/resource_index/packages/rl_hil``), ``share/rl_hil/package.xml``, the node
parameter files under ``share/rl_hil/config/`` and the ``lib/rl_hil/<node>`` launchers that
``ros2 run rl_hil <node>`` finds. An editable install (``pip install -e .``, ``make venv``) does not:
setuptools skips data files in editable mode (pypa/setuptools#3399). This command copies the same
table's files into a prefix (default: this interpreter's ``sys.prefix``), modes kept, so both kinds of
install look the same to ROS. It reads the table from the source tree's pyproject.toml, the one
place the layout is written.

    python -m rl_hil_nodes.ament [--prefix PREFIX]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parents[1]


def data_files(pyproject: Path = SOURCE_ROOT / "pyproject.toml") -> dict[str, list[str]]:
    """``[tool.setuptools.data-files]``: destination folder (relative to a prefix) → source files."""
    table = tomllib.loads(pyproject.read_text())["tool"]["setuptools"].get("data-files", {})
    return {str(dest): [str(f) for f in files] for dest, files in table.items()}


def install_ros_layout(prefix: Path, root: Path = SOURCE_ROOT) -> list[Path]:
    """Copy every data file into ``prefix`` (replacing what is there); returns the written paths."""
    written = []
    for dest, files in data_files(root / "pyproject.toml").items():
        folder = prefix / dest
        folder.mkdir(parents=True, exist_ok=True)
        for name in files:
            source = root / name
            if not source.is_file():
                raise FileNotFoundError(f"pyproject.toml data-files lists {name}, which does not exist")
            target = folder / source.name
            shutil.copy2(source, target)  # copy2 keeps the mode: the launchers stay executable
            written.append(target)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rl_hil_nodes.ament", description=__doc__.splitlines()[0])
    parser.add_argument("--prefix", type=Path, default=Path(sys.prefix), help="install prefix (default: sys.prefix)")
    args = parser.parse_args(argv)
    for path in install_ros_layout(args.prefix):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
