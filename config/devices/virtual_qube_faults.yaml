# Fault injection on the board side (all off by default); times in device seconds.
plant: pendulum
faults:
  drop_probability: 0.01        # each outgoing frame lost with this probability
  corrupt_probability: 0.01     # each outgoing frame gets one flipped bit
  delay_s: 0.0                  # outgoing frames held back this long ...
  delay_after_s: 0.0            # ... from this device time on
  stuck_encoder_after_s: .inf   # arm encoder freezes from this time on
  bus_off_after_s: .inf         # board stops sending and receiving from this time on
