wall_time_s: 1762.3
timesteps: 17000448
steps_per_s: 9646.9
best_score: 1.3177319091202933
best_timesteps: 6000640
