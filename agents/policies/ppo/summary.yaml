wall_time_s: 1747.6
timesteps: 15174656
steps_per_s: 8682.9
best_score: 0.9926308013843906
best_timesteps: 6000640
