"""The benchmark's Ray backend on a real local Ray (2 CPUs, started once for the module).

Same records as the local backend apart from timing, files back in the output folder, the run
log written as runs finish (``--resume`` across backends), a killed worker retried once by Ray
and then recorded against its run.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from benchmarks.suite import cli  # noqa: E402
from benchmarks.suite.backends import RayBackend  # noqa: E402
from benchmarks.suite.core import run_suite  # noqa: E402
from benchmarks.suite.results import RUN_LOG, SUITE_FILE  # noqa: E402
from benchmarks.suite.runner import WORKER_DIED, Task, run_tasks  # noqa: E402
from benchmarks.suite.spec import Suite  # noqa: E402

TIMING = ("wall_time", "solve_ms")
"""Record fields that measure time: they differ between any two runs of the same spec."""
SOLVER_TIMING = ("median_ms", "p99_ms", "max_ms")
"""The solve times inside a record's ``solver`` summary."""


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray with 2 CPUs for the module, shut down after (no process left behind)."""
    if ray.is_initialized():
        ray.shutdown()
    # This module is not importable on Ray's workers (tests/ is not a package): ship its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1",
             object_store_memory=150 * 2**20)
    yield ray
    ray.shutdown()
    ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _untimed(runs: list[dict]) -> list[dict]:
    """The records without what measures the machine rather than the run."""
    out = []
    for r in runs:
        rec = {k: v for k, v in r.items() if k not in TIMING}
        if isinstance(rec.get("solver"), dict):
            rec["solver"] = {k: v for k, v in rec["solver"].items() if k not in SOLVER_TIMING}
        out.append(rec)
    return out


def test_ray_and_local_give_the_same_records(tmp_path):
    """A subset of the quick suite (the MPC, PPO and pure pursuit, one lap of circle) on both backends:
    every field but the timing ones equal; every trace the records name is in the output folder."""
    suite = Suite(agents=("mpc", "ppo", "pure_pursuit"), tracks=("circle",), laps=1, name="quick subset")
    local = run_suite(suite, tmp_path / "local", jobs=1, progress=False, plots=False)
    remote = run_suite(suite, tmp_path / "ray", progress=False, plots=False, backend=RayBackend())
    assert [r["error"] for r in remote["runs"]] == [None, None, None]
    assert _untimed(remote["runs"]) == _untimed(local["runs"])
    assert remote["environment"]["backend"].startswith("ray")
    for r in remote["runs"]:
        assert (tmp_path / "ray" / r["trace_file"]).is_file()
    assert len((tmp_path / "ray" / RUN_LOG).read_text().splitlines()) == 3


def test_resume_on_ray_a_suite_started_locally(tmp_path):
    """`--resume OUT --backend ray` runs only what the local run log lacks; the records match a
    local run of the whole suite."""
    whole, part = tmp_path / "whole", tmp_path / "part"
    args = ["--quick", "--agents", "pure_pursuit", "--seeds", "2", "--no-progress", "--jobs", "1"]
    assert cli.main([*args, "--out", str(whole)]) == 0
    part.mkdir()
    shutil.copy(whole / SUITE_FILE, part / SUITE_FILE)
    first = (whole / RUN_LOG).read_text().splitlines()[0]
    (part / RUN_LOG).write_text(first + "\n")  # as if stopped after one run
    assert cli.main(["--resume", str(part), "--backend", "ray", "--no-progress"]) == 0
    done = json.loads((part / "results.json").read_text())
    assert done["environment"]["resumed"] == 1
    expected = json.loads((whole / "results.json").read_text())["runs"]
    assert _untimed(done["runs"]) == _untimed(expected)


def _die(marker_dir: str, times: int, task: Task, out: str | None) -> dict:
    """A task function: note the attempt in ``marker_dir/<agent>``, kill this worker process on the
    first ``times`` attempts (never for the agent "calm"), then answer."""
    marker = Path(marker_dir) / task.agent
    with marker.open("a") as fh:
        fh.write(f"{os.getpid()}\n")
    if task.agent != "calm" and len(marker.read_text().splitlines()) <= times:
        os._exit(3)
    return {"kind": task.kind, "record": {"agent": task.agent, "error": None}}


def test_a_killed_worker_is_retried_once(tmp_path):
    """os._exit on the first attempt: Ray re-runs the task on a new worker and its answer is kept."""
    items = [Task("check", agent="once"), Task("check", agent="calm")]
    results = run_tasks(items, jobs=2, progress=False, fn=functools.partial(_die, str(tmp_path), 1),
                        backend=RayBackend())
    assert [r["record"]["error"] for r in results] == [None, None]
    assert len((tmp_path / "calm").read_text().split()) == 1
    pids = (tmp_path / "once").read_text().split()
    assert len(pids) == 2 and pids[0] != pids[1]  # two attempts, in two worker processes


def test_a_worker_that_dies_twice_is_recorded_against_its_run(tmp_path):
    """Dead on both attempts (one retry): that task's record says so, the other finishes."""
    items = [Task("check", agent="doomed"), Task("check", agent="calm")]
    finished = []
    results = run_tasks(items, jobs=2, progress=False, fn=functools.partial(_die, str(tmp_path), 2),
                        backend=RayBackend(), on_result=lambda t, r: finished.append(t.agent))
    assert (results[0]["record"]["error"] or "").startswith(WORKER_DIED), results
    assert results[1]["record"]["error"] is None, results
    attempts = (tmp_path / "doomed").read_text().split()
    assert len(attempts) == 2, attempts
    assert sorted(finished) == ["calm", "doomed"]


def _fake_train(argv: list[str], folder: str) -> dict:
    """Stands in for a PPO run in the fan-out test: writes a run folder whose score is the seed."""
    seed = int(argv[argv.index("--seed") + 1])
    Path(folder, "model.zip").write_bytes(bytes([seed]) * 16)
    summary = {"best_score": float(seed), "timesteps": 100, "wall_time_s": 0.1, "steps_per_s": 1000.0,
               "best_timesteps": 50}
    Path(folder, "summary.yaml").write_text(json.dumps(summary))
    return summary


def test_seeds_train_as_ray_tasks_each_in_its_folder(tmp_path):
    """Two seeds on Ray: each run folder comes back to ROOT/seed<N>, the table has both rows."""
    from agents.train_seeds import seed_table, train_seeds

    rows = train_seeds(["--task", "smoke"], [3, 5], tmp_path, backend="ray", train=_fake_train)
    assert [r["error"] for r in rows] == [None, None]
    for seed in (3, 5):
        assert (tmp_path / f"seed{seed}" / "model.zip").read_bytes() == bytes([seed]) * 16
    assert "over 2 of 2 seeds: 4.000 ± 1.414" in seed_table(rows)
