# Tutorial §4: DQN speed control of the DC motor on a 1.0 rad/s step.
#   rl-hil train config/train/dqn_motor.yaml
# Option names are the toolbox's (rlDQNAgentOptions, rlOptimizerOptions, rlTrainingOptions).
env_id: rl_hil/DCMotorDQN-v0
env_config: {}                      # the tutorial's DQN task (config/envs/dc_motor_dqn.yaml)
agent: dqn
seed: 0
output_dir: runs/dqn_motor
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.99
  UseDoubleDQN: false               # the tutorial leaves the toolbox default of its release (false)
  TargetSmoothFactor: 1.0e-4
  ExperienceBufferLength: 2.0e+6
  MiniBatchSize: 128
  EpsilonGreedyExploration: {Epsilon: 0.9, EpsilonDecay: 1.0e-5, EpsilonMin: 0.02}
  CriticOptimizerOptions: {LearnRate: 1.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  critic: [{fc: 32}, {leaky_relu: 0.01}, {fc: 32}, {leaky_relu: 0.01}, {fc: 32}, {leaky_relu: 0.01}]
training_options:
  MaxEpisodes: 500
  MaxStepsPerEpisode: 1000
  ScoreAveragingWindowLength: 5
  # The tutorial stops at EpisodeReward >= 0 and saves at >= -2.5 on its own reward scale, which was
  # lost with its equations. On ours (+1 per step inside +-0.02 rad/s, quadratic cost otherwise)
  # the LQ-tracking baseline scores 901.7 over these 1000 steps; stop at 90 % of it.
  StopTrainingCriteria: EpisodeReward
  StopTrainingValue: 810
  SaveAgentCriteria: EpisodeReward
  SaveAgentValue: 810
  Verbose: false
  Plots: training-progress
