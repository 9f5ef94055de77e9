wall_time_s: 1743.9
timesteps: 79104000
steps_per_s: 45359.1
best_score: 1.3236822203847274
best_timesteps: 42000384
