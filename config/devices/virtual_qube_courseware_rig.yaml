# Stands for a rig built to Quanser's courseware values, 2.5x the torque per volt of the tutorial's
# plant a policy trained on (R_m 8.4 against 21.7 ohm), with its arm damping at the low end of the
# published range (D_r 5e-6 to 0.0015), light friction, a small dead zone, encoder noise and 5 ms of
# transport delay: effects small enough that a swing-up exists (bench/swingup_feasibility.py).
real_style:
  enabled: true
  profile: courseware
  parameters:
    arm_damping_nms: 2.7e-4
  coulomb_friction_nm: 5.0e-4
  dead_zone_v: 0.1
  transport_delay_s: 0.005
