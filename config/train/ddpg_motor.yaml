# Tutorial §5: DDPG speed tracking of the DC motor on a varying-step reference.
#   rl-hil train config/train/ddpg_motor.yaml
env_id: rl_hil/DCMotorTracking-v0
env_config: {}                      # random steps 0.1..1.1 rad/s held 1..3 s, 600-step episodes
agent: ddpg
seed: 0
output_dir: runs/ddpg_motor
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.9
  TargetSmoothFactor: 1.0e-3
  MiniBatchSize: 128
  ExperienceBufferLength: 1.0e+6
  # The tutorial's NoiseOptions.Variance = 1*0.5/sqrt(Ts) in the toolbox's older OU naming (it is
  # the standard deviation), with VarianceDecayRate 1e-6.
  NoiseOptions: {Variance: 5.0, VarianceDecayRate: 1.0e-6}
  ActorOptimizerOptions: {LearnRate: 1.0e-5, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  CriticOptimizerOptions: {LearnRate: 1.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  actor: [{fc: 32}, {leaky_relu: 0.5}, {fc: 32}, {leaky_relu: 0.5}, {fc: 32}, {leaky_relu: 0.5}]
  critic:
    observation_path: [{fc: 16}, {leaky_relu: 0.5}, {fc: 16}]
    action_path: [{fc: 16}]
    common_path: [{leaky_relu: 0.5}, {fc: 16}, {leaky_relu: 0.5}]
training_options:
  MaxEpisodes: 1000
  MaxStepsPerEpisode: 600
  ScoreAveragingWindowLength: 5
  # The tutorial stops at EpisodeReward >= -1 on its lost reward scale; ours gives +100 per step in
  # the +-0.02 rad/s band, so a policy in band for 80 % of a 600-step episode scores about 48,000.
  StopTrainingCriteria: AverageReward
  StopTrainingValue: 48000
  SaveAgentCriteria: EpisodeReward
  SaveAgentValue: 48000
  Verbose: false
  Plots: training-progress
