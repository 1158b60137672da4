"""The nodes' own command line: ``--help`` and ``--version`` answer before ROS starts.

Everything after ``--ros-args`` is rclpy's (``-p name:=value``, ``--params-file FILE``); what is
left must be ``--help``/``--version`` or nothing, so that a mistyped option stops the process with
a message instead of starting a node that then drives a motor with its defaults.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rclpy.utilities import remove_ros_args

from rl_hil import __version__


def parse_node_command_line(argv: Sequence[str], name: str, description: str, example: str) -> None:
    """Answer ``--help``/``--version`` and exit; refuse any other option outside ``--ros-args``.

    ``argv`` is a full argv (program name first); ``example`` is the epilog's command line.
    """
    parser = argparse.ArgumentParser(
        prog=f"rl-hil-{name.replace('_', '-')}",
        description=f"{description} ROS arguments follow --ros-args (parameters: docs/parameters.md).",
        epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"rl_hil {__version__} {name}")
    parser.parse_args(remove_ros_args(args=list(argv))[1:])
