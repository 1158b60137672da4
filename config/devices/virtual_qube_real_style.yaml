# The "real-style" board: the mismatches that hurt sim-trained policies, at RealStyleConfig's
# defaults (the courseware parameter set, arm Coulomb friction, voltage dead zone, encoder noise and
# a transport delay); their values: docs/parameters.md, "Device configs".
real_style:
  enabled: true
