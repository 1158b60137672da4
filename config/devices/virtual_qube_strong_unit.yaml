# Stands for a unit that differs from the model it was identified as, in the direction that helps a
# swing-up: the tutorial's parameter set with the motor resistance 20 % low (more torque per volt),
# the arm damping 30 % high, the pendulum 15 % lighter, 15 % longer and 30 % less damped; with light
# friction, a small dead zone, encoder noise and 5 ms of transport delay. The shipped policy swings
# it up faster than its own model: the board of "fine-tuning does no harm" (docs/finetune.md).
real_style:
  enabled: true
  profile: tutorial
  parameters:
    motor_resistance_ohm: 17.36     # 21.7 x 0.8
    arm_damping_nms: 1.3e-3         # 1e-3 x 1.3
    pendulum_damping_nms: 5.6e-6    # 8e-6 x 0.7
    pendulum_mass_kg: 0.0204        # 0.024 x 0.85
    pendulum_length_m: 0.1449       # 0.126 x 1.15
  coulomb_friction_nm: 0.001
  dead_zone_v: 0.2
  transport_delay_s: 0.005
