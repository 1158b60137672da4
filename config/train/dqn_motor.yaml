# Tutorial §4: DQN speed control of the DC motor on a 1.0 rad/s step.
#   rl-hil train config/train/dqn_motor.yaml
# Option names are the toolbox's (rlDQNAgentOptions, rlOptimizerOptions, rlTrainingOptions).
# Networks (2-32-32-32-1201, leaky ReLU 0.01), the action set 0:0.01:12 V, γ, batch, buffer, ε and
# its floor are the tutorial's. Departures, each with the run that motivated it (docs/training.md,
# "DC motor, DQN"):
#   training episodes start anywhere in 0..1.2 rad/s (tutorial 0..0.2) and last 250 steps (tutorial
#     1000): uniform random voltages average 6 V and never bring the motor near 1 rad/s, so with the
#     tutorial's starts the only experience near the reference was the greedy policy's own (D1-M6;
#     A1, these options with the tutorial's starts: one constant voltage, then 0.23 rad/s short);
#   the flag band is +-0.01 rad/s (ours was +-0.02), a margin rather than what made it train (A2 at
#     +-0.02 also trains): the stop criterion then certifies a steady state well inside the
#     acceptance's +-0.02, where a flag-only optimum may sit at the band's edge (D2 settled at 0.021);
#   hard target updates every 1000 steps (TargetSmoothFactor 1), 4-step returns, LearnRate 5e-4,
#     EpsilonDecay 3e-5 (tutorial: soft τ = 1e-4, 1-step, 1e-4, 1e-5): the soft-target runs D1-D3
#     never held the reference or held it with one voltage whatever the state.
# Evaluation (and the stop criterion) uses the tutorial's task: starts in 0..0.2 rad/s, 1000 steps.
env_id: rl_hil/DCMotorDQN-v0
env_config:                         # the tutorial's DQN task (config/envs/dc_motor_dqn.yaml) except:
  initial_speed_max_rad_s: 1.2      # exploring starts over the whole speed range (12 V settles at 1.199)
  reward: {band: 0.01}              # flag inside +-0.01 rad/s (the other weights keep their defaults)
agent: dqn
seed: 0
output_dir: runs/dqn_motor
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.99
  UseDoubleDQN: true
  TargetSmoothFactor: 1.0           # with TargetUpdateFrequency: a hard copy every 1000 steps
  TargetUpdateFrequency: 1000
  NumStepsToLookAhead: 4
  ExperienceBufferLength: 2.0e+6
  MiniBatchSize: 128
  EpsilonGreedyExploration: {Epsilon: 0.9, EpsilonDecay: 3.0e-5, EpsilonMin: 0.02}
  CriticOptimizerOptions: {LearnRate: 5.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  critic: [{fc: 32}, {leaky_relu: 0.01}, {fc: 32}, {leaky_relu: 0.01}, {fc: 32}, {leaky_relu: 0.01}]
training_options:
  MaxEpisodes: 1000                 # 250,000 steps at most; seeds 0, 1, 2 stopped at 58,000-144,000
  MaxStepsPerEpisode: 250
  ScoreAveragingWindowLength: 5
  # The tutorial stops at EpisodeReward >= 0 and saves at >= -2.5 on its own reward scale, which was
  # lost with its equations. On ours (+1 per step inside +-0.01 rad/s, quadratic cost otherwise) the
  # LQ-tracking baseline scores 869-871 on the evaluation episodes. Stop when the greedy policy's mean
  # over 3 evaluation episodes reaches 880.
  StopTrainingCriteria: EvaluationStatistic
  StopTrainingValue: 880
  SaveAgentCriteria: EvaluationStatistic
  SaveAgentValue: 850
  Verbose: false
  Plots: training-progress
evaluator:
  EvaluationFrequency: 4            # every 1000 training steps
  NumEpisodes: 3
  EvaluationStatisticType: MeanEpisodeReward
  RandomSeeds: 1000
  max_steps_per_episode: 1000       # the tutorial's 10 s episode
  env_config: {initial_speed_max_rad_s: 0.2}   # the tutorial's starts
