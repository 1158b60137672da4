"""Message conventions of the loop (docs/ros2.md): stamps, joint names, QoS, and the conversions
between HAL samples / voltages and common_interfaces messages. No decisions live here.

Stamps are device time: ``joint_states.header.stamp`` is the sample's ``device_time_s`` and a
``voltage_command`` copies the stamp of the sample it answers, so a stamp identifies a sample
anywhere in the loop (and in the bag).
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from rl_hil.data.loop_topics import (  # noqa: F401 - the one definition, shared with the bag readers; re-exported
    ARM_JOINT,
    DIAGNOSTICS_TOPIC,
    JOINT_NAMES,
    JOINT_STATES_TOPIC,
    PENDULUM_JOINT,
    POLICY_DETAIL_FIELDS,
    POLICY_DETAIL_TOPIC,
    VOLTAGE_COMMAND_TOPIC,
    stamp_ns_from_seconds,
)
from rl_hil.hal.sample import DeviceSample

# A late sample or command is worth nothing (freshness checks drop it), so the loop topics keep only
# the newest and never retransmit; diagnostics and detail are for the record and must not be lost.
LOOP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
RECORD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def stamp_from_seconds(seconds: float) -> Time:
    """builtin_interfaces/Time of a non-negative time in seconds (rounded to the nanosecond)."""
    nanoseconds = stamp_ns_from_seconds(seconds)
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def valid_stamp(stamp: Time) -> bool:
    """A stamp of a real time: ``sec >= 0`` and ``0 <= nanosec < 10⁹`` (the message type admits
    nanosec up to 2³²−1, which would name a second that ``sec`` does not)."""
    return int(stamp.sec) >= 0 and 0 <= int(stamp.nanosec) < 1_000_000_000


def stamp_nanoseconds(stamp: Time) -> int:
    """A stamp as integer nanoseconds (exact; compare these, not floats)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def joint_state_from_sample(sample: DeviceSample, names: tuple[str, str] = JOINT_NAMES) -> JointState:
    """``joint_states`` message of one HAL sample (positions rad, velocities rad/s, effort = [A, 0])."""
    msg = JointState()
    msg.header.stamp = stamp_from_seconds(sample.device_time_s)
    msg.header.frame_id = str(sample.sequence)
    msg.name = list(names)
    msg.position = [float(sample.arm_angle_rad), float(sample.pendulum_angle_rad)]
    msg.velocity = [float(sample.arm_velocity_rad_s), float(sample.pendulum_velocity_rad_s)]
    msg.effort = [float(sample.motor_current_a), 0.0]
    return msg


def voltage_command(stamp: Time, volts: float, joint: str = ARM_JOINT, tag: str = "") -> JointState:
    """``voltage_command`` answering the sample stamped ``stamp``: ``effort = [volts]``;
    ``header.frame_id`` = ``tag``, the sender's proof (:mod:`rl_hil.safety.command_auth`)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = tag
    msg.name = [joint]
    msg.effort = [float(volts)]
    return msg


def decode_joint_state(msg: JointState, joint_names: tuple[str, str] | list[str]) -> tuple[float, float, float, float] | None:
    """(θ, α, θ̇, α̇) [rad, rad/s] of a ``joint_states`` message, or None when it is malformed:
    name, position and velocity of different lengths, or either joint missing. Never raises; the
    values may be non-finite (the caller's state check decides)."""
    try:
        names = list(msg.name)
        position, velocity = msg.position, msg.velocity
        if len(position) != len(names) or len(velocity) != len(names):
            return None
        if names == list(joint_names):
            arm, pendulum = 0, 1
        else:
            arm, pendulum = names.index(joint_names[0]), names.index(joint_names[1])
        return float(position[arm]), float(position[pendulum]), float(velocity[arm]), float(velocity[pendulum])
    except (TypeError, ValueError, IndexError, AttributeError):
        return None


def decode_command(msg: JointState, arm_joint: str = ARM_JOINT) -> tuple[int, float, str] | None:
    """(stamp [ns], volts [V], tag text) of a ``voltage_command``, or None when it is malformed:
    ``effort`` not exactly one value, named for another joint (``name`` empty or ``[arm_joint]``),
    or a stamp that names no time (:func:`valid_stamp`). Never raises; the voltage may be non-finite
    (the gate decides)."""
    try:
        if len(msg.effort) != 1 or list(msg.name) not in ([], [arm_joint]) or not valid_stamp(msg.header.stamp):
            return None
        return stamp_nanoseconds(msg.header.stamp), float(msg.effort[0]), str(msg.header.frame_id)
    except (TypeError, ValueError, AttributeError):
        return None


def policy_detail(sample_stamp_s: float, raw_action: float, requested_v: float, command_v: float, cutoff_code: int):
    """``policy/detail`` message: what the policy computed for one sample (POLICY_DETAIL_FIELDS)."""
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(
            label=",".join(POLICY_DETAIL_FIELDS), size=len(POLICY_DETAIL_FIELDS), stride=len(POLICY_DETAIL_FIELDS)
        )
    ]
    msg.data = [float(sample_stamp_s), float(raw_action), float(requested_v), float(command_v), float(cutoff_code)]
    return msg
