"""Solve-time benchmark of the MPC solver variants against the IPOPT reference.

    python benchmarks/mpc_speed.py             # N = 10 and N = 25, all variants
    python benchmarks/mpc_speed.py --N 10 --steps 600
    python benchmarks/mpc_speed.py --agent mpcc --N 10   # the contouring MPC, against IPOPT in the same run

The problems are the ones the agent solves while driving: the default configuration drives the
dynamic plant around the lakeside track with the compiled solver, and every ``--record``-th
parameter vector and warm start is kept. Each variant then re-solves exactly those problems;
wall time is measured from Python around the solver call (and the thread's CPU time, which leaves
out preemption by other processes: on a busy machine the wall time's p99 is mostly that), and the
first control is compared
with a tight-tolerance IPOPT solution (tol 1e-10) of the same problem. The contouring MPC
(``--agent mpcc``) runs real-time iterations (at most ``MPCCConfig.max_iter`` SQP steps from the
shifted previous plan, the last iterate used), so its first control is not IPOPT's converged one:
the deviation column measures what stopping early costs.
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np

import mpc_gym  # noqa: F401
from agents.mpc import MPCAgent, MPCConfig
from agents.mpc_solvers import IpoptSolver, SQPSolver


def _agent(name: str, env: gym.Env, N: int) -> MPCAgent:
    """The default ``mpc`` or ``mpcc`` agent at horizon ``N`` for ``env``."""
    if name == "mpcc":
        from agents.mpcc import MPCCAgent, MPCCConfig

        return MPCCAgent.for_env(env, MPCCConfig(N=N))
    return MPCAgent.for_env(env, MPCConfig.default(N=N))


def record_problems(N: int, steps: int, track: str = "lakeside",
                    agent_name: str = "mpc") -> tuple[MPCAgent, list[tuple[np.ndarray, np.ndarray]]]:
    """Drive ``steps`` control steps with the default agent ``agent_name`` ("mpc" or "mpcc") at
    horizon ``N``; returns the agent and the (parameters, warm start) pairs it solved."""
    env = gym.make("mpc_gym/TrackFollow-v0", track=track, plant="dynamic", delay=0.1, laps=3)
    agent = _agent(agent_name, env, N)
    obs, _ = env.reset(seed=0)
    problems = []
    for _ in range(steps):
        u_init = agent._warm_start()
        action, _ = agent.predict(obs)
        problems.append((agent._p.copy(), u_init))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
            agent.reset()
    env.close()
    return agent, problems


def time_solver(solver, problems, repeats: int = 1) -> tuple[np.ndarray, list, np.ndarray]:
    """Wall times (s), results and CPU times of this thread (s) of ``solver`` on ``problems``.

    The CPU time leaves out the time the thread was not running (preempted by other processes),
    which dominates the wall time's tail on a busy machine; the wall time is what a controller
    sees."""
    times, results, cpu = [], [], []
    for p, u0 in problems:
        for _ in range(repeats):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            r = solver.solve(p, u0)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        results.append(r)
    return np.asarray(times), results, np.asarray(cpu)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--N", type=int, nargs="*", default=[10, 25])
    ap.add_argument("--steps", type=int, default=1200, help="control steps driven to record problems")
    ap.add_argument("--ipopt-problems", type=int, default=300, help="problems solved by IPOPT (slow)")
    ap.add_argument("--agent", choices=("mpc", "mpcc"), default="mpc",
                    help="whose problems: the MPC's (all solver variants) or the contouring MPC's (its default "
                         "compiled solver and the uncompiled one)")
    args = ap.parse_args(argv)
    print("| N | solver | median ms | p99 ms | max ms | cpu median ms | cpu p99 ms | mean iters | max |u0 - u0_ipopt| "
          "| speed-up vs IPOPT (median) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for N in args.N:
        agent, problems = record_problems(N, args.steps, agent_name=args.agent)
        problem = agent.problem
        cfg = agent.config
        ipopt = IpoptSolver(problem, tol=1e-10)
        sub = problems[:: max(1, len(problems) // args.ipopt_problems)]
        t_ip, r_ip, c_ip = time_solver(ipopt, sub)
        ref_u0 = [r.u[0] for r in r_ip]
        med_ip = float(np.median(t_ip))
        rows = [("ipopt (tol 1e-10)", t_ip, r_ip, c_ip)]
        variants = [("sqp_c/daqp (default)", "daqp", True), ("sqp_c/qrqp", "qrqp", True),
                    ("sqp/daqp (uncompiled)", "daqp", False)]
        if args.agent == "mpcc":  # one more compiled variant would be one more build of a larger problem
            variants = [(f"mpcc {name}", qp, compiled) for name, qp, compiled in (variants[0], variants[2])]
        for name, qp, compiled in variants:
            solver = SQPSolver(problem, qp, cfg.max_iter, cfg.tol, compiled=compiled)
            t, _, cpu = time_solver(solver, problems)
            _, r_sub, _ = time_solver(solver, sub)
            rows.append((name, t, r_sub, cpu))
        for name, t, results, cpu in rows:
            dev = max(float(np.max(np.abs(r.u[0] - u))) for r, u in zip(results, ref_u0))
            iters = np.mean([r.iterations for r in results])
            med = float(np.median(t))
            print(f"| {N} | {name} | {med * 1e3:.4f} | {np.percentile(t, 99) * 1e3:.4f} | {np.max(t) * 1e3:.4f} | "
                  f"{np.median(cpu) * 1e3:.4f} | {np.percentile(cpu, 99) * 1e3:.4f} | "
                  f"{iters:.1f} | {dev:.2e} | {med_ip / med:.1f}x |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
