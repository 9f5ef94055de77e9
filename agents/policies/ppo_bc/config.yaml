run:
  total_timesteps: 4000000
  seed: 1
  n_envs: 256
  vec_env: batched
  plant: dynamic
  delay: 0.1
  delay_choices:
  - 0.0
  - 0.05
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
  procedural: 8
  refresh_every: 40
  reward_weights:
    progress: 0.1
    cte: 0.05
    action_rate: 0.1
    off_track: 50.0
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
  - random:7
  - random:11
  - random:23
  - random:42
  eval_laps: 2
  eval_freq: 500000
  torch_threads: 1
  pretrain:
    enabled: true
    steps: 1000
    noise: 0.15
    epochs: 10
    lr: 0.001
    dagger_iterations: 3
    dagger_steps: 500
    student_share: 0.75
    critic_updates: 10
ppo:
  n_steps: 64
  batch_size: 4096
  n_epochs: 4
  learning_rate: 2.0e-05
  lr_schedule: constant
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
policy:
  net_arch:
    pi:
    - 128
    - 128
    vf:
    - 128
    - 128
  activation_fn: tanh
  log_std_init: -2.5
  ortho_init: true
task: dynamic_delays
wrapper:
  waypoint_count: 20
  waypoint_spacing: 5.0
  control_dt: 0.05
  slots: 6
  delay_feature: true
