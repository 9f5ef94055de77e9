wall_time_s: 249.6
timesteps: 4014080
steps_per_s: 21034.2
best_score: 1.457606885741061
best_timesteps: 4000000
bc_samples: 640000
bc_loss: 0.00406
bc_wall_s: 58.7
