"""``python -m mpc_gym.udacity serve|connect``: the bridge's command line.

* ``serve --agent NAME``: an agent of the benchmark (:mod:`agents.registry`: ``mpc``,
  ``mpc_udacity``, ``ppo``, ``pure_pursuit``, ...) answers the Udacity simulator (or any client
  speaking its protocol) on ``--host`` (loopback by default) ``--port`` (4567). The agent is built
  for the task ``--plant``/``--delay``/``--control-dt`` (what it compensates and plans with);
  ``--sleep`` s of wall-clock time are waited before each reply (0.1 reproduces the lake-track
  controllers' emulated latency against the real simulator). Runs until Ctrl-C, or
  ``--max-connections``.
* ``connect --url URL``: this package plays the simulator towards the controller at ``URL`` on
  its own environment (``--track``, ``--laps``, ``--delay``, ``--control-dt``, ``--plant``), and
  scores the run as the benchmark does (:func:`benchmarks.suite.runner.run_one`): ``--out DIR``
  gets ``results.json`` (one run, the benchmark's fields, agent named ``--name``, plus the
  controller's wall-clock reply latency), ``results.csv``, ``report.md`` and the trace.
  ``--render`` draws the controller's green and yellow paths. Exit code 0 when the run ended
  normally, 1 when the controller failed it (the partial run is written), 2 for a bad option.

This is the one module of :mod:`mpc_gym` that imports ``agents`` and ``benchmarks`` (inside the
commands): a thin script over the library, like the benchmark's.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, NoReturn, Sequence

from .protocol import DEFAULT_PORT
from .server import DEFAULT_HOST

__all__ = ["build_parser", "main", "serve_command", "connect_command", "external_record"]

PROG = "python -m mpc_gym.udacity"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of both commands."""
    p = _Parser(prog=PROG, description="Drive the Udacity term-2 simulator with an agent of this package (serve), "
                                       "or score a controller written for it on this package's environment (connect).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    task = _Parser(add_help=False)
    task.add_argument("--plant", choices=("dynamic", "kinematic"), default="dynamic", help="plant (default dynamic)")
    task.add_argument("--delay", type=float, default=0.1, help="actuation delay, s (default 0.1)")
    task.add_argument("--control-dt", type=float, default=0.1,
                      help="control period: simulated time per telemetry, s (default 0.1)")

    s = sub.add_parser("serve", parents=[task], help="an agent answers the simulator")
    s.add_argument("--agent", default="mpc", help="agent name of the benchmark (default mpc)")
    s.add_argument("--host", default=DEFAULT_HOST, help=f"address to listen on (default {DEFAULT_HOST}: this machine only)")
    s.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}, the simulator's)")
    s.add_argument("--sleep", type=float, default=0.0,
                   help="wall-clock pause before each reply, s (0.1 emulates the classic controllers' latency)")
    s.add_argument("--ppo-policy", type=Path, default=None, help="policy folder for --agent ppo (default: the shipped one)")
    s.add_argument("--no-memory", action="store_true",
                   help="resample each observation from its own six waypoints only (no remembered waypoints)")
    s.add_argument("--known-track", default=None,
                   help="a track whose waypoints the simulator sends (e.g. lake): remembered before the first lap")
    s.add_argument("--idle-timeout", type=float, default=None, help="close a connection silent this long, s")
    s.add_argument("--max-connections", type=int, default=None, help="stop after this many connections")
    s.add_argument("--quiet", action="store_true", help="log warnings only")

    c = sub.add_parser("connect", parents=[task], help="score a controller written for the simulator")
    c.add_argument("--url", default=f"ws://127.0.0.1:{DEFAULT_PORT}", help="the controller's URL")
    c.add_argument("--track", default="lake", help="track (default lake, the simulator's lake track)")
    c.add_argument("--laps", type=int, default=3, help="laps (default 3)")
    c.add_argument("--seed", type=int, default=0, help="start offset seed (default 0: on the centre line)")
    c.add_argument("--name", default="external", help="the agent's name in the results (default external)")
    c.add_argument("--timeout", type=float, default=5.0, help="longest wait for one reply, s (default 5)")
    c.add_argument("--out", type=Path, default=None, help="output folder (default results/udacity-<timestamp>)")
    c.add_argument("--render", action="store_true", help="draw the run with the controller's paths")
    return p


# serve ------------------------------------------------------------------------------------------------
def serve_command(args: argparse.Namespace) -> int:
    """Build the agent, listen, serve until Ctrl-C (or ``--max-connections``)."""
    from agents.registry import make_agent

    from ..env import TrackFollowEnv
    from .controller import ControllerSession
    from .server import ControllerServer

    if args.ppo_policy is not None:
        os.environ["MPC_GYM_PPO_POLICY"] = str(args.ppo_policy)
    try:
        carrier = TrackFollowEnv(plant=args.plant, delay=args.delay, control_dt=args.control_dt)
        agent = make_agent(args.agent, carrier)  # built from carrier.task; the carrier is never stepped
        known = None
        if args.known_track is not None:
            from ..track_library import make_track
            from .waypoints import SimulatorWaypoints

            known = SimulatorWaypoints(make_track(args.known_track)).points
        session = ControllerSession(agent, carrier.task, memory=not args.no_memory, known_waypoints=known)
        server = ControllerServer(session, args.host, args.port, sleep=args.sleep, idle_timeout=args.idle_timeout,
                                  max_connections=args.max_connections)
    except (ValueError, FileNotFoundError) as exc:
        print(f"{PROG} serve: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{PROG} serve: error: cannot listen on {args.host}:{args.port} ({exc}); is another controller "
              "running? pick another --port", file=sys.stderr)
        return 2
    print(f"{args.agent} listening on {server.url} (delay {carrier.task.delay:g} s, control period "
          f"{carrier.task.control_dt:g} s, reply after {args.sleep:g} s); Ctrl-C stops", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    compute = session.compute_ms
    if compute:
        compute = sorted(compute)
        print(f"answered {len(compute)} telemetries, median {compute[len(compute) // 2]:.2f} ms each", flush=True)
    return 0


# connect ----------------------------------------------------------------------------------------------
def external_record(record: dict[str, Any], url: str, control_dt: float) -> dict[str, Any]:
    """A benchmark run record of an external controller, marked as such: ``external`` (its URL),
    ``control_dt`` (s) and ``reply_latency_ms`` ``{median, p99, max}`` (wall clock, from sending
    the telemetry to the reply: the controller's time, its sleep included, and the round trip)."""
    out = dict(record)
    out["external"] = url
    out["control_dt"] = control_dt
    out["reply_latency_ms"] = record.get("solve_ms")
    return out


def connect_command(args: argparse.Namespace) -> int:
    """Drive one run against the controller at ``--url``; write and summarise it."""
    from benchmarks.suite.core import write_outputs
    from benchmarks.suite.runner import run_one
    from benchmarks.suite.spec import RunSpec

    from ..vehicle import VehicleParams
    from .simulator import RemoteController, controller_url

    try:
        url = controller_url(args.url)
        spec = RunSpec(agent=args.name, track=args.track, plant=args.plant, delay=args.delay, seed=args.seed,
                       laps=args.laps)
        if args.timeout <= 0:
            raise ValueError(f"--timeout must be > 0 s, got {args.timeout}")
    except ValueError as exc:
        print(f"{PROG} connect: error: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("results") / f"udacity-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and any(out.iterdir()):
        print(f"{PROG} connect: error: output folder {out} is not empty; pass another --out", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)

    def factory(name: str, env: Any) -> RemoteController:
        return RemoteController.for_env(env, url, timeout=args.timeout)

    t0 = time.perf_counter()
    options = {"control_dt": args.control_dt, "render_mode": "human" if args.render else None}
    record = external_record(run_one(spec, out, make_agent=factory, env_options=options), url, args.control_dt)
    document = {
        "version": 1,
        "vehicle": VehicleParams().as_dict(),
        "environment": {**_machine(), "command": " ".join([PROG, *sys.argv[1:]]) if sys.argv else PROG,
                        "wall_time": time.perf_counter() - t0, "jobs": 1},
        "suite": {"name": "udacity connect", "url": url, "laps": args.laps, "seeds": 1, "control_dt": args.control_dt,
                  "runs": 1},
        "runs": [record], "highway_check": [], "media": [],
    }
    write_outputs(document, out, plots=False)
    print(_summary(record, out))
    return 1 if record.get("error") else 0


def _machine() -> dict[str, Any]:
    from benchmarks.suite.results import machine, versions

    return {"versions": versions(), **machine()}


def _summary(rec: dict[str, Any], out: Path) -> str:
    laps = ", ".join(f"{t:.2f}" for t in rec.get("lap_times") or []) or "none"
    lat = rec.get("reply_latency_ms") or {}
    fmt = (lambda v: "-" if v is None else f"{v:.2f}")
    text = (f"{rec['agent']} on {rec['track']}: {rec.get('laps_completed', 0)} lap(s) [{laps}] s, "
            f"mean |cte| {fmt(rec.get('mean_abs_cte'))} m, max |cte| {fmt(rec.get('max_abs_cte'))} m, "
            f"reply latency median {fmt(lat.get('median'))} ms, p99 {fmt(lat.get('p99'))} ms -> {out}/results.json")
    if rec.get("error"):
        text += f"\nerror: {rec['error']}"
    return text


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``serve`` or ``connect``; the exit code (see the module docstring)."""
    args = build_parser().parse_args(argv)
    quiet = getattr(args, "quiet", False)
    logging.basicConfig(level=logging.WARNING if quiet or args.command == "connect" else logging.INFO,
                        format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    if args.command == "serve":
        return serve_command(args)
    return connect_command(args)

