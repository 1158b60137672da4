# A rig the fine-tuning method was not tuned on: written after the method was fixed, to check it on
# boards outside config/devices/ (the bench's default skips this folder; docs/finetune.md has the rows).
# A unit off its model in mixed directions (R_m +25 %, D_r +30 %, D_p +50 %, m_p -10 %, L_p +10 %),
# 1.5 mN·m friction, 0.25 V dead zone, 15 ms delay. Feasible: python bench/swingup_feasibility.py --devices THIS
real_style:
  enabled: true
  profile: tutorial
  parameters:
    motor_resistance_ohm: 27.1      # 21.7 x 1.25
    arm_damping_nms: 1.3e-3         # 1e-3 x 1.3
    pendulum_damping_nms: 1.2e-5    # 8e-6 x 1.5
    pendulum_mass_kg: 0.0216        # 0.024 x 0.9
    pendulum_length_m: 0.1386       # 0.126 x 1.1
  coulomb_friction_nm: 0.0015
  dead_zone_v: 0.25
  transport_delay_s: 0.015
