# PPO for mpc_gym/TrackFollow-v0, rl-baselines3-zoo style.
# `default` holds every key; a task entry overrides some of them (deep merge); the command line
# overrides last (see `python -m agents.train_ppo --help`). Three sections:
#   run:    everything about the run that is not a PPO argument (budget, envs, tracks, eval)
#   ppo:    keyword arguments of stable_baselines3.PPO (numbers only; schedules by name)
#   policy: policy_kwargs (net_arch, activation by name, log_std_init)
default:
  run:
    total_timesteps: 4_000_000
    seed: 0
    n_envs: 256
    vec_env: batched            # batched | dummy | subproc
    plant: dynamic
    delay: 0.1                  # s, actuation delay of every training car (and of the evaluations)
    delay_choices: null         # list of s: each car draws its delay from these at every reset
                                # (then the delay is a policy feature; needs vec_env: batched)
    max_pending: null           # pending-command slots (default: enough for the largest delay)
    laps: 3                     # episode truncated after this many laps (and a time limit)
    train_tracks: [lakeside, oval, technical, sweeper, kidney, circle]
    procedural: 8               # "random:<seed>" tracks in the rolling pool
    refresh_every: 40           # steps between replacing one procedural track (0: fixed pool)
    stall_time: null            # s: a car gaining < 1 m along the track in this long ends its episode with the
                                # off-track penalty (batched VecEnv only; null: no stall rule)
    recovery_starts: 0.0        # share of random starts that are slow (< 5 m/s) starts anywhere across the road,
                                # up to 0.9 of the half width (mpc_gym.env.random_starts): learning to drive away
                                # from an edge instead of standing there (batched VecEnv only)
    profile_starts: false       # true: a random start's speed is a uniform share of the reference lap's speed at
                                # its place (mpc_gym.reference.speed_profile) instead of 0-20 m/s: the learner
                                # meets every speed the car can hold, and the braking it needs (batched VecEnv only)
    randomization:              # domain randomisation, each car drawn at each reset (mpc_gym.randomization;
                                # batched VecEnv only). These values are off: nothing drawn, the nominal stream
      mu: null                  # [lo, hi]: tyre-road friction ~ U(lo, hi) (null: the car's 1.0), e.g. [0.6, 1.0]
      mass_scale: [1.0, 1.0]    # [lo, hi]: mass and yaw inertia times ~ U(lo, hi), e.g. [1.0, 1.25]
      patch_share: 0.0          # probability of a low-grip patch on the lap (start ~ U(0, 1) of the lap)
      patch_length: [0.1, 0.1]  # [lo, hi]: its length, fraction of the lap
      patch_mu: [0.5, 0.5]      # [lo, hi]: the friction on it
      delay_offsets: [0.0]      # s: the plant's delay minus the told one, one drawn per car (the policy keeps
                                # seeing the told delay), multiples of 0.01 s, e.g. [-0.05, 0.0, 0.05, 0.1]
      noise: {position: 0.0, heading: 0.0, speed: 0.0, waypoints: 0.0}   # sensor noise std: m, rad, m/s, m
      noise_scale: [1.0, 1.0]   # [lo, hi]: each car's factor on those std
      jitter: [0.0]             # s: each car's largest extra delay per command, one drawn per car (each command's
                                # extra uniform on 0..jitter in 0.01 s steps, never reordering), e.g. [0.0, 0.04]
    log_std_ceiling: null       # {start, end, from_steps, to_steps}: cap the policy's log std (normalised action)
                                # on a schedule of env steps, linear from start to end (agents.ppo_schedules)
    edge_features: false        # true: the policy also reads the track's left and right widths at its 20 waypoints
                                # (the observation's `widths`, the track map the mpcc agent has; mpc_gym.wrappers)
    motion_features: false      # true: the policy also reads how its speed, cte and epsi changed since its previous
                                # observation, per second (mpc_gym.wrappers): a car sliding on a wet road shows
    predicted_features: false   # true: the policy also reads its speed, cte and epsi predicted to the end of its delay
                                # with the commands still pending (the MPC's latency compensation, as features;
                                # mpc_gym.wrappers, mpc_gym.pipeline.observed_after_delay; batched VecEnv only)
    steer_accel: null           # m/s^2: the steering action is a lateral-acceleration demand, this much at full
                                # deflection, turned into the steering angle at the observed speed
                                # (mpc_gym.wrappers.steering_for_lateral_accel; null: the action is the angle;
                                # batched VecEnv only)
    steer_feedforward: false    # true (with steer_accel): the path's curvature where the command acts (at the car's
                                # speed times its delay plus half a control period along the waypoints) is added to
                                # the steering demand, so the action 0 follows the centre line and the policy learns
                                # the correction (mpc_gym.wrappers.path_feedforward_curvature; batched VecEnv only)
    balance_tracks: false       # true: car i always drives track i % tracks (the same share of samples per
                                # track); false: a car draws a new track at each reset, so the tracks where
                                # episodes end early (crashes) get fewer samples
    reward_weights: {progress: 0.1, cte: 0.05, action_rate: 0.1, off_track: 50.0, tracking: 0.0, tracking_scale: 1.0, offset: 0.0, limits: 0.0}
    normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
    eval_tracks: [lakeside, oval, technical, sweeper, kidney, circle, "random:7", "random:11", "random:23", "random:42"]
    eval_laps: 2
    eval_freq: 500_000          # env steps between deterministic evaluations (each saved in checkpoints/)
    torch_threads: 1
    max_wall_s: null            # stop training after this many seconds of learning (null: no limit)
    pretrain:                   # behaviour cloning of the pursuit driver (agents/ppo_pretrain.py)
      enabled: true
      steps: 1000               # VecEnv steps of demonstrations (x n_envs samples)
      noise: 0.15               # std of the executed-action noise (labels stay clean)
      epochs: 10
      lr: 1.0e-3
      dagger_iterations: 3      # DAgger rounds after plain cloning (0: none)
      dagger_steps: 500         # VecEnv steps per round
      student_share: 0.75       # fraction of cars driven by the cloned actor in a round
      critic_updates: 10        # first PPO updates train the critic only
  ppo:
    n_steps: 64                 # per env: 256 x 64 = 16384 samples per update
    batch_size: 4096
    n_epochs: 4
    learning_rate: 2.0e-5
    lr_schedule: constant        # constant | linear (decays to 0 at the end) | adaptive (to a KL per update)
    adaptive_kl: null           # target approximate KL per update of the adaptive schedule (e.g. 0.01)
    gamma: 0.995
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
    use_sde: false              # gSDE: noise a linear function of the policy's last hidden layer, its matrix
                                # redrawn every sde_sample_freq steps (-1: each rollout), so it is smooth in time;
                                # its std grows with the hidden width: with 64 tanh features, log_std_init -2.5 gives about 0.4
                                # (measured on a fresh 64x64 policy: 0.40 per action)
    sde_sample_freq: -1
  policy:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: tanh         # tanh | relu | elu
    log_std_init: -2.5          # small exploration noise: the actor starts from behaviour cloning
    ortho_init: true
    bounded_mean: false         # tanh on the Gaussian mean, keeping it inside the action box (agents/ppo_policy.py)

dynamic: {}

kinematic:
  run: {plant: kinematic}

# One policy for every delay of the benchmark's sweep: randomised per-car delay 0-0.3 s, 6 slots.
dynamic_delays:
  run:
    delay_choices: [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3]
    max_pending: 6

# PPO from scratch with white action noise (the shipped recipe of sessions 5-11; `scratch` below adds
# smooth exploration to it): no cloning, no teacher, only the environment's reward (see the policy card
# agents/policies/ppo/README.md for what mattered). Training tracks: built-ins, the lake track, the
# 12 training circuits of agents/tracksets.py and a rolling pool of procedural tracks; the 8 held-out
# circuits never appear here (a test checks).
scratch_white:
  run:
    total_timesteps: 60_000_000  # a cap: the wall-time budget ends the run first
    max_wall_s: 1740            # 29 min of learning: the 30-minute budget with the final evaluation
    n_envs: 1024                # many cars per update: the batched sim's cost is per track group
    train_tracks: [lakeside, oval, technical, sweeper, kidney, circle, lake, Austin, Catalunya, IMS,
                   MexicoCity, MoscowRaceway, Norisring, Nuerburgring, Oschersleben, SaoPaulo, Sepang,
                   Shanghai, Sochi]
    procedural: 32              # 32 of the 51 tracks procedural: the policy meets a new corner far more often
                                # than a known one (held-out + unseen procedural 17/18 with 32, 11/18 with 8)
    delay_choices: [0.0, 0.05, 0.1, 0.1, 0.15, 0.2, 0.25, 0.3]   # 0.1 s listed twice: twice the weight
    max_pending: 6
    balance_tracks: true        # every track keeps its share of the cars, however early its episodes end
    stall_time: 5.0             # standing still ends the episode with the crash penalty: no refuge from risk
    # off_track 400 = 4 km of progress, several laps: 3 clean laps need a crash rate far below one per
    # discount horizon (25 s); with the tracking term (driving never pays less than standing) and the
    # stall rule, a large crash penalty does not teach the policy to crawl or to stop
    reward_weights: {progress: 0.1, tracking: 0.08, tracking_scale: 0.5, cte: 0.0, action_rate: 0.01, off_track: 400.0}
    eval_tracks: [lakeside, oval, technical, sweeper, kidney, circle, lake, Catalunya]   # training tracks only
    eval_freq: 1_000_000
    pretrain: {enabled: false}
  ppo:
    n_steps: 16                 # x 1024 cars = 16384 samples per update
    batch_size: 1024            # 16 minibatches x 5 epochs = 80 gradient steps per update
    n_epochs: 5
    learning_rate: 3.0e-4       # the start: the adaptive schedule holds the KL per update near adaptive_kl
    lr_schedule: adaptive
    adaptive_kl: 0.01
    gamma: 0.998                # a 25 s horizon: a crash 20 s ahead must still cost more than speed gains
  policy:
    net_arch: {pi: [64, 64], vf: [64, 64]}   # a third of 128x128's update cost: 2.5x the steps in the budget
    log_std_init: -1.0
    bounded_mean: true          # the throttle mean must not drift past full throttle (agents/ppo_policy.py)

# The shipped `ppo` recipe of sessions 12-14 (`agents/policies/ppo_gsde`): `scratch_white` with SB3's
# state-dependent exploration (gSDE) and random
# starts at the reference lap's speeds. The action noise is a linear function of the policy's last hidden
# layer, its matrix redrawn every rollout, so it is smooth in time; the policy tracks 2-3 times closer
# than with white noise (sessions 11-12, agents/policies/ppo/README.md).
scratch_gsde:
  extends: scratch_white
  run:
    total_timesteps: 90_000_000  # a cap: the 29-minute budget ends the run first (77-89M steps on this machine,
                                 # session 12: a faster machine would reach the cap before the budget)
    profile_starts: true        # random starts at a share of the reference lap's speed there: the learner meets
                                # every speed the car can hold and the braking it needs (session 12: held-out
                                # + procedural 16.0 of 18 over three seeds, 14.7 without)
  ppo: {use_sde: true, sde_sample_freq: -1}
  policy:
    log_std_init: -2.5          # an action noise std of about 0.4 at the start (see use_sde in default)

# The exploration's pace-for-margin trade (sessions 13-14, the policy card): `scratch_gsde` with an entropy bonus
# that keeps gSDE's noise from collapsing. Over three seeds: best lap 1.13-1.37x the MPC's by group (scratch_gsde:
# 1.29-1.67x), generalisation 15.0 of 18 (scratch_gsde: 16.0); the seed the card's rule ranks first loses 11 of
# the 24 robustness runs (scratch_gsde's shipped seed 2). The bonus 0.01 lands between: the error closer, the pace the same.
scratch_pace:
  extends: scratch_gsde
  run:
    total_timesteps: 120_000_000   # the cap of the card's runs (the budget ends them first: 45-61M steps)
  ppo: {ent_coef: 0.02}

# The shipped `ppo` recipe (session 15): `scratch_gsde` with the steering action read as a lateral
# acceleration. An angle command's error costs lateral acceleration in proportion to the speed squared,
# so gSDE's noise and the network's resolution are fine at 5 m/s and coarse at 40 m/s; as an acceleration
# they are the same at every speed. 15 m/s^2 at full deflection: 1.5 times the tyres' grip (room for the
# dynamic plant's understeer); full lock at and below 9.27 m/s. With the entropy bonus 0.01 (without it
# the noise collapsed as in `scratch_gsde`: seed 0 lapped 16 of 19 training tracks at best, at 8.0M steps).
# Over three seeds: best lap 1.12-1.22x the MPC's by group (scratch_gsde: 1.37-1.50x), generalisation
# 17.0 of 18 (16.0); the policy card has the figures.
scratch:
  extends: scratch_gsde
  run:
    total_timesteps: 120_000_000   # a cap: the 29-minute budget ends the run first (35-73M steps, session 15)
    steer_accel: 15.0
  ppo: {ent_coef: 0.01}

# `scratch` with the car predicted through its delay as features (session 17): speed, cte and epsi where the
# command now computed starts to act, the MPC's latency compensation given to the policy instead of learned
# from the pending commands. Seeds 2, 0, 1: generalisation 14, 18, 16 of 18 (the shipped recipe 17.0 on average);
# cte 5.26-7.97x the MPC's, pooled by group (shipped 4.36-6.68x); not shipped (the policy card, "Session 17").
scratch_predicted:
  extends: scratch
  run:
    predicted_features: true

# `scratch_predicted` with the path's curvature as a steering feedforward (session 17): the action 0 follows the
# centre line's bend where the command acts; the policy learns the feedback and the corrections. Seeds 2, 0:
# generalisation 17, 16, 17 of 18; cte 4.17-6.93x the MPC's, pooled by group; not shipped.
scratch_feedforward:
  extends: scratch_predicted
  run:
    steer_feedforward: true

# The reward's speed-for-reliability trade, one weighting further towards speed (see the policy card):
# the offset term (charged per step, so slowing down no longer lowers the tracking cost) instead of
# the tracking term, and half the crash penalty. Seed 0: best lap 1.03x the MPC's on the built-ins
# (scratch_white: 1.43x), but it laps 6 of 12 training circuits and 1 of 8 held-out ones (scratch_white: 12, 7).
scratch_fast:
  extends: scratch_white
  run:
    reward_weights: {tracking: 0.0, offset: 0.04, off_track: 200.0}

# Racing (issue 12): progress only, the whole width free. No tracking or offset term; the `limits` term
# charges each step 1 per metre of the car body over the nearer edge (mpc_gym.rewards), and leaving the
# track still ends the episode with the crash penalty. Same observation as `ppo` (no edge features).
race:
  extends: scratch_white
  run:
    reward_weights: {tracking: 0.0, offset: 0.0, limits: 1.0, off_track: 200.0}

# Racing with the track map (issue 12): `race` plus the widths at the waypoints as features, what the
# contouring MPC (`mpcc`) knows of the edges.
race_edges:
  extends: race
  run:
    edge_features: true

# A few hundred steps with a tiny network (tests, CI).
smoke:
  run:
    total_timesteps: 512
    n_envs: 8
    procedural: 1
    refresh_every: 0
    train_tracks: [circle]
    eval_tracks: [circle]
    eval_laps: 1
    eval_freq: 256
    pretrain: {steps: 8, epochs: 1, critic_updates: 1, dagger_iterations: 1, dagger_steps: 4}
  ppo: {n_steps: 32, batch_size: 64, n_epochs: 1}
  policy: {net_arch: {pi: [8], vf: [8]}}
