"""External check: our agents drive highway-env's own racetrack-v0 with a 100 ms actuation delay.

    python benchmarks/highway_check.py [--agents mpc,pure_pursuit] [--seconds 60] [--delay 0.1] [--seed 0]

Prints, per agent, the lane-centre error (highway-env's own lateral lane coordinate), the
progress and laps, and whether the car left the road. The default benchmark suite runs the same
check and puts it in its report. The logic lives in :mod:`benchmarks.suite.highway`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from benchmarks.suite.highway import highway_check
from benchmarks.suite.report import highway_paragraph, highway_table
from mpc_gym.task import CONTROL_DT, DEFAULT_DELAY


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", default="mpc,pure_pursuit", help="comma-separated agent names")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated time, s")
    p.add_argument("--delay", type=float, default=DEFAULT_DELAY,
                   help=f"actuation delay, s (a multiple of the {CONTROL_DT:g} s policy period)")
    p.add_argument("--seed", type=int, default=0, help="seed of highway-env's reset (start lane and position)")
    p.add_argument("--json", type=Path, default=None, help="also write the records to this file")
    args = p.parse_args(argv)
    records = []
    for name in (a.strip() for a in args.agents.split(",") if a.strip()):
        try:
            records.append(highway_check(name, seconds=args.seconds, seed=args.seed, delay=args.delay))
        except Exception as exc:  # noqa: BLE001 - report and carry on with the next agent
            records.append({"agent": name, "error": f"{type(exc).__name__}: {exc}"})
    print(highway_paragraph(records))
    print()
    print(highway_table(records))
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
