# Tutorial §4: DQN speed control of the DC motor on a 1.0 rad/s step (the env's defaults, written out).
# Load: gymnasium.make(id, config=yaml["config"]); any field left out keeps its default.
id: rl_hil/DCMotorDQN-v0
config:
  sample_time_s: 0.01
  episode_steps: 1000          # 10 s (the tutorial's text says 100 s; 1000 x 0.01 s is 10 s)
  initial_speed_max_rad_s: 0.2
  actuator_noise_std_v: 0.0
  reference: {kind: step, amplitude: 1.0, time_s: 0.0}
  reward: {error: 0.01, error_rate: 0.0, voltage: 1.0e-5, band: 0.02, flag: 1.0}
  terminate_on_safety_limits: false
