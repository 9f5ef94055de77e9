wall_time_s: 1781.0
timesteps: 12000256
steps_per_s: 6737.8
best_score: 1.2448811702870994
best_timesteps: 3000320
