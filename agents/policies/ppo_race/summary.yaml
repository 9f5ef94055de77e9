wall_time_s: 1743.1
timesteps: 49398784
steps_per_s: 28339.1
best_score: 1.4562620529311952
best_timesteps: 40000512
