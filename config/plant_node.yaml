# Parameters of rl-hil-plant-node (nodes/plant_node.py, docs/ros2.md "Plant node"):
#   rl-hil-plant-node --ros-args --params-file config/plant_node.yaml [-p backend:=slcan -p slcan_port:=/dev/ttyACM0]
# Doubles must be written with a decimal point (100.0, not 100): rclpy refuses an integer for a
# double parameter. Values are read at configure and cannot change while the node is configured.
# Every parameter's default, range and meaning: docs/parameters.md (tests/test_config_files.py
# checks each entry here against those declarations). Left out, a parameter keeps its default.
plant_node:
  ros__parameters:
    backend: sim                  # sim (in-process virtual QUBE) | can (python-can) | slcan (USB-CAN adapter / pty)
    recorded: false               # a recorder takes joint_states: activate waits (<= 5 s) for it to match (bringup sets it)
    can_interface: virtual        # backend can: any python-can interface except the IP multicast one
    can_channel: rl_hil
    slcan_port: ""                # backend slcan: the adapter's serial port ...
    slcan_port_file: ""           # ... or a file holding it (rl-hil-virtual-qube --port-file); waited for
    device_open_timeout_s: 10.0   # bound on waiting for the port file and the first sample [s]
    control_rate_hz: 100.0        # the device's sample rate [Hz]; configure fails if it is not
    # voltage_limit_v (commands with |V| above it are rejected: 0 V) defaults to the wire protocol's limit.
    command_max_age_s: 0.02       # a command may answer a sample this much device time before the newest [s]
    # Consecutive unanswered samples before the node writes 0 V itself. Keep this many periods
    # under the board's 50 ms watchdog, or the watchdog trips first (a fault: the node deactivates):
    # at 100 Hz, 3 (30 ms, plus the wait for the first sample) tripped it while the policy node was
    # still being activated.
    missing_commands_to_zero: 1
    # Only the armed policy moves the motor (docs/ros2.md): commands pass only after ~/arm, the
    # supervisor's call (rl-hil bringup makes it once the policy is active, and after a rearm);
    # the gate disarms itself when no command was accepted for max_command_gap_s [s] of device time
    # (a stream that stopped is not trusted again by itself) or when the policy says it cut off.
    require_arm: true
    max_command_gap_s: 0.05
    # The run's command key (mode 0600; rl-hil bringup writes one per run): commands not signed with
    # it are counted (commands_unauthenticated) and ignored. Empty: unsigned commands are taken.
    command_key_file: ""
    read_timeout_s: 0.05          # no sample for this long is a fault [s]
    max_sample_age_s: 0.05        # HAL limit on a sample's transport age [s]
    diagnostics_period_s: 1.0     # also published at once on every state change [s]
    joint_names: [arm_joint, pendulum_joint]
    sim_initial_state: [0.0, 3.141592653589793, 0.0, 0.0]   # backend sim: [theta, alpha, theta_dot, alpha_dot]
    sim_profile: tutorial         # backend sim: QUBE parameter profile (tutorial | courseware)
    sim_real_style: false         # backend sim: friction, dead zone, encoder noise, transport delay
    # Optional JSON log of every voltage the node writes (sample stamp, command counter, host time),
    # written at deactivate/cleanup; "" records nothing. bench/loop_latency.py sets it.
    command_log_file: ""
    # backend quanser (docs/hardware.md, "Connecting a real QUBE"; config/bringup_quanser.yaml):
    board_type: qube_servo2_usb   # qube_servo2_usb | qube_servo3_usb
    board_identifier: "0"         # which board of that type (0: the first found)
    board_watchdog_timeout_s: 0.05  # the board's own watchdog: no command for this long and it sets 0 V, amplifier off [s]
    reader_buffer_s: 1.0          # samples the board and the backend keep while the host is late [s]
    arm_encoder_sign: 1           # rl-hil check-board says whether any of these three is -1 on your rig
    pendulum_encoder_sign: 1
    motor_voltage_sign: 1
