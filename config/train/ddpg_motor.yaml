# Tutorial §5: DDPG speed tracking of the DC motor on a varying-step reference.
#   rl-hil train config/train/ddpg_motor.yaml
# Networks, γ, batch, buffer, L2 and gradient thresholds are the tutorial's. Departures (see
# docs/training.md):
#   NoiseOptions: OU with MeanAttractionConstant 5 and StandardDeviation 0.5, a stationary std of
#     0.16 (8 % of the [-1, 1] action, inside the tutorial's own "1 % to 10 % of the action range");
#     its Variance 0.5/sqrt(Ts) = 5 with the default MeanAttractionConstant 0.15 has a stationary std
#     of 9 and saturates every action;
#   learning rates 1e-4 (actor) and 1e-3 (critic), TargetSmoothFactor 5e-3 (tutorial 1e-5, 1e-4
#     and 1e-3), as in the QUBE config.
env_id: rl_hil/DCMotorTracking-v0
env_config: {}                      # random steps 0.1..1.1 rad/s held 1..3 s, 600-step episodes
agent: ddpg
seed: 0
output_dir: runs/ddpg_motor
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.9
  TargetSmoothFactor: 5.0e-3
  MiniBatchSize: 128
  ExperienceBufferLength: 1.0e+6
  NoiseOptions: {MeanAttractionConstant: 5.0, StandardDeviation: 0.5, StandardDeviationDecayRate: 1.0e-5, StandardDeviationMin: 0.05}
  ActorOptimizerOptions: {LearnRate: 1.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  CriticOptimizerOptions: {LearnRate: 1.0e-3, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  actor: [{fc: 32}, {leaky_relu: 0.5}, {fc: 32}, {leaky_relu: 0.5}, {fc: 32}, {leaky_relu: 0.5}]
  critic:
    observation_path: [{fc: 16}, {leaky_relu: 0.5}, {fc: 16}]
    action_path: [{fc: 16}]
    common_path: [{leaky_relu: 0.5}, {fc: 16}, {leaky_relu: 0.5}]
training_options:
  MaxEpisodes: 300
  MaxStepsPerEpisode: 600
  ScoreAveragingWindowLength: 5
  # The tutorial stops at EpisodeReward >= -1 on its lost reward scale. Ours gives +1 per step in
  # the +-0.02 rad/s band. The evaluator runs 3 greedy 60 s random-step references (seeds 1000-1002;
  # validation uses 1-3), on which the LQ-tracking baseline scores 3892, 4169 and 3952; stop when
  # the worst of the three reaches 4500. (A mean over five 6 s episodes, tried first, stopped at
  # policies that tracked on average but stuck at one reference for a whole hold.)
  StopTrainingCriteria: EvaluationStatistic
  StopTrainingValue: 4500
  SaveAgentCriteria: EvaluationStatistic
  SaveAgentValue: 4200
  Verbose: false
  Plots: training-progress
evaluator:
  EvaluationFrequency: 5
  NumEpisodes: 3
  EvaluationStatisticType: MinEpisodeReward
  RandomSeeds: 1000
  max_steps_per_episode: 6000
  env_config: {episode_steps: 6000}   # the full 60 s random-step reference
