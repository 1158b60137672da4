# rl-hil bringup on a real QUBE-Servo 2 through Quanser's HIL SDK (docs/hardware.md, "Connecting a
# real QUBE"); fields of rl_hil_nodes.bringup.BringupConfig, as config/bringup.yaml.
#   rl-hil check-board config/bringup_quanser.yaml                     # first: signs, zero, a ±1 V test
#   rl-hil bringup --config config/bringup_quanser.yaml --expect-upright
# With plant_node.backend quanser no virtual board is started: the plant node opens the rig.
duration_s: 20.0
control_rate_hz: 100.0            # the reader task's rate on the board's clock, and the policy's
policy_file: models/ppo_qube/policy.npz
output_dir: out/bringup
plant_node:                       # ROS parameters of the plant node (docs/parameters.md)
  backend: quanser
  board_type: qube_servo2_usb     # qube_servo3_usb for the newer unit
  board_identifier: "0"           # the first board of that type on this machine
  board_watchdog_timeout_s: 0.05  # the board cuts itself off (0 V, amplifier off) after this long without a command
  arm_encoder_sign: 1             # rl-hil check-board tells whether these three must be -1 on your rig
  pendulum_encoder_sign: 1
  motor_voltage_sign: 1
policy_node: {}
recorder: {}
