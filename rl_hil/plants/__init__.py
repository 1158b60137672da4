"""Plant models: the DC motor speed loop and the QUBE-Servo 2 rotary pendulum (no ROS, no I/O)."""
