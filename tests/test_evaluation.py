"""The one evaluation loop (agents/evaluation.py): bookkeeping, record schema, batched = single env."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import mpc_gym  # noqa: F401  (registers the environment)
from agents.evaluation import (
    RECORD_FIELDS,
    EpisodeBook,
    drive,
    evaluate_batched,
    run_batch,
    run_episode,
)
from mpc_gym.task import CONTROL_DT
from mpc_gym.vector import BatchedTrackSim

RECORD_TYPES = {
    "track": (str,), "laps_completed": (int,), "lap_times": (list,), "best_lap_time": (float, type(None)),
    "mean_speed": (float,), "mean_abs_cte": (float,), "rms_cte": (float,), "max_abs_cte": (float,),
    "off_track": (bool,), "stalled": (bool,), "completion": (float,), "distance": (float,),
    "sim_time": (float,), "steps": (int,), "wall_time": (float,), "solve_ms": (dict, type(None)),
    "failures": (int,), "solver": (dict, type(None)), "track_limit_time": (float, type(None)),
    "min_edge_margin": (float, type(None)),
}


class _Proportional:
    """A tiny deterministic driver: steer at the waypoint 10 m ahead, hold 12 m/s (batched or one car)."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        pose = np.asarray(obs["pose"], dtype=float).reshape(-1, 3)
        target = np.asarray(obs["waypoints"], dtype=float).reshape(pose.shape[0], -1, 2)[:, 2]
        bearing = np.arctan2(target[:, 1] - pose[:, 1], target[:, 0] - pose[:, 0]) - pose[:, 2]
        bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
        speed = np.asarray(obs["speed"], dtype=float).reshape(-1)
        action = np.stack([np.clip(2.0 * bearing, -1, 1), np.clip(0.3 * (12.0 - speed), -1, 1)], axis=1)
        return action.astype(np.float32)  # float32 like a policy's actions, batched or not

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.act(obs)[0], state


def _check_schema(record: dict) -> None:
    assert tuple(record) == RECORD_FIELDS
    for key, types in RECORD_TYPES.items():
        assert isinstance(record[key], types) and not (types == (int,) and isinstance(record[key], bool)), key
    assert json.loads(json.dumps(record)) == record  # plain JSON values


def test_batched_evaluation_matches_the_single_env():
    """Same agent, same physics: the batched sim's laps, lap times and |cte| are the single env's."""
    tracks = ["circle", "oval"]
    driver = _Proportional()
    batched = evaluate_batched(driver.act, lambda: None, tracks, laps=1)
    for track, b in zip(tracks, batched):
        env = gym.make("mpc_gym/TrackFollow-v0", track=track, laps=1)
        single, trace = run_episode(driver, env, seed=0)
        env.close()
        assert b["track"] == track and single["track"] == track
        assert single["laps_completed"] == b["laps_completed"] == 1 and not b["off_track"]
        np.testing.assert_allclose(b["lap_times"], single["lap_times"], rtol=0, atol=1e-9)
        for key in ("mean_abs_cte", "rms_cte", "max_abs_cte", "mean_speed", "distance", "sim_time"):
            assert b[key] == pytest.approx(single[key], rel=0, abs=1e-9), key
        assert b["steps"] == single["steps"] == len(trace["t"]) - 1
        assert b["completion"] == single["completion"] == 1.0
        # From rest to ~12 m/s: the lap takes a little longer than its length at 12 m/s.
        assert b["distance"] < 12.0 * b["best_lap_time"] < 1.2 * b["distance"]


def test_record_schema_single_and_batched():
    env = gym.make("mpc_gym/TrackFollow-v0", track="circle", plant="kinematic", laps=1)
    single, _ = run_episode(_Proportional(), env, seed=3)
    env.close()
    _check_schema(single)
    assert single["best_lap_time"] == min(single["lap_times"])
    assert single["rms_cte"] >= single["mean_abs_cte"] and single["max_abs_cte"] >= single["rms_cte"]
    (batched,) = evaluate_batched(_Proportional().act, lambda: None, ["circle"], plant="kinematic", laps=1)
    _check_schema(batched)
    from benchmarks.suite.runner import RUN_FIELDS

    assert set(RECORD_FIELDS) <= set(RUN_FIELDS)  # results.json keeps every field of the one record


def _info(s, lap=0, last=np.nan, t=0.0, cte=0.0, speed=1.0):
    """A batched sim's info for len(s) cars (the other values the same for every car unless given per car)."""
    n = len(s)
    return {"s": np.asarray(s, float), "cte": np.broadcast_to(cte, n), "speed": np.broadcast_to(speed, n),
            "lap": np.broadcast_to(lap, n), "last_lap_time": np.broadcast_to(last, n), "time": np.full(n, t)}


def test_book_distance_laps_and_end_of_episode():
    """Two cars on a 10 m loop: one drives 3 m per step over the line, the other goes off track."""
    book = EpisodeBook(np.zeros(2), 10.0, laps=1, control_dt=0.5, stall_time=None)
    no = np.zeros(2, dtype=bool)
    book.update(_info([3.0, 1.0], t=0.5, cte=[0.5, -1.0]), no, no)
    book.update(_info([6.0, 1.5], t=1.0, cte=[-0.5, 3.0]), no, np.array([False, False]))
    alive = book.update(_info([9.0, 2.0], t=1.5), np.array([False, True]), no)
    assert alive.tolist() == [True, False]
    # Car 0 wraps over the line (9 -> 2 m is +3 m) and completes its lap at 10/3 steps x 0.5 s.
    alive = book.update(_info([2.0, 2.5], lap=[1, 0], last=[5.0 / 3.0, np.nan], t=2.0), no, np.array([True, False]))
    assert not alive.any()
    a, b = book.records(["loop", "loop"], wall_time=0.0)
    assert a["distance"] == pytest.approx(12.0) and a["completion"] == 1.0 and a["steps"] == 4
    assert a["lap_times"] == [pytest.approx(5.0 / 3.0)] and a["laps_completed"] == 1 and not a["off_track"]
    assert a["mean_abs_cte"] == pytest.approx(0.25) and a["max_abs_cte"] == pytest.approx(0.5)
    assert b["off_track"] and b["steps"] == 3 and b["distance"] == pytest.approx(2.0)  # steps after it ignored
    assert b["sim_time"] == pytest.approx(1.5) and b["completion"] == pytest.approx(0.2)
    assert b["mean_abs_cte"] == pytest.approx(4.0 / 3.0) and b["max_abs_cte"] == pytest.approx(3.0)


def test_book_stall_after_the_window():
    """0.5 m per step is progress, 0.04 m per step over a 1 s window (20 steps) is a stall (< 1 m)."""
    book = EpisodeBook(np.zeros(2), 1000.0, laps=1, control_dt=CONTROL_DT, stall_time=1.0)
    no = np.zeros(2, dtype=bool)
    ends = []
    for k in range(1, 40):
        alive = book.update(_info([0.5 * k, 0.04 * k], t=k * CONTROL_DT), no, no)
        ends.append(alive.copy())
    first_stall = next(k for k, alive in enumerate(ends, start=1) if not alive[1])
    assert first_stall == 20 and all(alive[0] for alive in ends)
    assert book.records(["a", "b"], 0.0)[1]["stalled"] and not book.records(["a", "b"], 0.0)[0]["stalled"]


def test_bad_input_raises():
    with pytest.raises(ValueError, match="laps"):
        EpisodeBook(np.zeros(1), 10.0, laps=0, control_dt=CONTROL_DT)
    with pytest.raises(ValueError, match="track_length"):
        EpisodeBook(np.zeros(1), 0.0, laps=1, control_dt=CONTROL_DT)
    with pytest.raises(ValueError, match="stall_time"):
        EpisodeBook(np.zeros(1), 10.0, laps=1, control_dt=CONTROL_DT, stall_time=-1.0)
    book = EpisodeBook(np.zeros(2), 10.0, laps=1, control_dt=CONTROL_DT)
    with pytest.raises(ValueError, match=r"expected \(2, 2\)"):  # one action for two cars never drives car 0
        drive(lambda obs, first: np.zeros(2), lambda a: (None, False, False, {}), None, book)
    with pytest.raises(ValueError, match="one track label"):
        book.records(["only one"], 0.0)


def test_run_batch_labels_and_per_car_delays():
    sim = BatchedTrackSim(2, ["circle"], delay=[0.0, 0.2], laps=1, randomize_start=False)
    records = run_batch(_Proportional().act, sim)
    assert [r["track"] for r in records] == ["circle", "circle"]
    assert all(r["laps_completed"] == 1 for r in records)
    assert records[0]["lap_times"] != records[1]["lap_times"]  # the delay matters


def test_track_limits_from_the_edge_margin():
    """Time with the body over an edge counts control steps with edge_margin < 0; its minimum is kept."""
    book = EpisodeBook(np.zeros(1), 100.0, laps=1, control_dt=0.05, stall_time=None)
    no = np.zeros(1, dtype=bool)
    for k, margin in enumerate([1.0, -0.2, -0.4, 0.3, -0.1]):
        book.update({**_info([k + 1.0], t=0.05 * (k + 1)), "edge_margin": np.array([margin])}, no, no)
    (rec,) = book.records(["loop"], wall_time=0.0)
    assert rec["track_limit_time"] == pytest.approx(0.15) and rec["min_edge_margin"] == pytest.approx(-0.4)
    # Without edge_margin in info (an env that does not measure it) both are None, not zero.
    book = EpisodeBook(np.zeros(1), 100.0, laps=1, control_dt=0.05, stall_time=None)
    book.update(_info([1.0], t=0.05), no, no)
    (rec,) = book.records(["loop"], wall_time=0.0)
    assert rec["track_limit_time"] is None and rec["min_edge_margin"] is None


def test_single_env_records_the_edge_margin():
    env = gym.make("mpc_gym/TrackFollow-v0", track="circle", plant="kinematic", laps=1)
    rec, _ = run_episode(_Proportional(), env, seed=0)
    env.close()
    half = 0.5 * env.unwrapped.vehicle.width
    assert rec["track_limit_time"] == 0.0
    assert 5.0 - half - rec["max_abs_cte"] - 1e-9 <= rec["min_edge_margin"] <= 5.0 - half
