# Parameters of the recorder node (nodes/recorder.py; docs/ros2.md). Load with
#   rl-hil-recorder --ros-args --params-file config/recorder.yaml -p bag_path:=bags/run1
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
    # A crash loses at most the open split: 0 = no limit.
    max_split_duration_s: 60.0
    max_split_size_mb: 0.0
    # Subscription history per topic: 1 s of a 1 kHz topic if the recorder is held up.
    queue_depth: 1000
    diagnostics_period_s: 1.0
    fsync: true
