wall_time_s: 1773.7
timesteps: 9657344
steps_per_s: 5444.6
best_score: 1.4045952801299224
best_timesteps: 7000064
