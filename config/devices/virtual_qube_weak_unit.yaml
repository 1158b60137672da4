# Stands for a unit that differs from the model it was identified as, in the direction that slows a
# swing-up: the tutorial's parameter set with the motor resistance 20 % high (less torque per volt),
# the arm damping 30 % low, the pendulum 15 % heavier, 15 % shorter and 30 % more damped, as a second
# rig of the same type differs from the one the tutorial's values were identified on; with light
# friction, a small dead zone, encoder noise and 5 ms of transport delay.
real_style:
  enabled: true
  profile: tutorial
  parameters:
    motor_resistance_ohm: 26.04     # 21.7 x 1.2
    arm_damping_nms: 7.0e-4         # 1e-3 x 0.7
    pendulum_damping_nms: 1.04e-5   # 8e-6 x 1.3
    pendulum_mass_kg: 0.0276        # 0.024 x 1.15
    pendulum_length_m: 0.1071       # 0.126 x 0.85
  coulomb_friction_nm: 0.001
  dead_zone_v: 0.2
  transport_delay_s: 0.005
