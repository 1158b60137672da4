"""``rl-hil bringup``: handed over whole to ``rl_hil_nodes.bringup``, which parses its own flags
(``rl-hil bringup --help``) and imports rclpy, which this package never does."""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence


def run(arguments: Sequence[str]) -> int:
    """Replace this process with the bringup, its DDS discovery on this host only and in a domain
    of its own (bringup draws a fresh one, or takes ``--domain-id``)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_DOMAIN_ID", None)
    argv = [sys.executable, "-m", "rl_hil_nodes.bringup", *arguments]
    os.execve(sys.executable, argv, env)
    return 0  # not reached
