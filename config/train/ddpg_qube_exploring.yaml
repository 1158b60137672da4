# Tutorial §6: DDPG swing-up and balance of the QUBE-Servo 2, trained with exploring starts.
#   rl-hil train config/train/ddpg_qube_exploring.yaml --out models/ddpg_qube_exploring
# ddpg_qube.yaml plus three changes (docs/training.md, "On another CPU"): exploring_starts (training
# episodes start with the pendulum at any angle; the evaluator below and validation start hanging),
# NumStepsToLookAhead 5, and MaxEpisodes 200 (it needs 130,000 steps). On the 2026-12-21 machine
# (AMD EPYC) ddpg_qube.yaml hung on seeds 0, 5 and 6; this config, seed 0, stopped at episode 130
# with an agent that succeeds from 10 of 10 randomized starts. Which seeds train depends on the CPU.
# Networks, batch, buffer, L2 and gradient thresholds are the tutorial's. Departures, each found
# necessary in training here (docs/training.md has the evidence):
#   DiscountFactor 0.99 (tutorial 0.95: a 0.2 s horizon, shorter than the 1.3 s swing-up);
#   NoiseOptions: OU with MeanAttractionConstant 5 and StandardDeviation 1 (stationary std 0.32 of
#     the [-1, 1] action; the tutorial's Variance 1/sqrt(Ts) = 10 saturates every action);
#   critic LearnRate 1e-3 and TargetSmoothFactor 5e-3 (tutorial 1e-4 and 1e-3: with those the arm
#     still spun away after 30,000 steps);
#   MaxStepsPerEpisode 1000 (10 s; more swing-ups per step of experience). Validation runs the
#     env's full 20 s episode.
env_id: rl_hil/QubeSwingUp-v0
env_config: {plant: tutorial, exploring_starts: true}   # no early termination in simulation (the tutorial's isDone = 0)
agent: ddpg
seed: 0
output_dir: runs/ddpg_qube_exploring
agent_options:
  SampleTime: 0.01
  DiscountFactor: 0.99
  TargetSmoothFactor: 5.0e-3
  MiniBatchSize: 128
  NumStepsToLookAhead: 5
  ExperienceBufferLength: 1.0e+6
  NoiseOptions: {MeanAttractionConstant: 5.0, StandardDeviation: 1.0, StandardDeviationDecayRate: 1.0e-5, StandardDeviationMin: 0.1}
  ActorOptimizerOptions: {LearnRate: 1.0e-4, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  CriticOptimizerOptions: {LearnRate: 1.0e-3, GradientThreshold: 1, L2RegularizationFactor: 1.0e-4}
  actor: [{fc: 200}, {relu: null}, {fc: 200}, {relu: null}, {fc: 200}, {relu: null}, {fc: 200}, {relu: null}]
  critic:
    # The tutorial adds a 100-wide observation path to a 300-wide action path, which an addition
    # layer cannot do; both paths are 100 wide here.
    observation_path: [{fc: 100}, {leaky_relu: 0.5}, {fc: 100}]
    action_path: [{fc: 100}]
    common_path: [{leaky_relu: 0.5}, {fc: 100}, {leaky_relu: 0.5}]
training_options:
  MaxEpisodes: 200
  MaxStepsPerEpisode: 1000
  ScoreAveragingWindowLength: 5
  # The tutorial stops at EpisodeReward >= 10000 (about 1 s upright with its +100 flag). Training
  # episodes carry exploration noise and our greedy policy's quality swings between episodes, so we
  # stop on the evaluator instead: every 5 episodes, 10 greedy 20 s runs from randomized starts; stop
  # when the worst scores >= 1790, as in ddpg_qube.yaml (same reward, same evaluator). For this
  # agent 1790 means upright by about 1.95 s and held, arm inside its limit (its worst evaluation
  # run, 1796, was upright at 1.93 s; one whose arm passes 150 deg loses 1 per step beyond).
  StopTrainingCriteria: EvaluationStatistic
  StopTrainingValue: 1790
  SaveAgentCriteria: EvaluationStatistic
  SaveAgentValue: 1700
  Verbose: false
  Plots: training-progress
evaluator:
  EvaluationFrequency: 5
  NumEpisodes: 10
  EvaluationStatisticType: MinEpisodeReward
  RandomSeeds: 1000                  # validation (rl-hil validate) uses seeds 100-109: evaluation is not validation
  max_steps_per_episode: 2000        # the env's full 20 s episode
  env_config: {initial_noise: 0.3, exploring_starts: false}   # the randomized starts of validation, hanging
