# Tutorial §6: DDPG swing-up and balance of the QUBE-Servo 2.
#   rl-hil train config/train/ddpg_qube.yaml
env_id: rl_hil/QubeSwingUp-v0
env_config: {plant: tutorial}       # no early termination in simulation (the tutorial's isDone = 0)
agent: ddpg
seed: 0
output_dir: runs/ddpg_qube
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.95
  TargetSmoothFactor: 1.0e-3
  MiniBatchSize: 128
  ExperienceBufferLength: 2.0e+6
  NoiseOptions: {Variance: 10.0, VarianceDecayRate: 1.0e-6}   # 1/sqrt(Ts), the tutorial's value
  ActorOptimizerOptions: {LearnRate: 1.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  CriticOptimizerOptions: {LearnRate: 1.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  actor: [{fc: 200}, {relu: null}, {fc: 200}, {relu: null}, {fc: 200}, {relu: null}, {fc: 200}, {relu: null}]
  critic:
    # The tutorial adds a 100-wide observation path to a 300-wide action path, which an addition
    # layer cannot do; both paths are 100 wide here.
    observation_path: [{fc: 100}, {leaky_relu: 0.5}, {fc: 100}]
    action_path: [{fc: 100}]
    common_path: [{leaky_relu: 0.5}, {fc: 100}, {leaky_relu: 0.5}]
training_options:
  MaxEpisodes: 1000
  MaxStepsPerEpisode: 2000
  ScoreAveragingWindowLength: 5
  # Tutorial: stop at EpisodeReward >= 10000 (about 1 s upright with its +100 flag). Held upright
  # from 3 s to the end of the 20 s episode scores about 160,000 on our reward; stop there.
  StopTrainingCriteria: EpisodeReward
  StopTrainingValue: 160000
  SaveAgentCriteria: EpisodeReward
  SaveAgentValue: 100000
  Verbose: false
  Plots: training-progress
