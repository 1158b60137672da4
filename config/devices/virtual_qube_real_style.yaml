# The "real-style" board: the mismatches that hurt sim-trained policies (courseware parameters,
# arm Coulomb friction, voltage dead-zone, encoder noise, 20 ms transport delay = 2 control periods).
plant: pendulum
real_style:
  enabled: true
  profile: courseware
  coulomb_friction_nm: 0.002
  dead_zone_v: 0.3
  encoder_noise_counts: 0.5
  transport_delay_s: 0.02
