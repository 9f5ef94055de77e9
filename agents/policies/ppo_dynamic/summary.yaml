wall_time_s: 790.3
timesteps: 12009472
steps_per_s: 15195.4
best_score: 0.5525478772328739
