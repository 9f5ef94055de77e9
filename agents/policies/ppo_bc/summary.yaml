wall_time_s: 280.1
timesteps: 4014080
steps_per_s: 18525.8
best_score: 1.4558476266151859
best_timesteps: 4014080
bc_samples: 640000
bc_loss: 0.00376
bc_wall_s: 63.4
