"""rosbag2 logs (MCAP storage + metadata.yaml) written and read with the rosbags library, no ROS install needed.

See docs/ros2.md.

- :class:`SplitBagWriter` writes pre-serialized CDR messages in splits (by bag-time duration or size),
  one bag directory whose ``metadata.yaml`` lists every closed split, rewritten atomically each time
  one closes: a crash loses at most the open split.
- :func:`read_messages`, :func:`read_raw`, :func:`message_counts` read any rosbag2 bag back.
"""

from .reader import BagMessage, message_counts, read_messages, read_raw
from .topics import TopicSpec, TopicSpecError, absolute_topic, parse_topic_spec, topic_specs
from .writer import METADATA_VERSION, BagError, SplitBagWriter, SplitInfo

__all__ = [
    "METADATA_VERSION",
    "BagError",
    "BagMessage",
    "SplitBagWriter",
    "SplitInfo",
    "TopicSpec",
    "TopicSpecError",
    "absolute_topic",
    "message_counts",
    "parse_topic_spec",
    "read_messages",
    "read_raw",
    "topic_specs",
]
