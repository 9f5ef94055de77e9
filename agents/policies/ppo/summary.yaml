wall_time_s: 1744.5
timesteps: 83133440
steps_per_s: 47655.0
best_score: 1.3038840796275046
best_timesteps: 61000704
