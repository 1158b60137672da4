# The virtual QUBE board as the tutorial's plant: `rl-hil-virtual-qube --config config/devices/virtual_qube.yaml`.
# A mapping of rl_hil.board.virtual_qube.VirtualQubeConfig fields (nested: real_style:, faults:);
# each field's default, range and meaning: docs/parameters.md, "Device configs". This board runs at
# those defaults (the tutorial pendulum, hanging), so the file sets nothing; a copy lists only what
# it changes, e.g.
#   plant: motor            # the DC-motor speed loop; the arm encoder is the shaft
#   state_rate_hz: 500.0    # samples per second on the wire; must divide physics_rate_hz
