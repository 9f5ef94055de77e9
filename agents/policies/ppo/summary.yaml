wall_time_s: 1768.1
timesteps: 8029184
steps_per_s: 4540.8
best_score: 0.45466414022153745
best_timesteps: 4000768
