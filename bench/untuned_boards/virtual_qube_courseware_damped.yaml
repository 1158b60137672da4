# A rig the fine-tuning method was not tuned on: written after the method was fixed, to check it on
# boards outside config/devices/ (the bench's default skips this folder; docs/finetune.md has the rows).
# The courseware plant with its arm damping mid-range (D_r 1.0e-3 of 5e-6..0.0015), a 10 % longer
# pendulum, 1 mN·m friction, 0.15 V dead zone, 10 ms delay. Feasible: python bench/swingup_feasibility.py --devices THIS
real_style:
  enabled: true
  profile: courseware
  parameters:
    arm_damping_nms: 1.0e-3
    pendulum_length_m: 0.1419       # 0.129 x 1.1
  coulomb_friction_nm: 0.001
  dead_zone_v: 0.15
  transport_delay_s: 0.01
