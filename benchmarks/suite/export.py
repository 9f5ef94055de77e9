"""Copy a benchmark run's report and a few plots into docs/, and its figures into the README.

    python -m benchmarks.suite.export results/<timestamp>            # docs/ and README.md
    python -m benchmarks.suite.export results/<timestamp> docs/ --no-readme

Writes ``docs/benchmark_report.md`` (the run's report.md with only the chosen plots, their
links pointing at ``benchmark_<name>.png`` beside it) and those PNGs. results/ is not in git;
docs/ is, so keep the selection small. The README's ``benchmark-answer`` and ``benchmark-table``
regions (between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``) get the report's first
paragraph with where it came from, and the per-agent table (:func:`readme_table`), so the README
shows exactly what the run's results.json says.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

__all__ = ["export_docs", "DOC_PLOTS", "update_readme", "replace_region"]

DOC_PLOTS = ("lap_vs_cte.png", "overview.png", "paths_lakeside.png", "cte_speed_lakeside.png", "delay_sweep.png")
"""Plots copied by default."""


def export_docs(results_dir: str | Path, docs_dir: str | Path, plots: tuple[str, ...] = DOC_PLOTS) -> list[Path]:
    """Copy ``report.md`` and ``plots`` of ``results_dir`` into ``docs_dir``; return the files written."""
    src, dst = Path(results_dir), Path(docs_dir)
    report = (src / "report.md").read_text()
    dst.mkdir(parents=True, exist_ok=True)
    written = []
    keep = [p for p in plots if (src / p).is_file()]
    for p in keep:
        target = dst / f"benchmark_{p}"
        shutil.copyfile(src / p, target)
        written.append(target)
    # Keep the exported images (relinked), drop the lines of the others (plots, the GIF).
    lines = []
    for line in report.splitlines():
        m = re.fullmatch(r"!\[([^\]]*)\]\(([^)]+)\)", line.strip())
        if m is None:
            lines.append(line)
        elif m.group(2) in keep:
            lines.append(f"![{m.group(1)}](benchmark_{m.group(2)})")
    report = re.sub(r"\nOne lap of [^\n]*:\n+", "\n", "\n".join(lines) + "\n")
    report = re.sub(r"\n{3,}", "\n\n", report)
    target = dst / "benchmark_report.md"
    target.write_text(report)
    written.append(target)
    return written


def replace_region(text: str, name: str, body: str) -> str:
    """``text`` with what lies between ``<!-- name:start -->`` and ``<!-- name:end -->`` replaced by
    ``body``; a ``ValueError`` when the markers are missing."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"no {start} ... {end} region to fill")
    return text[: i + len(start)] + "\n" + body.strip("\n") + "\n" + text[j:]


def _loads(values) -> str:
    return "/".join(f"{x:.1f}" for x in values) if values else "?"


def _source(document: dict) -> str:
    """Where the figures come from: command, suite, size, machine, commit (of the resumed part only
    when the suite was resumed: results.json holds nothing of the earlier process)."""
    env = document.get("environment", {})
    suite = document.get("suite", {})
    v = env.get("versions", {})
    text = (f"From `python benchmarks/run_benchmark.py` (suite {suite.get('name', '?')}: "
            f"{len(document.get('runs', []))} runs, {env.get('jobs', '?')} processes on {env.get('cores', '?')} cores")
    if env.get("resumed"):
        return text + (f"; {env['resumed']} tasks ran in an earlier process, the rest, resumed, in "
                       f"{env.get('wall_time', 0):.0f} s at commit {v.get('mpc-gym commit', '?')}, load average "
                       f"{_loads(env.get('load_average_at_start'))} at its start).")
    return text + (f", {env.get('wall_time', 0):.0f} s, load average {_loads(env.get('load_average_at_start'))} at "
                   f"the start, at commit {v.get('mpc-gym commit', '?')}).")


def solver_figures(document: dict) -> str:
    """The agents' time per decision in a run (the MPC's solves), with the solver variant and the load."""
    import statistics

    env = document.get("environment", {})
    load = env.get("load_average_at_start"), env.get("load_average")
    rows = []
    for agent, variants in ((document.get("solvers") or {}).get("variants") or {}).items():
        rs = [r for r in document.get("runs", []) if r["agent"] == agent and r.get("solve_ms") and not r.get("error")]
        med = [r["solve_ms"]["median"] for r in rs if r["solve_ms"].get("median") is not None]
        p99 = [r["solve_ms"]["p99"] for r in rs if r["solve_ms"].get("p99") is not None]
        if med:
            rows.append(f"`{agent}` {statistics.median(med):.2f} ms median, {statistics.median(p99):.2f} ms p99 "
                        f"({', '.join(variants)})")
    if not rows:
        return ""
    fmt = _loads
    resumed = (f" (of the resumed part: {env['resumed']} tasks ran in an earlier process, under its own load)"
               if env.get("resumed") else "")
    return ("Time per decision in the benchmark run above (the MPC's solve, the policy's forward pass; medians "
            f"over its runs of each run's median and p99, wall time around the call): {'; '.join(rows)}. Measured with {env.get('jobs', '?')} benchmark "
            f"processes on {env.get('cores', '?')} cores beside other work (load average {fmt(load[0])} at the start, "
            f"{fmt(load[1])} at the end{resumed}), so the p99 includes waiting for a core; `python benchmarks/mpc_speed.py` "
            "times every variant (`sqp_c`, `sqp`, `ipopt`) on the same recorded problems.")


def update_readme(results_dir: str | Path, readme: str | Path) -> Path:
    """Fill the README's ``benchmark-answer`` and ``benchmark-table`` regions from a run's results.json."""
    from agents.registry import DESCRIPTIONS

    from .report import headline_paragraph, readme_table
    from .results import load_results

    document = load_results(results_dir)
    path = Path(readme)
    text = path.read_text()
    answer = headline_paragraph(document) + "\n\n" + _source(document)
    main = [r for r in document.get("runs", []) if r.get("kind", "main") == "main"]
    first = (f"{main[0]['plant']} plant, {1000 * float(main[0]['delay']):.0f} ms" if main else "")
    table = (f"Per agent ({first}): tracks finished (every lap, on the track); best lap over the reference lap "
             "and mean and worst |cte| over the tracks **it finished**; then its best lap and mean |cte| against "
             "the MPC's over the tracks **both finished**.\n\n"
             + readme_table(document, DESCRIPTIONS))
    text = replace_region(replace_region(text, "benchmark-answer", answer), "benchmark-table", table)
    if "<!-- solver-figures:start -->" in text:
        text = replace_region(text, "solver-figures", solver_figures(document))
    path.write_text(text)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, help="a run folder with report.md and results.json")
    p.add_argument("docs", type=Path, nargs="?", default=Path("docs"), help="destination (default docs/)")
    p.add_argument("--readme", type=Path, default=None,
                   help="the README to fill (default: README.md beside the docs folder)")
    p.add_argument("--no-readme", action="store_true", help="leave the README alone")
    args = p.parse_args(argv)
    for f in export_docs(args.results, args.docs):
        print(f)
    if not args.no_readme:
        print(update_readme(args.results, args.readme or args.docs.resolve().parent / "README.md"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
