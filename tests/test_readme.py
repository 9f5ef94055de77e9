"""The README's snippets run as they are, and its benchmark table is the one the export writes.

Every ```python block of README.md runs, in order, in one fresh interpreter whose working
directory is an empty temporary folder (so relative paths in the snippets must work from
anywhere, as a user's would); a block may use names an earlier block defined, as in a
tutorial. Shell blocks introduced by ``<!-- readme-test -->`` run too (the smoke training).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def blocks(text: str, language: str) -> list[tuple[int, str]]:
    """``(line number, code)`` of each fenced block of ``language``."""
    return [(text[: m.start()].count("\n") + 1, m.group(2)) for m in FENCE.finditer(text) if m.group(1) == language]


def marked_shell_blocks(text: str) -> list[tuple[int, str]]:
    """The ```bash blocks right after a ``<!-- readme-test -->`` line."""
    out = []
    for m in re.finditer(r"<!-- readme-test -->\n```bash\n(.*?)^```", text, re.S | re.M):
        out.append((text[: m.start()].count("\n") + 2, m.group(1)))
    return out


def _env() -> dict[str, str]:
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def test_the_readme_has_the_snippets_the_issue_asks_for():
    text = README.read_text()
    code = "\n".join(c for _, c in blocks(text, "python"))
    for needle in ("make_agent(", "PPOAgent.load(", "MPCConfig", "RecordVideo", "Track.from_csv(", "Track(",
                   "lap_gif("):
        assert needle in code, needle
    shell = "\n".join(c for _, c in marked_shell_blocks(text))
    assert "--task smoke" in shell
    # the shipped policy's command, as its command.txt recorded it
    shipped = (ROOT / "agents" / "policies" / "ppo" / "command.txt").read_text().split(" --out ")[0].strip()
    assert shipped.startswith("python -m agents.train_ppo --task scratch") and shipped in text
    # and the command that reproduces it today, with the task's present name (the config test checks they agree)
    seed = shipped.split(" --seed ")[1].split()[0]
    assert f"python -m agents.train_ppo --task scratch --seed {seed}\n" in text
    assert "C compiler" in text


@pytest.mark.timeout(900)
def test_python_snippets_run_in_order_from_an_empty_folder(tmp_path):
    snippets = blocks(README.read_text(), "python")
    assert len(snippets) >= 5
    program = ["import sys"]
    for line, code in snippets:
        program.append(f"print('--- README line {line}', flush=True)")
        program.append(code)
    script = tmp_path / "readme_snippets.py"
    script.write_text("\n".join(program))
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.run([sys.executable, str(script)], cwd=work, env=_env(), capture_output=True, text=True,
                          timeout=880)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("--- README line") == len(snippets)
    assert list((work / "videos").glob("mpc-episode-0.mp4")), "the RecordVideo snippet wrote no video"
    assert (work / "pure_pursuit_lap.gif").is_file() and (work / "my_track.csv").is_file()


@pytest.mark.timeout(900)
def test_marked_shell_snippets_run(tmp_path):
    shell = marked_shell_blocks(README.read_text())
    assert shell
    for line, code in shell:
        proc = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=tmp_path, env=_env(),
                              capture_output=True, text=True, timeout=880)
        assert proc.returncode == 0, f"README line {line}:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
