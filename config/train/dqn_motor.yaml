# Tutorial §4: DQN speed control of the DC motor on a 1.0 rad/s step.
#   rl-hil train config/train/dqn_motor.yaml
# Option names are the toolbox's (rlDQNAgentOptions, rlOptimizerOptions, rlTrainingOptions).
# Networks, γ, batch, buffer, ε and its floor are the tutorial's. NOT YET TRAINED TO ITS ACCEPTANCE
# (docs/training.md lists the runs): with the tutorial's LearnRate 1e-4, TargetSmoothFactor 1e-4 and
# EpsilonDecay 1e-5 the greedy policy still missed the reference by 0.6-0.9 rad/s after 187,000
# steps; the values below (LearnRate 1e-3, TargetSmoothFactor 1e-3, EpsilonDecay 1e-4, double DQN)
# came closest (0.021 rad/s), with a policy that ignores the state.
env_id: rl_hil/DCMotorDQN-v0
env_config: {}                      # the tutorial's DQN task (config/envs/dc_motor_dqn.yaml)
agent: dqn
seed: 0
output_dir: runs/dqn_motor
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.99
  UseDoubleDQN: true
  TargetSmoothFactor: 1.0e-3
  ExperienceBufferLength: 2.0e+6
  MiniBatchSize: 128
  EpsilonGreedyExploration: {Epsilon: 0.9, EpsilonDecay: 1.0e-4, EpsilonMin: 0.02}
  CriticOptimizerOptions: {LearnRate: 1.0e-3, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  critic: [{fc: 32}, {leaky_relu: 0.01}, {fc: 32}, {leaky_relu: 0.01}, {fc: 32}, {leaky_relu: 0.01}]
training_options:
  MaxEpisodes: 400
  MaxStepsPerEpisode: 1000
  ScoreAveragingWindowLength: 5
  # The tutorial stops at EpisodeReward >= 0 and saves at >= -2.5 on its own reward scale, which was
  # lost with its equations. On ours (+1 per step inside +-0.02 rad/s, quadratic cost otherwise) the
  # LQ-tracking baseline scores 906.8 on this 10 s step. Stop when the greedy policy's mean over 3
  # evaluation episodes (random initial speeds) reaches 97 % of it.
  StopTrainingCriteria: EvaluationStatistic
  StopTrainingValue: 880
  SaveAgentCriteria: EvaluationStatistic
  SaveAgentValue: 850
  Verbose: false
  Plots: training-progress
evaluator:
  EvaluationFrequency: 2
  NumEpisodes: 3
  EvaluationStatisticType: MeanEpisodeReward
  RandomSeeds: 1000
