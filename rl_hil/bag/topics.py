"""What a bag records per topic: name, message type and the QoS its publishers offer.

A topic is written as text ``name:package/msg/Type[:reliability[:depth]]`` in configuration (a ROS
string-array parameter cannot hold a structure), e.g. ``joint_states:sensor_msgs/msg/JointState:best_effort:1``.
``reliability`` is ``reliable`` (default) or ``best_effort``; ``depth`` (default 10) is the publisher's
history depth. Both end up as the topic's ``offered_qos_profiles`` in ``metadata.yaml``, which is what
``ros2 bag play`` publishes with; the recorder subscribes with the same reliability (a reliable
subscription never matches a best-effort publisher).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

RELIABILITIES = ("reliable", "best_effort")

# ROS 2 topic name rules (design article "Topic and Service name mapping"), for fully qualified
# names: tokens of alphanumerics and underscores separated by single slashes, no token starting with
# a digit, no trailing slash.
_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_ABSOLUTE_TOPIC = re.compile(rf"^(/{_TOKEN})+$")
_MSGTYPE = re.compile(rf"^{_TOKEN}/msg/{_TOKEN}$")


class TopicSpecError(ValueError):
    """A topic name, message type or QoS in a topic specification is malformed."""


def absolute_topic(name: str) -> str:
    """The fully qualified form of a topic name (``joint_states`` → ``/joint_states``), checked.

    Bags store fully qualified names, as rosbag2 does; relative names are taken as relative to the
    root namespace.
    """
    if not isinstance(name, str):
        raise TopicSpecError(f"a topic name must be a string, got {name!r}")
    absolute = name if name.startswith("/") else "/" + name
    if not _ABSOLUTE_TOPIC.match(absolute):
        raise TopicSpecError(
            f"invalid topic name {name!r}: use tokens of letters, digits and '_' separated by single '/', "
            "no token starting with a digit"
        )
    return absolute


@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic. ``name`` is stored fully qualified; ``msgtype`` is ``package/msg/Type``."""

    name: str
    msgtype: str
    reliability: str = "reliable"
    depth: int = 10

    def __post_init__(self) -> None:
        object.__setattr__(self, "name", absolute_topic(self.name))
        if not isinstance(self.msgtype, str) or not _MSGTYPE.match(self.msgtype):
            raise TopicSpecError(f"topic {self.name}: message type must read package/msg/Type, got {self.msgtype!r}")
        if self.reliability not in RELIABILITIES:
            raise TopicSpecError(
                f"topic {self.name}: reliability must be one of {RELIABILITIES}, got {self.reliability!r}"
            )
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 1:
            raise TopicSpecError(f"topic {self.name}: depth must be an integer >= 1, got {self.depth!r}")

    def as_text(self) -> str:
        """The specification as text (``parse_topic_spec`` reads it back)."""
        return f"{self.name}:{self.msgtype}:{self.reliability}:{self.depth}"


def parse_topic_spec(text: str) -> TopicSpec:
    """Read ``name:package/msg/Type[:reliability[:depth]]`` (see the module docstring)."""
    if not isinstance(text, str):
        raise TopicSpecError(f"a topic specification must be a string, got {text!r}")
    parts = text.strip().split(":")
    if not 2 <= len(parts) <= 4:
        raise TopicSpecError(f"topic specification {text!r} must read name:package/msg/Type[:reliability[:depth]]")
    name, msgtype = parts[0], parts[1]
    reliability = parts[2] if len(parts) > 2 else "reliable"
    depth_text = parts[3] if len(parts) > 3 else "10"
    try:
        depth = int(depth_text)
    except ValueError:
        raise TopicSpecError(f"topic specification {text!r}: depth must be an integer, got {depth_text!r}") from None
    return TopicSpec(name, msgtype, reliability, depth)


def topic_specs(topics) -> tuple[TopicSpec, ...]:
    """Topic specifications from a ``{name: msgtype}`` mapping or a sequence of ``TopicSpec`` / text.

    Raises :class:`TopicSpecError` on an empty set or a topic named twice.
    """
    if isinstance(topics, dict):
        specs = tuple(TopicSpec(name, msgtype) for name, msgtype in topics.items())
    else:
        specs = tuple(item if isinstance(item, TopicSpec) else parse_topic_spec(item) for item in topics)
    if not specs:
        raise TopicSpecError("a bag needs at least one topic")
    names = [spec.name for spec in specs]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise TopicSpecError(f"topics named more than once: {duplicates}")
    return specs
