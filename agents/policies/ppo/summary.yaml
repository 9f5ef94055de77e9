wall_time_s: 1761.0
timesteps: 11994112
steps_per_s: 6810.7
best_score: 1.1819656107691416
best_timesteps: 11994112
