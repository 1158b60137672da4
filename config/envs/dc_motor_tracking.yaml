# Tutorial §5: DDPG speed tracking of a 60 s random-step reference (the env's defaults, written out).
id: rl_hil/DCMotorTracking-v0
config:
  sample_time_s: 0.01
  episode_steps: 600
  initial_speed_max_rad_s: 0.2
  actuator_noise_std_v: 0.0
  reference: {kind: random_steps, amplitude_min: 0.1, amplitude_max: 1.1, hold_min_s: 1.0, hold_max_s: 3.0, duration_s: 60.0}
  reward: {error: 0.01, error_rate: 1.0e-4, voltage: 1.0e-5, band: 0.02, flag: 1.0}
  observation: {speed_max_rad_s: 1.2, rate_max_rad_s2: 2.0}
  terminate_on_safety_limits: false
