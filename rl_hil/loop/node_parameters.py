"""The parameters of the loop's three ROS 2 nodes, each declared once (:mod:`rl_hil.config.parameters`).

A node's parameter set is the union of the dataclasses it configures and a small dataclass of its
own (files, rates, periods: what only the node uses):

| node | parameters |
| --- | --- |
| ``plant_node`` | :class:`PlantNodeOptions`, :class:`~rl_hil.safety.command_gate.CommandGateConfig`, the HAL's read limits (:class:`~rl_hil.hal.device.DeviceConfig`), the Quanser board (:class:`~rl_hil.hal.device.QuanserConfig`) |
| ``policy_node`` | :class:`PolicyNodeOptions`, :class:`~rl_hil.safety.cutoffs.SafetyLimits`, :class:`~rl_hil.runtime.exploration.ExplorationOptions` |
| ``recorder`` | :class:`RecorderOptions`, :class:`~rl_hil.bag.limits.RecordLimitOptions` |

The nodes declare these (``rl_hil_nodes.parameters.declare``), the YAML files under ``config/`` are
checked against them, and ``docs/parameters.md`` tabulates them (:mod:`rl_hil.loop.parameters_doc`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rl_hil.bag.limits import RecordLimitOptions
from rl_hil.config.parameters import Parameter, check_range, declared, parameter, union
from rl_hil.data.loop_topics import JOINT_NAMES, LOOP_TOPIC_SPECS
from rl_hil.hal.device import CanConfig, DeviceConfig, QuanserConfig
from rl_hil.plants.qube import PROFILES
from rl_hil.runtime.exploration import ExplorationOptions
from rl_hil.safety.command_gate import CommandGateConfig
from rl_hil.safety.cutoffs import SafetyLimits

PLANT_BACKENDS = ("sim", "can", "slcan", "quanser")
"""The plant node's ``backend`` values: the in-process virtual QUBE, python-can, a USB–CAN adapter, a
QUBE on Quanser's HIL SDK."""


@dataclass(frozen=True)
class PlantNodeOptions:
    """What only the plant node uses: the backend and where it is, rates, files, the sim's start."""

    backend: str = parameter(
        "sim",
        "sim (in-process virtual QUBE), can (python-can interface), slcan (USB–CAN adapter or the virtual QUBE's pty), "
        "quanser (a QUBE-Servo 2/3 on Quanser's HIL SDK)",
        choices=PLANT_BACKENDS,
    )
    recorded: bool = parameter(False, "a recorder takes joint_states: activate waits (<= 5 s) until it matched")
    can_interface: str = parameter(CanConfig.interface, "python-can interface for backend can (not the IP multicast one)")
    can_channel: str = parameter(CanConfig.channel, "python-can channel for backend can")
    slcan_port: str = parameter("", "serial port of the slcan adapter (backend slcan; or slcan_port_file)")
    slcan_port_file: str = parameter(
        "", "file holding the slcan port path (rl-hil-virtual-qube --port-file); configure waits for it"
    )
    device_open_timeout_s: float = parameter(
        10.0, "bound on waiting for the port file and the first sample", unit="s", low=0.1, high=120.0
    )
    control_rate_hz: float = parameter(
        100.0, "the device's sample rate; checked at configure", unit="Hz", low=1.0, high=1000.0
    )
    command_key_file: str = parameter(
        "", "the run's command key (mode 0600): only commands signed with it reach the gate; empty: unsigned taken"
    )
    diagnostics_period_s: float = parameter(
        1.0, "period of the diagnostics message (also sent on every change)", unit="s", low=0.05, high=60.0
    )
    joint_names: tuple[str, ...] = parameter(JOINT_NAMES, "[arm, pendulum] joint names in joint_states")
    sim_initial_state: tuple[float, ...] = parameter(
        (0.0, math.pi, 0.0, 0.0), "backend sim: [θ, α, θ̇, α̇] at open; α = π hanging", unit="rad, rad/s"
    )
    sim_profile: str = parameter("tutorial", "backend sim: QUBE parameter profile", choices=tuple(PROFILES))
    sim_real_style: bool = parameter(
        False, "backend sim: the real-style mismatches (friction, dead zone, noise, delay) of RealStyleConfig"
    )
    command_log_file: str = parameter(
        "", "JSON file of every voltage the device thread wrote, written at deactivate/cleanup; empty: none"
    )

    def __post_init__(self) -> None:
        check_range(self)


@dataclass(frozen=True)
class PolicyNodeOptions:
    """What only the policy node uses: the policy file, the rate, the key, the diagnostics."""

    policy_file: str = parameter("", "exported actor (.npz) to run; a relative path is taken from the working directory")
    recorded: bool = parameter(
        False, "a recorder takes voltage_command and policy/detail: activate waits (<= 5 s) until it matched"
    )
    control_rate_hz: float = parameter(
        100.0, "loop rate; must equal 1 / the policy's sample time", unit="Hz", low=1.0, high=2000.0
    )
    command_key_file: str = parameter(
        "", "the run's command key file (mode 0600): commands are signed for the plant; empty: unsigned"
    )
    diagnostics_period_s: float = parameter(1.0, "period of the diagnostics message", unit="s", low=0.01, high=60.0)

    def __post_init__(self) -> None:
        check_range(self)


@dataclass(frozen=True)
class RecorderOptions:
    """The recorder's bag, topics, splits and flushing (its limits: :class:`RecordLimitOptions`)."""

    bag_path: str = parameter("", "bag directory to create (must not exist); empty: output_dir/rl_hil_<UTC time>")
    output_dir: str = parameter("bags", "where a bag goes when bag_path is empty")
    topics: tuple[str, ...] = parameter(
        LOOP_TOPIC_SPECS, "name:package/msg/Type[:reliability[:depth]] (rl_hil.bag.topics); the loop's four topics"
    )
    max_split_duration_s: float = parameter(
        60.0, "close a split after this much bag time; 0 = no limit", unit="s", low=0.0, high=86400.0
    )
    max_split_size_mb: float = parameter(
        0.0, "close a split before it passes this many MB (10^6 B) of messages; 0 = no limit", unit="MB", low=0.0, high=1e6
    )
    queue_depth: int = parameter(
        1000, "subscription history per topic (1 s of a 1 kHz topic while the recorder is held up)", low=1, high=1_000_000
    )
    diagnostics_period_s: float = parameter(
        1.0, "period of the recorder's own diagnostics status; 0 = only at the end", unit="s", low=0.0, high=3600.0
    )
    fsync: bool = parameter(True, "fsync each flushed chunk, closed split and metadata.yaml (survives power loss too)")
    flush_interval_s: float = parameter(
        0.5, "the open split is flushed this often: a received message is on disk within 1.25 × this", unit="s", low=0.01, high=1.0
    )

    def __post_init__(self) -> None:
        check_range(self)


PLANT_NODE_PARAMETERS: tuple[Parameter, ...] = union(
    declared(PlantNodeOptions),
    declared(CommandGateConfig),
    declared(DeviceConfig),
    declared(QuanserConfig),
)
POLICY_NODE_PARAMETERS: tuple[Parameter, ...] = union(
    declared(PolicyNodeOptions), declared(SafetyLimits), declared(ExplorationOptions)
)
RECORDER_PARAMETERS: tuple[Parameter, ...] = union(declared(RecorderOptions), declared(RecordLimitOptions))

NODE_PARAMETERS: dict[str, tuple[Parameter, ...]] = {
    "plant_node": PLANT_NODE_PARAMETERS,
    "policy_node": POLICY_NODE_PARAMETERS,
    "recorder": RECORDER_PARAMETERS,
}
"""Every node's parameters by node name (the YAML files' top-level key)."""
