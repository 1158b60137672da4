# Fault injection on the board side: 1 % of the outgoing frames lost, 1 % corrupted (one flipped bit).
# Every other fault stays off; all of them, with their defaults and meaning: docs/parameters.md,
# "Device configs" (FaultConfig, the faults: section).
faults:
  drop_probability: 0.01
  corrupt_probability: 0.01
