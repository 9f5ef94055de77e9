"""Race every agent on every task under actuation delay and write the scorecard.

    python benchmarks/run_benchmark.py            # the default suite (under 10 min on 2 cores)
    python benchmarks/run_benchmark.py --quick    # a smoke run (under a minute)
    python benchmarks/run_benchmark.py --agents mpc,ppo --tracks lakeside,my_track.csv --delays 0.1,0.2
    python benchmarks/run_benchmark.py --resume results/20250101-120000   # finish an interrupted suite

Writes results.json, results.csv, report.md and PNG plots to --out (default results/<timestamp>,
which must be new or empty; --overwrite replaces an earlier benchmark there), and runs.jsonl, one
line per finished run, as the suite goes. Ctrl-C or SIGTERM keeps the finished runs (exit 130 /
143); the exit code is 1 when a run failed (--allow-errors: 0), 2 for a bad option.
The logic lives in :mod:`benchmarks.suite`; this file only calls it.
"""

from __future__ import annotations

import sys

from benchmarks.suite.cli import main

if __name__ == "__main__":
    sys.exit(main())
