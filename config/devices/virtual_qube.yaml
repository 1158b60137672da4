# The virtual QUBE board as the tutorial's plant: `rl-hil-virtual-qube --config config/devices/virtual_qube.yaml`.
# Fields of rl_hil.board.virtual_qube.VirtualQubeConfig; anything left out keeps its default.
plant: pendulum            # or: motor (the DC-motor speed loop; the arm encoder is the shaft)
profile: tutorial
physics_rate_hz: 1000.0
state_rate_hz: 1000.0      # samples per second on the wire; must divide the physics rate
heartbeat_period_s: 0.1
watchdog_timeout_s: 0.05   # no valid command for this long: amplifier off, watchdog_tripped set
# voltage_limit_v: left out, the wire protocol's limit (rl_hil.wire.protocol.VOLTAGE_LIMIT_V)
stall_voltage_v: 1.0        # at or above this voltage the arm encoder must move within stall_time_s
stall_time_s: 0.3
initial_state: [0.0, 3.141592653589793, 0.0, 0.0]   # [theta, alpha, theta_dot, alpha_dot], hanging
seed: 0
