wall_time_s: 1744.8
timesteps: 37176320
steps_per_s: 21307.2
best_score: 1.406124263745496
best_timesteps: 37176320
