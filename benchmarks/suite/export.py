"""Copy a benchmark run's report and a few plots into the repository's docs/ folder.

    python -m benchmarks.suite.export results/<timestamp> docs/

Writes ``docs/benchmark_report.md`` (the run's report.md with only the chosen plots, their
links pointing at ``benchmark_<name>.png`` beside it) and those PNGs. results/ is not in git;
docs/ is, so keep the selection small.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

__all__ = ["export_docs", "DOC_PLOTS"]

DOC_PLOTS = ("overview.png", "paths_lakeside.png", "cte_speed_lakeside.png", "delay_sweep.png")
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, help="a run folder with report.md")
    p.add_argument("docs", type=Path, nargs="?", default=Path("docs"), help="destination (default docs/)")
    args = p.parse_args(argv)
    for f in export_docs(args.results, args.docs):
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
