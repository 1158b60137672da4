"""The flags every ``rl-hil`` command spells the same way, declared once.

``--out DIR`` is where everything a command writes goes, ``--policy EXPORT.npz`` an exported actor,
``--checkpoint CHECKPOINT.pt`` a training checkpoint or saved agent, ``--seed N`` the random seed,
``--profile tutorial|courseware`` a QUBE parameter set; the main input of a command is positional.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

PROFILE_NAMES = ("tutorial", "courseware")
"""The named QUBE parameter sets (:func:`rl_hil.plants.qube.profile`)."""


def add_out(parser: argparse.ArgumentParser, writes: str, default: Path | None = None) -> None:
    """``--out DIR``: ``writes`` says what goes there (and, without a ``default``, what happens without it)."""
    where = f" (default {default})" if default is not None else ""
    parser.add_argument("--out", type=Path, default=default, metavar="DIR", help=f"directory for {writes}{where}")


def add_policy(parser: argparse.ArgumentParser, help: str, required: bool = False) -> None:
    parser.add_argument("--policy", type=Path, required=required, metavar="EXPORT.npz", help=help)


def add_checkpoint(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--checkpoint", type=Path, metavar="CHECKPOINT.pt", help=help)


def add_seed(parser: argparse.ArgumentParser, default: int | None, note: str = "") -> None:
    """``--seed N``; ``note`` says what the default means when it is None."""
    parser.add_argument(
        "--seed", type=int, default=default, metavar="N", help=f"random seed (default {note or default})"
    )


def add_profile(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile",
        choices=PROFILE_NAMES,
        action="append",
        help="QUBE parameter set; repeat for several (default: both)",
    )


def add_bags(parser: argparse.ArgumentParser, help: str = "rosbag2 bag directories of the loop") -> None:
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG", help=help)


def fail(verb: str, error: object) -> int:
    """Say what went wrong on stderr, prefixed with the command, and return exit status 2."""
    print(f"rl-hil {verb}: {error}", file=sys.stderr)
    return 2
