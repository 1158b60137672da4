# Stands for nothing a bench should use: the example of a board bench/swingup_feasibility.py
# rejects. RealStyleConfig's defaults (docs/parameters.md, "Device configs"): the courseware plant
# with 2 mN·m of arm friction, a 0.3 V dead zone, 0.5 counts of encoder noise and a 20 ms delay.
# No swing-up at ±12 V stays within the arm's ±150°: CMA-ES over open-loop voltage plans, gradient
# polishing and CMA over the energy law's gains all stop about 60° short of upright
# (docs/finetune.md, "Boards").
real_style:
  enabled: true
