# A delay-robustness study, the grid in one file (python benchmarks/run_benchmark.py --sweep THIS_FILE).
# Every key is checked before a run starts: an unknown key, agent or track stops it with the reason.
# 5 agents x 7 tracks x 2 plants x 4 delays x 3 seeds = 840 runs of 3 laps; the README projects its
# wall time on N cores (benchmarks/scaling.py measures the per-run cost).
name: delay-robustness
agents: [mpc, mpc_nocomp, mpcc, ppo, pure_pursuit]
tracks: [lakeside, technical, sweeper, oval, lake, Spielberg, BrandsHatch]
plants: [dynamic, kinematic]
delays: [0.0, 0.1, 0.2, 0.3]   # s, multiples of the 0.01 s physics step
seeds: 3                       # seeds 0, 1, 2 (the start offset)
laps: 3
