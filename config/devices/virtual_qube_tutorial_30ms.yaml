# A second real-style board, for bench/finetune_loop.py --device: the tutorial plant the policy
# trained on, with the real-style effects and the longest transport delay issue 3 allows
# (30 ms = 3 control periods); the other effects at their defaults (docs/parameters.md, "Device
# configs"). The shipped swing-up policy still swings it up but loses the balance (upright fraction
# 0.82 in simulation, about 0.26 here): a gap that stays inside what the logged runs visit, unlike
# the courseware board's (docs/finetune.md).
real_style:
  enabled: true
  profile: tutorial
  transport_delay_s: 0.03
