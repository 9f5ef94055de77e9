"""Sweep files (``--sweep FILE``), the plants grid, the backend options and the seed fan-out's
checks: everything of issue 15 that needs no Ray."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents.train_seeds import parse_seeds, seed_argv, seed_table, train_seeds
from benchmarks.suite import cli
from benchmarks.suite.spec import SuiteError, default_suite
from benchmarks.suite.sweeps import load_sweep

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "benchmarks" / "sweeps" / "delay_robustness.yaml"


def _sweep(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(text)
    return path


def test_the_example_sweep_is_the_grid_it_names():
    suite = load_sweep(EXAMPLE)
    runs = suite.runs()
    assert len(runs) == 5 * 7 * 2 * 4 * 3  # agents x tracks x plants x delays x seeds
    assert {r.plant for r in runs} == {"dynamic", "kinematic"}
    assert {r.delay for r in runs} == {0.0, 0.1, 0.2, 0.3} and {r.seed for r in runs} == {0, 1, 2}
    assert {r.laps for r in runs} == {3} and {r.kind for r in runs} == {"main"}
    assert suite.name == "sweep: delay-robustness"
    assert not (suite.sweep or suite.highway_check or suite.gif)


def test_single_values_and_defaults(tmp_path):
    suite = load_sweep(_sweep(tmp_path, "agents: pure_pursuit\ntracks: circle\n"))
    d = default_suite()
    assert [(r.agent, r.track, r.plant, r.delay, r.seed, r.laps) for r in suite.runs()] == \
        [("pure_pursuit", "circle", d.plant, delay, 0, d.laps) for delay in d.delays]
    assert suite.name == "sweep: study"


@pytest.mark.parametrize("text, says", [
    ("agents: [mpc]\ntracks: [circle]\nlap: 2\n", "unknown key(s) lap"),
    ("agents: [mpc, nope]\ntracks: [circle]\n", "unknown agent(s) nope"),
    ("agents: [mpc]\ntracks: [circle, nowhere]\n", "'nowhere'"),
    ("agents: [mpc]\n", "tracks is required"),
    ("agents: [mpc]\ntracks: [circle]\nseeds: 0\n", "seeds must be a whole number >= 1"),
    ("agents: [mpc]\ntracks: [circle]\nlaps: true\n", "laps must be a whole number"),
    ("agents: [mpc]\ntracks: [circle]\ndelays: [0.1, fast]\n", "delays must be a number or a list"),
    ("agents: [mpc]\ntracks: [circle]\ndelays: [0.105]\n", "0.105"),
    ("agents: [mpc]\ntracks: [circle]\nplants: [dynamic, rocket]\n", "'rocket'"),
    ("agents: [mpc]\ntracks: [circle]\nplants: [dynamic, dynamic]\n", "duplicate plant"),
    ("- mpc\n", "a sweep file is a mapping"),
    ("agents: [mpc\n", "not valid YAML"),
])
def test_a_bad_sweep_file_names_the_problem(tmp_path, text, says):
    path = _sweep(tmp_path, text)
    with pytest.raises(SuiteError) as err:
        load_sweep(path)
    assert says in str(err.value) and str(path) in str(err.value)


def test_scenarios_go_into_the_grid_and_unknown_ones_are_refused(tmp_path):
    path = _sweep(tmp_path, "agents: [mpc]\ntracks: [circle]\nscenarios: [nominal, wet]\n")
    suite = load_sweep(path)
    assert suite.scenarios == ("nominal", "wet")
    assert sorted({r.scenario for r in suite.runs()}) == ["nominal", "wet"]
    with pytest.raises(SuiteError, match="unknown scenario"):
        load_sweep(_sweep(tmp_path, "agents: [mpc]\ntracks: [circle]\nscenarios: [rain]\n"))


def test_loading_a_sweep_runs_no_code(tmp_path):
    marker = tmp_path / "ran"
    path = _sweep(tmp_path, f"agents: !!python/object/apply:os.system ['touch {marker}']\ntracks: [circle]\n")
    with pytest.raises(SuiteError):
        load_sweep(path)
    assert not marker.exists()


def test_cli_sweep_runs_the_grid(tmp_path, capsys):
    path = _sweep(tmp_path, "agents: pure_pursuit\ntracks: circle\nplants: [dynamic, kinematic]\nlaps: 1\ndelays: 0.1\n")
    out = tmp_path / "out"
    assert cli.main(["--sweep", str(path), "--out", str(out), "--no-progress", "--jobs", "1"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [(r["plant"], r["error"]) for r in doc["runs"]] == [("dynamic", None), ("kinematic", None)]
    assert doc["suite"]["name"] == "sweep: study" and doc["environment"]["backend"] == "local, 1 process"
    assert "## Kinematic plant" in (out / "report.md").read_text()
    assert cli.main(["--sweep", str(path), "--laps", "2", "--out", str(tmp_path / "o2")]) == 2
    assert "defines the suite; leave out --laps" in capsys.readouterr().err


@pytest.mark.parametrize("extra, says", [
    (["--ray-address", "auto"], "--ray-address needs --backend ray"),
    (["--backend", "ray", "--ray-address", "auto", "--jobs", "1"], "leave out --jobs"),
])
def test_backend_options_checked_before_any_run(tmp_path, capsys, extra, says):
    if "--jobs" in extra:
        pytest.importorskip("ray")
    assert cli.main(["--quick", "--out", str(tmp_path / "o"), *extra]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_without_ray_the_backend_says_how_to_install_it(tmp_path):
    """`--backend ray` where Ray cannot be imported: exit 2 and the install command, nothing run."""
    code = ("import sys; sys.modules['ray'] = None\n"  # import ray now raises ImportError
            "from benchmarks.suite.cli import main\n"
            f"sys.exit(main(['--quick', '--backend', 'ray', '--out', {str(tmp_path / 'o')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert 'pip install -e ".[cluster]"' in proc.stderr
    assert not (tmp_path / "o").exists()


def test_seed_options():
    assert parse_seeds("0, 1,2") == (0, 1, 2)
    for bad in ("0,0", "a", "-1", ""):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    argv = ["--task", "smoke", "--seeds", "0,1", "--backend=ray", "--ray-address", "auto", "--out", "r",
            "--set", "ppo.n_epochs=2"]
    assert seed_argv(argv, 4) == ["--task", "smoke", "--set", "ppo.n_epochs=2", "--seed", "4"]


def test_seeds_refused_with_seed_or_resume():
    from agents.train_ppo import main

    with pytest.raises(ValueError, match="exclude each other"):
        main(["--seeds", "0,1", "--seed", "3"])
    with pytest.raises(ValueError, match="go with --seeds"):
        main(["--backend", "ray"])


def _fake_train(argv: list[str], folder: str) -> dict:
    """Stands in for a PPO run: a run folder whose score is the seed (seed 13 fails)."""
    seed = int(argv[argv.index("--seed") + 1])
    if seed == 13:
        raise RuntimeError("diverged")
    Path(folder).mkdir(parents=True, exist_ok=True)
    Path(folder, "summary.yaml").write_text(json.dumps({"best_score": float(seed)}))
    return {"best_score": float(seed), "timesteps": 64}


def test_seeds_train_in_local_processes_and_failures_are_rows(tmp_path):
    rows = train_seeds(["--task", "smoke"], [1, 13, 3], tmp_path, backend="local", jobs=2, train=_fake_train)
    assert [r["seed"] for r in rows] == [1, 13, 3]
    assert rows[1]["error"] == "RuntimeError: diverged" and rows[0]["error"] is None is rows[2]["error"]
    assert (tmp_path / "seed3" / "summary.yaml").is_file()
    table = seed_table(rows)
    assert "**failed**: `RuntimeError: diverged`" in table and "over 2 of 3 seeds: 2.000 ± 1.414" in table
    with pytest.raises(ValueError, match="already hold a run"):
        train_seeds(["--task", "smoke"], [3], tmp_path, train=_fake_train)
