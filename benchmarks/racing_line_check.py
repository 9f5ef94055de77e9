"""Check the project's racing line against TUM's published race lines.

For every shipped TUM circuit, the lap-time ratio racing/centre of the project's reference
(``reference_lap_time(track, line="racing") / reference_lap_time(track)``, the quasi-steady-state
lap of the default car along :func:`mpc_gym.racing_line` and along the centre line) beside the
same ratio along TUM's race line for that circuit (a CSV of ``x_m, y_m`` in the folder given on
the command line: the race lines of the TUM racetrack-database, used for validation only; the
project computes its own line for any track and never needs them).

TUM's lines are loaded as optimiser output, interpolated through their points (``smoothing=0``):
the default smoothing of :meth:`mpc_gym.Track.from_csv` is for noisy surveys and would shave their
corners. The ratio with that smoothing is printed too (``tum smoothed``). The target is
``|ours - tum| <= 0.03`` on every circuit; the table also gives the solve time of each line (s).

Usage::

    python benchmarks/racing_line_check.py RACELINES_DIR [--tracks Austin Spielberg ...] [--json out.json]

Exit code 0 when every circuit meets the target, 1 otherwise, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from mpc_gym.raceline import racing_line
from mpc_gym.reference import reference_lap_time
from mpc_gym.track import Track
from mpc_gym.track.shipped import LAKE_TRACK, SHIPPED_TRACKS, shipped_track

__all__ = ["check_track", "main", "TOLERANCE"]

TOLERANCE = 0.03
"""Largest difference of the racing/centre lap-time ratios accepted."""


def check_track(name: str, folder: Path) -> dict[str, Any]:
    """Ratios racing/centre (ours, TUM's interpolated, TUM's smoothed), their difference and the
    solve time (s) for the shipped circuit ``name`` and TUM's race line ``folder/<name>.csv``."""
    path = folder / f"{name}.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no race line for {name!r} in {folder} (expected {path.name})")
    track = shipped_track(name)
    centre = reference_lap_time(track)
    t0 = time.perf_counter()
    line = racing_line(track)
    solve = time.perf_counter() - t0
    ours = reference_lap_time(line) / centre
    tum = reference_lap_time(Track.from_csv(path, smoothing=0.0, min_radius=0.0)) / centre
    tum_smoothed = reference_lap_time(Track.from_csv(path, min_radius=0.0)) / centre
    return {"track": name, "length": track.length, "centre_lap": centre, "racing_lap": ours * centre,
            "ours": ours, "tum": tum, "tum_smoothed": tum_smoothed, "difference": ours - tum,
            "ok": abs(ours - tum) <= TOLERANCE, "solve_s": solve}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="folder of TUM race lines, <circuit>.csv (x_m, y_m)")
    parser.add_argument("--tracks", nargs="+", default=[t for t in SHIPPED_TRACKS if t != LAKE_TRACK],
                        help="shipped TUM circuits to check (default: all 20)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        parser.error(f"{args.folder} is not a folder")
    known = {t.lower(): t for t in SHIPPED_TRACKS if t != LAKE_TRACK}
    bad = [t for t in args.tracks if t.lower() not in known]
    if bad:
        parser.error(f"not a shipped TUM circuit: {', '.join(bad)}; choose from {', '.join(known.values())}")
    rows = []
    print("| circuit | length (m) | centre lap (s) | racing lap (s) | ours racing/centre | TUM's | "
          "difference | TUM's smoothed | solve (s) |")
    print("| :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name in args.tracks:
        r = check_track(known[name.lower()], args.folder)
        rows.append(r)
        print(f"| {r['track']} | {r['length']:.0f} | {r['centre_lap']:.2f} | {r['racing_lap']:.2f} | {r['ours']:.3f} | "
              f"{r['tum']:.3f} | {r['difference']:+.3f}{'' if r['ok'] else ' (miss)'} | {r['tum_smoothed']:.3f} | "
              f"{r['solve_s']:.2f} |", flush=True)
    met = sum(r["ok"] for r in rows)
    worst = max(rows, key=lambda r: abs(r["difference"]))
    print(f"\n{met}/{len(rows)} circuits within {TOLERANCE} of TUM's ratio; worst {worst['track']} "
          f"({worst['difference']:+.3f}); slowest solve {max(r['solve_s'] for r in rows):.2f} s")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0 if met == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
