"""rosbag2 logs (MCAP storage + metadata.yaml) written and read with the rosbags library, no ROS install needed.

See docs/ros2.md.

- :class:`SplitBagWriter` writes pre-serialized CDR messages in splits (by bag-time duration or size),
  one bag directory whose ``metadata.yaml`` lists every closed split, rewritten atomically each time
  one closes; the open split is flushed to disk at least every ``flush_interval_s`` (0.5 s).
- :func:`recover` (``rl-hil recover``) makes a bag whose writer died whole again: what was
  flushed of its open split becomes an indexed split listed in ``metadata.yaml``.
- :class:`RecordLimiter` bounds message size, rate and bandwidth per topic and the bag's size, and
  counts what it drops.
- :func:`read_messages`, :func:`read_raw`, :func:`message_counts` read any rosbag2 bag back
  (recovering it first if its writer died).
"""

from .limits import REASONS, RecordLimiter, RecordLimits
from .reader import BagMessage, message_counts, read_messages, read_raw
from .recover import RecoveredSplit, RecoveryReport, needs_recovery, recover, recover_if_needed, writer_is_alive
from .topics import TopicSpec, TopicSpecError, absolute_topic, parse_topic_spec, topic_specs
from .writer import METADATA_VERSION, BagError, BagInUseError, SplitBagWriter, SplitInfo

__all__ = [
    "METADATA_VERSION",
    "REASONS",
    "BagError",
    "BagInUseError",
    "BagMessage",
    "RecordLimiter",
    "RecordLimits",
    "RecoveredSplit",
    "RecoveryReport",
    "SplitBagWriter",
    "SplitInfo",
    "TopicSpec",
    "TopicSpecError",
    "absolute_topic",
    "message_counts",
    "needs_recovery",
    "parse_topic_spec",
    "read_messages",
    "read_raw",
    "recover",
    "recover_if_needed",
    "topic_specs",
    "writer_is_alive",
]
