"""Names and layouts of the closed loop's topics, shared by the ROS nodes (``rl_hil_nodes``), the
bag writers and the bag readers (dataset, replay). Plain Python: no rclpy here.

| topic             | type                           | content                                            |
| ----------------- | ------------------------------ | -------------------------------------------------- |
| ``joint_states``  | sensor_msgs/msg/JointState     | one device sample: stamp = device time, ``frame_id`` = sample sequence, names :data:`JOINT_NAMES`, position [θ, α] rad, velocity [θ̇, α̇] rad/s, effort [motor current A, 0] |
| ``voltage_command`` | sensor_msgs/msg/JointState   | the command answering the sample with the same stamp: name [arm_joint], effort [V] |
| ``policy/detail`` | std_msgs/msg/Float64MultiArray | :data:`POLICY_DETAIL_FIELDS` for one sample        |
| ``diagnostics``   | diagnostic_msgs/msg/DiagnosticArray | node status and counters                      |

Angles and signs as in :mod:`rl_hil.plants.qube` (α = 0 upright, encoder zero hanging is α = π).
"""

from __future__ import annotations

import math
from numbers import Real

ARM_JOINT = "arm_joint"
PENDULUM_JOINT = "pendulum_joint"
JOINT_NAMES = (ARM_JOINT, PENDULUM_JOINT)

JOINT_STATES_TOPIC = "joint_states"
VOLTAGE_COMMAND_TOPIC = "voltage_command"
POLICY_DETAIL_TOPIC = "policy/detail"
DIAGNOSTICS_TOPIC = "diagnostics"

POLICY_DETAIL_FIELDS = ("sample_stamp_s", "raw_action", "requested_v", "command_v", "cutoff_code")
"""Layout of one ``policy/detail`` message (``data``), also spelled in ``layout.dim[0].label``.
``cutoff_code`` is :func:`rl_hil.safety.cutoffs.cutoff_code` of the latched reason (0 = none)."""

JOINT_STATES_MSGTYPE = "sensor_msgs/msg/JointState"
VOLTAGE_COMMAND_MSGTYPE = "sensor_msgs/msg/JointState"
POLICY_DETAIL_MSGTYPE = "std_msgs/msg/Float64MultiArray"
DIAGNOSTICS_MSGTYPE = "diagnostic_msgs/msg/DiagnosticArray"

LOOP_TOPIC_SPECS = (
    f"{JOINT_STATES_TOPIC}:{JOINT_STATES_MSGTYPE}:best_effort:1",
    f"{VOLTAGE_COMMAND_TOPIC}:{VOLTAGE_COMMAND_MSGTYPE}:best_effort:1",
    f"{POLICY_DETAIL_TOPIC}:{POLICY_DETAIL_MSGTYPE}:reliable:100",
    f"{DIAGNOSTICS_TOPIC}:{DIAGNOSTICS_MSGTYPE}:reliable:100",
)
"""What the recorder records by default (``config/recorder.yaml``), as topic specifications
(:func:`rl_hil.bag.topics.parse_topic_spec`) with the QoS the loop's publishers offer."""


def stamp_ns_from_seconds(seconds: float) -> int:
    """A device time [s] as the integer-nanosecond stamp the loop puts on it (rounded to the nearest
    ns; ``rl_hil_nodes.messages.stamp_from_seconds`` builds the message stamp from this)."""
    if isinstance(seconds, bool) or not isinstance(seconds, Real):
        raise ValueError(f"a stamp must be a number of seconds, got {seconds!r}")
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f"a stamp must be a finite time >= 0 s, got {seconds!r}")
    return round(seconds * 1e9)
