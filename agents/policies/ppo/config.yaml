run:
  total_timesteps: 120000000
  seed: 2
  n_envs: 1024
  vec_env: batched
  plant: dynamic
  delay: 0.1
  delay_choices:
  - 0.0
  - 0.05
  - 0.1
  - 0.1
  - 0.15
  - 0.2
  - 0.25
  - 0.3
  max_pending: 6
  laps: 3
  train_tracks:
  - lakeside
  - oval
  - technical
  - sweeper
  - kidney
  - circle
  - lake
  - Austin
  - Catalunya
  - IMS
  - MexicoCity
  - MoscowRaceway
  - Norisring
  - Nuerburgring
  - Oschersleben
  - SaoPaulo
  - Sepang
  - Shanghai
  - Sochi
  procedural: 32
  refresh_every: 40
  stall_time: 5.0
  recovery_starts: 0.0
  profile_starts: true
  randomization:
    mu: null
    mass_scale:
    - 1.0
    - 1.0
    patch_share: 0.0
    patch_length:
    - 0.1
    - 0.1
    patch_mu:
    - 0.5
    - 0.5
    delay_offsets:
    - 0.0
    noise:
      position: 0.0
      heading: 0.0
      speed: 0.0
      waypoints: 0.0
    noise_scale:
    - 1.0
    - 1.0
    jitter:
    - 0.0
  log_std_ceiling: null
  edge_features: false
  motion_features: false
  steer_accel: 15.0
  balance_tracks: true
  reward_weights:
    progress: 0.1
    cte: 0.0
    action_rate: 0.01
    off_track: 400.0
    tracking: 0.08
    tracking_scale: 0.5
    offset: 0.0
    limits: 0.0
  normalize:
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
  eval_tracks:
  - lakeside
  - oval
  - technical
  - sweeper
  - kidney
  - circle
  - lake
  - Catalunya
  eval_laps: 2
  eval_freq: 1000000
  torch_threads: 1
  max_wall_s: 1740
  pretrain:
    enabled: false
    steps: 1000
    noise: 0.15
    epochs: 10
    lr: 0.001
    dagger_iterations: 3
    dagger_steps: 500
    student_share: 0.75
    critic_updates: 10
ppo:
  n_steps: 16
  batch_size: 1024
  n_epochs: 5
  learning_rate: 0.0003
  lr_schedule: adaptive
  adaptive_kl: 0.01
  gamma: 0.998
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  use_sde: true
  sde_sample_freq: -1
policy:
  net_arch:
    pi:
    - 64
    - 64
    vf:
    - 64
    - 64
  activation_fn: tanh
  log_std_init: -2.5
  ortho_init: true
  bounded_mean: true
task: scratch_accel
wrapper:
  waypoint_count: 20
  waypoint_spacing: 5.0
  control_dt: 0.05
  slots: 6
  delay_feature: true
  edge_feature: false
  motion_feature: false
