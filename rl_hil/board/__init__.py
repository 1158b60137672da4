"""The emulated QUBE-Servo 2 board: a plant behind the wire protocol, its command watchdog, and the slcan adapter on a pseudo-terminal."""
