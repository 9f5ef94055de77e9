"""The Udacity bridge over real websockets on loopback, both ways.

* a fake simulator (a websocket client) drives ``serve`` and checks frames, units and signs;
* a fake controller (a tiny pursuit law written in the simulator's conventions) is driven by
  ``connect`` around the lake track, and fails it in each way such programs do;
* end to end: ``serve --agent mpc`` driven by ``connect``, against the MPC's direct run;
* the benchmark with an ``external=URL`` agent.

Every server listens on 127.0.0.1, on a free port, and is shut down by a timer if a test hangs.
"""

import json
import math
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.sync.server import serve

from mpc_gym.env import TrackFollowEnv
from mpc_gym.udacity import SOCKET_IO_PATH, ControllerServer, ControllerSession, RemoteController, parse_frame
from mpc_gym.udacity.cli import main

LIFETIME = 120.0
"""Every test server shuts itself down after this long, s."""
LAKE_START = (179.3083, 98.67102)
"""The lake track's first waypoint, where the car starts, m."""


# Helpers ---------------------------------------------------------------------------------------------
@contextmanager
def running(server: ControllerServer):
    timer = threading.Timer(LIFETIME, server.close)
    timer.daemon = True
    timer.start()
    try:
        with server:
            yield server
    finally:
        timer.cancel()


def controller_server(agent_name: str = "pure_pursuit", control_dt: float = 0.1, agent=None, **options):
    from agents.registry import make_agent

    carrier = TrackFollowEnv(track="lake", control_dt=control_dt, delay=0.1)
    agent = agent if agent is not None else make_agent(agent_name, carrier)
    return running(ControllerServer(ControllerSession(agent, carrier.task), port=0, **options))


@contextmanager
def fake_controller(handler):
    """A controller on loopback: ``handler(conn)`` serves one connection (websockets' sync API)."""
    server = serve(handler, "127.0.0.1", 0, compression=None)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    timer = threading.Timer(LIFETIME, server.shutdown)
    timer.daemon = True
    timer.start()
    try:
        yield f"ws://127.0.0.1:{server.socket.getsockname()[1]}"
    finally:
        timer.cancel()
        server.shutdown()
        thread.join(timeout=10)


def pursuit(t: dict) -> dict:
    """A tiny pursuit law in the simulator's conventions: car-frame waypoints, a point 10 m ahead
    on their polyline, steering positive to the right over 25 degrees, speed in mph."""
    x, y, psi = t["x"], t["y"], t["psi"]
    c, s = math.cos(psi), math.sin(psi)
    local = [((px - x) * c + (py - y) * s, -(px - x) * s + (py - y) * c) for px, py in zip(t["ptsx"], t["ptsy"])]
    target = local[-1]
    for (ax, ay), (bx, by) in zip(local[:-1], local[1:]):
        if bx > 0 and math.hypot(bx, by) >= 10.0:  # bisect the point of this segment 10 m from the car
            lo, hi = 0.0, 1.0
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if math.hypot(ax + mid * (bx - ax), ay + mid * (by - ay)) < 10.0 else (lo, mid)
            target = (ax + lo * (bx - ax), ay + lo * (by - ay))
            break
    delta = math.atan(2.0 * 2.67 * target[1] / max(target[0] ** 2 + target[1] ** 2, 1.0))  # + = left
    return {"steering_angle": -delta / math.radians(25.0), "throttle": max(-1.0, min(1.0, 0.2 * (25.0 - t["speed"]))),
            "next_x": [p[0] for p in local], "next_y": [p[1] for p in local], "mpc_x": [], "mpc_y": []}


def pursuit_controller(seen: list, manual_first: int = 0, close_after: int | None = None,
                       reply: str | None = None):
    """A handler: answers telemetry with :func:`pursuit` (``manual`` the first ``manual_first``
    times), closes after ``close_after`` replies, or answers ``reply`` verbatim (None: pursuit)."""
    def handler(conn):
        try:
            for frame in conn:
                if not frame.startswith("42"):
                    continue  # the "40" the bridge sends: a lake-track controller ignores it
                event, data = json.loads(frame[2:])
                seen.append(data)
                if close_after is not None and len(seen) > close_after:
                    conn.close()
                    return
                if reply is not None:
                    if reply != "silence":
                        conn.send(reply)
                elif len(seen) <= manual_first:
                    conn.send('42["manual",{}]')
                else:
                    conn.send("42" + json.dumps(["steer", pursuit(data)]))
        except ConnectionClosed:
            pass
    return handler


def fake_simulator(url: str):
    return connect(url + SOCKET_IO_PATH, open_timeout=10, proxy=None, compression=None)


def telemetry_frame(ptsx, ptsy, x=0.0, y=0.0, psi=0.0, speed=20.0, steering=0.0, throttle=0.0) -> str:
    data = {"ptsx": list(ptsx), "ptsy": list(ptsy), "x": x, "y": y, "psi": psi,
            "psi_unity": (math.pi / 2 - psi) % (2 * math.pi), "speed": speed, "steering_angle": steering,
            "throttle": throttle}
    return "42" + json.dumps(["telemetry", data])


LEFT_BEND = ([-5.0, 5.0, 15.0, 25.0, 35.0, 45.0], [0.0, 0.5, 2.0, 4.5, 8.0, 12.5])


# serve: a fake simulator drives an agent -----------------------------------------------------------------
@pytest.mark.timeout(120)
def test_serve_frames_units_and_signs():
    with controller_server("pure_pursuit") as server, fake_simulator(server.url) as ws:
        opened = parse_frame(ws.recv(timeout=10))
        assert opened.engine == 0 and opened.data["sid"] and opened.data["upgrades"] == []
        ws.send("2")
        assert ws.recv(timeout=10) == "3"
        ws.send("2probe")
        assert ws.recv(timeout=10) == "3probe"
        ws.send("40")
        assert ws.recv(timeout=10) == '40{"sid":"%s"}' % opened.data["sid"]

        # A car at the origin heading +x, the road bending to its left: a left turn, i.e. a negative
        # simulator steering; standing still, it accelerates.
        ws.send(telemetry_frame(*LEFT_BEND, speed=0.0))
        frame = ws.recv(timeout=10)
        assert frame.startswith('42["steer",{')
        left = parse_frame(frame).data
        assert set(left) == {"steering_angle", "throttle", "mpc_x", "mpc_y", "next_x", "next_y"}
        assert -1.0 <= left["steering_angle"] < 0.0 and left["throttle"] > 0.0
        assert abs(left["next_x"][0]) < 0.5 and left["next_x"][1] == pytest.approx(5.0, abs=0.1)  # car frame, 5 m apart
        assert left["next_y"][-1] > left["next_y"][2] > 0.0  # the bend is to the car's left (+y)
        # Driven by hand (null telemetry): manual, and the agent's command history starts again.
        # Then the same road mirrored to the right: the mirrored (positive) command.
        ws.send('42["telemetry",null]')
        assert ws.recv(timeout=10) == '42["manual",{}]'
        ws.send(telemetry_frame(LEFT_BEND[0], [-v for v in LEFT_BEND[1]], speed=0.0))
        assert parse_frame(ws.recv(timeout=10)).data["steering_angle"] == pytest.approx(-left["steering_angle"])
        # The left bend for a car heading north (+y), the road rotated with it: the same command.
        ws.send('42["telemetry",null]')
        ws.recv(timeout=10)
        ws.send(telemetry_frame([-v for v in LEFT_BEND[1]], LEFT_BEND[0], psi=math.pi / 2, speed=0.0))
        north = parse_frame(ws.recv(timeout=10)).data
        assert north["steering_angle"] == pytest.approx(left["steering_angle"], abs=1e-6)
        np.testing.assert_allclose(north["next_y"], left["next_y"], atol=1e-6)

        # Garbage and binary frames, other events: skipped, no reply. NaN or a missing key: manual.
        # The server lives on and answers the next telemetry.
        ws.send("hello")
        ws.send(b"\x00\x01")
        ws.send('42["steer",{}]')
        ws.send(telemetry_frame(*LEFT_BEND).replace('"x": 0.0', '"x": NaN'))
        assert ws.recv(timeout=10) == '42["manual",{}]'
        ws.send(telemetry_frame(*LEFT_BEND).replace('"psi": 0.0, ', ""))
        assert ws.recv(timeout=10) == '42["manual",{}]'
        ws.send(telemetry_frame(*LEFT_BEND))
        assert ws.recv(timeout=10).startswith('42["steer"')
        assert server.skipped == 5

        # One simulator at a time: a second one is turned away.
        with fake_simulator(server.url) as other:
            with pytest.raises(ConnectionClosed) as closed:
                other.recv(timeout=10)
            assert closed.value.rcvd.code == 1013


class Spy:
    def __init__(self):
        self.seen = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen.append(obs)
        return np.array([0.5, -0.25], dtype=np.float32), state


@pytest.mark.timeout(60)
def test_serve_converts_units():
    spy = Spy()
    with controller_server(agent=spy) as server, fake_simulator(server.url) as ws:
        ws.recv(timeout=10)  # the open packet
        ws.send(telemetry_frame(*LEFT_BEND, x=1.0, y=2.0, psi=0.3, speed=50.0, steering=0.1, throttle=0.4))
        reply = parse_frame(ws.recv(timeout=10)).data
    obs = spy.seen[0]
    assert obs["speed"][0] == pytest.approx(22.352)  # 50 mph
    assert obs["steering"][0] == pytest.approx(-0.1 / math.radians(25.0))  # 0.1 rad to the right
    assert obs["throttle"][0] == pytest.approx(0.4)
    np.testing.assert_allclose(obs["pose"], [1.0, 2.0, 0.3])
    assert reply["steering_angle"] == pytest.approx(-0.5) and reply["throttle"] == pytest.approx(-0.25)


@pytest.mark.timeout(120)
def test_serve_command_line():
    """``python -m mpc_gym.udacity serve`` on a free port, one connection, then it stops by itself."""
    proc = subprocess.Popen([sys.executable, "-m", "mpc_gym.udacity", "serve", "--agent", "pure_pursuit", "--port", "0",
                             "--max-connections", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stdout.readline()
        assert "listening on ws://127.0.0.1:" in line, line + proc.stderr.read()
        url = line.split("listening on ")[1].split()[0]
        with fake_simulator(url) as ws:
            ws.recv(timeout=10)
            ws.send(telemetry_frame(*LEFT_BEND))
            assert ws.recv(timeout=30).startswith('42["steer"')
        assert proc.wait(timeout=30) == 0
        assert "answered 1 telemetries" in proc.stdout.read()
    finally:
        proc.kill()


def test_serve_port_in_use(capsys):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["serve", "--agent", "pure_pursuit", "--port", str(port)]) == 2
    assert "cannot listen" in capsys.readouterr().err


# connect: the env plays the simulator towards a fake controller ---------------------------------------------
@pytest.mark.timeout(180)
def test_connect_fake_pursuit_controller_laps_the_lake(tmp_path):
    from benchmarks.suite.results import validate_results
    from benchmarks.suite.runner import RUN_FIELDS

    seen: list = []
    with fake_controller(pursuit_controller(seen)) as url:
        rc = main(["connect", "--url", url, "--laps", "1", "--out", str(tmp_path / "run"), "--name", "pursuit_cpp"])
    assert rc == 0
    doc = json.loads((tmp_path / "run" / "results.json").read_text())
    assert validate_results(doc) == []
    (run,) = doc["runs"]
    assert set(RUN_FIELDS) <= set(run)
    assert run["agent"] == "pursuit_cpp" and run["track"] == "lake_track_waypoints" and run["error"] is None
    assert run["laps_completed"] == 1 and not run["off_track"]
    assert run["external"].endswith(SOCKET_IO_PATH)
    assert run["reply_latency_ms"]["median"] > 0 and run["reply_latency_ms"] == run["solve_ms"]
    assert (tmp_path / "run" / "report.md").is_file()
    # What the controller was sent is the simulator's telemetry of the env's own car.
    first = seen[0]
    assert (first["ptsx"][0], first["ptsy"][0]) == pytest.approx(LAKE_START)
    assert len(first["ptsx"]) == 6 and first["speed"] == 0.0 and 0.0 <= first["psi"] < 2 * math.pi
    assert first["psi_unity"] == pytest.approx((math.pi / 2 - first["psi"]) % (2 * math.pi))
    trace = np.load(tmp_path / "run" / run["trace_file"])
    k = len(seen) // 2
    assert seen[k]["speed"] * 0.44704 == pytest.approx(trace["speed"][k], rel=1e-5)  # mph
    assert seen[k]["steering_angle"] == pytest.approx(-trace["steering"][k] * 0.436332, abs=1e-6)  # + = right
    assert (seen[k]["x"], seen[k]["y"]) == pytest.approx((trace["x"][k], trace["y"][k]), abs=1e-3)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("behaviour, words", [
    ({"close_after": 20, "manual_first": 3}, "closed the connection after 20 replies"),
    ({"reply": "hello"}, "not socket.io"),
    ({"reply": '42["steer",{"steering_angle":"left","throttle":0}]'}, "steer message is unusable"),
    ({"reply": "silence"}, "did not reply within 0.3 s"),
])
def test_connect_keeps_the_partial_run_of_a_failing_controller(tmp_path, behaviour, words):
    seen: list = []
    with fake_controller(pursuit_controller(seen, **behaviour)) as url:
        timeout = "0.3" if behaviour.get("reply") == "silence" else "10"  # a late reply must not pass for silence
        rc = main(["connect", "--url", url, "--laps", "1", "--timeout", timeout, "--out", str(tmp_path)])
    assert rc == 1
    (run,) = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert words in run["error"] and run["error"].startswith("AgentStopped")
    assert run["steps"] == len(seen)  # every telemetry sent was a step driven; the run ends at the failure
    assert run["mean_abs_cte"] is not None and run["trace_file"]  # the partial run is kept
    if "manual_first" in behaviour:
        assert run["solver"]["manual"] == 3


def test_connect_to_nothing(tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # free once closed: nothing listens there
    assert main(["connect", "--url", f"ws://127.0.0.1:{port}", "--out", str(tmp_path)]) == 1
    (run,) = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert run["error"].startswith("ControllerUnavailable: no controller answers at")
    assert "start it first" in capsys.readouterr().out
    assert main(["connect", "--url", "http://127.0.0.1:1", "--out", str(tmp_path / "x")]) == 2


# End to end: our simulator side against our controller side ---------------------------------------------
@pytest.mark.timeout(300)
def test_mpc_served_and_connected_matches_its_direct_run():
    """``serve --agent mpc`` driven by ``connect`` for 2 laps of the lake track at 0.1 s per step: the
    laps within 2 % of the same MPC driving the env directly, its mean |cte| within 30 %."""
    from benchmarks.suite.runner import run_one
    from benchmarks.suite.spec import RunSpec

    spec = RunSpec(agent="mpc", track="lake", laps=2)
    options = {"control_dt": 0.1}
    direct = run_one(spec, env_options=options)
    remotes = []

    def factory(name, env):
        remotes.append(RemoteController.for_env(env, server.url))
        return remotes[-1]

    with controller_server("mpc") as server:
        bridged = run_one(spec, make_agent=factory, env_options=options)
        served = list(server.session.compute_ms)
    assert direct["error"] is None and bridged["error"] is None
    assert bridged["laps_completed"] == direct["laps_completed"] == 2
    for a, b in zip(bridged["lap_times"], direct["lap_times"]):
        assert a == pytest.approx(b, rel=0.02)
    assert bridged["mean_abs_cte"] == pytest.approx(direct["mean_abs_cte"], rel=0.3)
    assert np.median(served) > 0 and bridged["solve_ms"]["median"] > 0  # both sides timed their replies
    assert len(remotes[0].last_command.mpc_x) == 11  # the MPC's plan (N + 1 points) came along, car frame


# The benchmark with an external controller ------------------------------------------------------------
@pytest.mark.timeout(300)
def test_benchmark_with_an_external_agent(tmp_path):
    from benchmarks.suite.cli import build_parser, suite_from_args
    from benchmarks.suite.core import run_suite
    from benchmarks.suite.spec import Suite, SuiteError

    with pytest.raises(SuiteError, match="ws://"):
        suite_from_args(build_parser().parse_args(["--agents", "mpc,external=http://x"]))
    with controller_server("pure_pursuit", control_dt=0.05) as server:
        agent = f"external={server.url}"
        assert suite_from_args(build_parser().parse_args(["--agents", f"mpc,{agent}"])).agents == ("mpc", agent)
        suite = Suite(agents=("pure_pursuit", agent), tracks=("circle",), laps=1, sweep=False, highway_check=False,
                      gif=False)
        doc = run_suite(suite, tmp_path / "bench", jobs=1, progress=False, plots=False)
    runs = {r["agent"]: r for r in doc["runs"]}
    assert runs[agent]["error"] is None and runs[agent]["laps_completed"] == 1
    assert runs[agent]["best_lap_time"] == pytest.approx(runs["pure_pursuit"]["best_lap_time"], rel=0.05)
    assert Path(tmp_path / "bench" / runs[agent]["trace_file"]).is_file()
    assert ":" not in Path(runs[agent]["trace_file"]).name
    report = (tmp_path / "bench" / "report.md").read_text()
    assert "## External controllers" in report and f"`{agent}`: external controller" in report
