# Parameters of the recorder node (nodes/recorder.py; docs/ros2.md). Load with
#   rl-hil-recorder --ros-args --params-file config/recorder.yaml -p bag_path:=bags/run1
# Every parameter's default, range and meaning: docs/parameters.md (tests/test_config_files.py
# checks each entry here against those declarations). Left out, a parameter keeps its default.
recorder:
  ros__parameters:
    # Bag directory to create (never overwritten); empty = output_dir/rl_hil_<UTC time>.
    bag_path: ""
    output_dir: bags
    # name:package/msg/Type:reliability:depth, with the QoS the loop's publishers offer.
    topics:
      - joint_states:sensor_msgs/msg/JointState:best_effort:1
      - voltage_command:sensor_msgs/msg/JointState:best_effort:1
      - policy/detail:std_msgs/msg/Float64MultiArray:reliable:100
      - diagnostics:diagnostic_msgs/msg/DiagnosticArray:reliable:100
    # Splits: 0 = no limit.
    max_split_duration_s: 60.0
    max_split_size_mb: 0.0
    # Subscription history per topic: 1 s of a 1 kHz topic if the recorder is held up.
    queue_depth: 1000
    diagnostics_period_s: 1.0
    fsync: true
    # The open split is flushed to disk this often [0.01, 1] s: a crash (even SIGKILL) loses at most
    # 1.25 x this; `rl-hil recover BAG` (or any rl_hil reader) makes the bag whole again.
    flush_interval_s: 0.5
    # Bounds (0 = no limit); what they drop is counted per topic and reason (docs/data.md).
    # The loop at 1 kHz: messages <= 1.4 kB, <= 0.13 MB/s per topic, 1.5 GB an hour.
    max_message_size_kb: 64.0         # per message, kB (10^3 B) of CDR payload
    max_topic_rate_hz: 10000.0        # per topic, messages/s
    max_topic_bandwidth_mb_s: 2.0     # per topic, MB/s of payload
    max_bag_size_mb: 20000.0          # the whole bag, MB (10^6 B)
