"""The Udacity bridge without sockets: conventions, frames, messages, waypoints, the session.

Hand-computed cases: 1 mph = 0.44704 m/s; a left turn here is a negative simulator command; a
waypoint straight ahead of a car heading north lies on the car frame's x axis.
"""

import json
import math

import numpy as np
import pytest

from mpc_gym.env import TrackFollowEnv
from mpc_gym.task import TaskSpec
from mpc_gym.udacity import (MPH, ControllerSession, MessageError, ProtocolError, SimulatorWaypoints, SteerCommand,
                             Telemetry, WaypointMemory, encode_event, mph_to_ms, ms_to_mph, parse_frame,
                             resample_ahead, steer_from_sim, steer_to_sim)
from mpc_gym.udacity.conventions import (psi_from_psi_unity, psi_to_sim, psi_unity_from_psi, steer_angle_from_sim,
                                         steer_angle_to_sim)
from mpc_gym.udacity.protocol import ENGINE_OPEN, ENGINE_PING, ENGINE_PONG, SIO_CONNECT, open_packet


# Conventions -----------------------------------------------------------------------------------------
def test_mph_and_ms():
    assert MPH == pytest.approx(1609.344 / 3600.0)
    assert mph_to_ms(60.0) == pytest.approx(26.8224)
    assert ms_to_mph(mph_to_ms(37.5)) == pytest.approx(37.5)


def test_steering_sign_and_scale():
    max_steer = math.radians(25.0)
    assert steer_to_sim(1.0, max_steer) == pytest.approx(-1.0)  # full left here = -1 there
    assert steer_to_sim(-0.3, max_steer) == pytest.approx(0.3)
    assert steer_from_sim(-0.5, max_steer) == pytest.approx(0.5)  # the simulator's -0.5 turns left
    assert steer_from_sim(3.0, max_steer) == -1.0  # clipped
    # A car with a 12.5 degree lock: the simulator's full 25 degrees is beyond it.
    assert steer_to_sim(1.0, math.radians(12.5)) == pytest.approx(-0.5)
    # Telemetry angles are radians, positive to the right.
    assert steer_angle_to_sim(0.5, max_steer) == pytest.approx(-math.radians(12.5))
    assert steer_angle_from_sim(math.radians(12.5), max_steer) == pytest.approx(-0.5)


@pytest.mark.parametrize("psi, unity", [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, 1.5 * math.pi),
                                        (-math.pi / 2, math.pi)])
def test_headings(psi, unity):
    """psi counter-clockwise from east, psi_unity clockwise from north."""
    assert psi_unity_from_psi(psi) == pytest.approx(unity)
    assert math.cos(psi_from_psi_unity(unity) - psi) == pytest.approx(1.0)
    assert 0.0 <= psi_to_sim(psi) < 2 * math.pi
    assert math.cos(psi_to_sim(psi) - psi) == pytest.approx(1.0)  # the same heading, in [0, 2 pi)


# Frames ------------------------------------------------------------------------------------------------
def test_parse_control_frames():
    assert parse_frame("2").engine == ENGINE_PING
    assert parse_frame("3probe").engine == ENGINE_PONG and parse_frame("3probe").probe
    opened = parse_frame(open_packet("abc"))
    assert opened.engine == ENGINE_OPEN and opened.data["sid"] == "abc" and opened.data["upgrades"] == []
    assert opened.data["pingInterval"] == 25000
    assert parse_frame("40").socket == SIO_CONNECT
    assert parse_frame('40{"sid":"x"}').data == {"sid": "x"}


def test_parse_events():
    p = parse_frame('42["telemetry",{"x":1.5}]')
    assert p.is_event and p.event == "telemetry" and p.data == {"x": 1.5}
    assert parse_frame('42["telemetry",null]').data is None
    assert parse_frame('42["manual",{}]').data == {}
    q = parse_frame('42/car,7["steer",{"a":1}]')
    assert q.namespace == "/car" and q.event == "steer" and q.data == {"a": 1}


@pytest.mark.parametrize("frame, words", [
    ("", "empty"), ("hello", "engine.io packet type"), ("4", "socket.io packet type"),
    ("42", "JSON"), ('42{"a":1}', "array"), ("42[1,2]", "event name"), ("42[not json", "JSON"),
    (b"\x00\x01", "binary"), ("0[1]", "object"),
])
def test_parse_bad_frames(frame, words):
    with pytest.raises(ProtocolError, match=words):
        parse_frame(frame)


def test_encode_event():
    text = encode_event("steer", {"steering_angle": -0.25, "throttle": 0.3})
    assert text == '42["steer",{"steering_angle":-0.25,"throttle":0.3}]'
    assert parse_frame(text).data["steering_angle"] == -0.25
    with pytest.raises(ProtocolError, match="NaN"):
        encode_event("steer", {"steering_angle": float("nan")})


# Messages ----------------------------------------------------------------------------------------------
TELEMETRY = {"ptsx": [0.0, 10.0], "ptsy": [0.0, 1.0], "x": 1.0, "y": 0.5, "psi": 0.1, "psi_unity": 1.4708,
             "speed": 20.0, "steering_angle": 0.05, "throttle": 0.4}


def test_telemetry_round_trip():
    t = Telemetry.from_json(TELEMETRY)
    assert t.speed == 20.0 and t.ptsy == (0.0, 1.0)
    assert Telemetry.from_json(t.to_json()) == t
    strings = Telemetry.from_json({**TELEMETRY, "speed": "20.0000"})  # older scenes send strings
    assert strings.speed == 20.0
    no_unity = dict(TELEMETRY)
    del no_unity["psi_unity"]
    assert Telemetry.from_json(no_unity).psi_unity == pytest.approx(math.pi / 2 - 0.1)


@pytest.mark.parametrize("change, words", [
    ({"speed": None}, r"\['speed'\] must be a number"), ({"x": float("nan")}, "finite"), ({"psi": True}, "number"),
    ({"ptsy": [0.0]}, "2 ptsx but 1 ptsy"), ({"ptsx": "abc"}, "list"), ({"throttle": "fast"}, "number"),
])
def test_telemetry_errors(change, words):
    with pytest.raises(MessageError, match=words):
        Telemetry.from_json({**TELEMETRY, **change})


def test_telemetry_missing_key_and_json_nan():
    data = dict(TELEMETRY)
    del data["steering_angle"]
    with pytest.raises(MessageError, match="no 'steering_angle'"):
        Telemetry.from_json(data)
    with pytest.raises(MessageError, match="finite"):  # Python's json reads NaN: it must not get through
        Telemetry.from_json(json.loads('{"ptsx":[],"ptsy":[],"x":NaN,"y":0,"psi":0,"speed":0,'
                                       '"steering_angle":0,"throttle":0}'))
    with pytest.raises(MessageError, match="JSON object"):
        Telemetry.from_json([1, 2])


def test_steer_command():
    c = SteerCommand.from_json({"steering_angle": 0.2, "throttle": -0.1, "mpc_x": [1, 2], "mpc_y": [0, 0]})
    assert c.mpc_x == (1.0, 2.0) and c.next_x == ()
    assert SteerCommand.from_json(c.to_json()) == c
    with pytest.raises(MessageError, match="2 mpc_x but 1 mpc_y"):
        SteerCommand.from_json({"steering_angle": 0.0, "throttle": 0.0, "mpc_x": [1, 2], "mpc_y": [0]})
    with pytest.raises(MessageError, match="no 'throttle'"):
        SteerCommand.from_json({"steering_angle": 0.0})


# Waypoints ---------------------------------------------------------------------------------------------
def test_resample_straight_line():
    """Points on the x axis; a car 2 m left of it at x = 3: samples at x = 3, 8, 13, ... on the axis,
    straight on past the last point."""
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    out = resample_ahead(pts, 3.0, 2.0, 0.0, 8, 5.0)
    np.testing.assert_allclose(out, np.column_stack((3.0 + 5.0 * np.arange(8), np.zeros(8))), atol=1e-9)
    ahead = resample_ahead(np.zeros((0, 2)), 1.0, 1.0, math.pi / 2, 3, 5.0)  # nothing usable: straight on
    np.testing.assert_allclose(ahead, [[1.0, 1.0], [1.0, 6.0], [1.0, 11.0]], atol=1e-9)


def test_resample_circle():
    """Points every 16 m on a circle of radius 50: the cubic stays within a few cm of the circle."""
    theta = np.arange(12) * 16.0 / 50.0
    pts = 50.0 * np.column_stack((np.cos(theta), np.sin(theta)))
    out = resample_ahead(pts, 50.0 * math.cos(0.8), 50.0 * math.sin(0.8), 0.8 + math.pi / 2, 10, 5.0)
    assert np.max(np.abs(np.hypot(out[:, 0], out[:, 1]) - 50.0)) < 0.05
    assert np.hypot(*(out[1] - out[0])) == pytest.approx(5.0, abs=0.01)


def test_memory_chains_a_lap():
    loop = np.array([[np.cos(a), np.sin(a)] for a in np.arange(20) * 2 * math.pi / 20]) * 40.0
    memory = WaypointMemory()
    frame = loop[:6]
    memory.remember(frame)
    np.testing.assert_array_equal(memory.chain(frame, 500.0), frame)  # nothing more known yet
    for i in range(20):
        memory.remember(loop[(i + np.arange(6)) % 20])
    chained = memory.chain(loop[[5, 6, 7, 8, 9, 10]], 100.0, back=2)
    np.testing.assert_allclose(chained[:2], loop[[3, 4]])  # two predecessors
    assert len(chained) > 8  # followed past the frame
    assert len(memory.chain(loop[:6], 1e6)) == 20  # a whole lap, each point once


def test_simulator_sends_the_lake_waypoints():
    env = TrackFollowEnv(track="lake")
    sw = SimulatorWaypoints(env.track)
    assert len(sw.points) == 70
    first = sw.around(0.0)
    np.testing.assert_allclose(first[0], [179.3083, 98.67102])  # the file's first point, where the car starts
    s_mid = 0.5 * (sw.s[10] + sw.s[11])
    np.testing.assert_allclose(sw.around(s_mid), sw.points[10:16])  # the one behind the car first
    wrap = sw.around(sw.s[-1] + 1.0)
    np.testing.assert_allclose(wrap[1], sw.points[0])


# The session (no socket) -------------------------------------------------------------------------------
class Spy:
    """An agent that records what it sees and answers a fixed action."""

    def __init__(self, action=(0.5, 0.2)):
        self.action = np.array(action, dtype=np.float32)
        self.seen = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen.append((obs, bool(np.any(episode_start))))
        return self.action.copy(), state


def test_session_units_and_signs():
    spy = Spy((0.5, 0.2))
    session = ControllerSession(spy, TaskSpec(control_dt=0.1))
    t = Telemetry(ptsx=(10.0,) * 6, ptsy=(-10.0, 0.0, 10.0, 20.0, 30.0, 40.0), x=10.0, y=0.0, psi=math.pi / 2,
                  psi_unity=0.0, speed=50.0, steering_angle=0.1, throttle=0.3)
    command = session.answer(t)
    obs, first = spy.seen[0]
    assert first
    assert obs["speed"][0] == pytest.approx(50.0 * 0.44704)
    assert obs["steering"][0] == pytest.approx(-0.1 / 0.436332)  # 0.1 rad right = negative here
    assert obs["waypoints"].shape == (20, 2)
    np.testing.assert_allclose(obs["waypoints"][:4], [[10.0, 0.0], [10.0, 5.0], [10.0, 10.0], [10.0, 15.0]], atol=1e-9)
    assert command.steering_angle == pytest.approx(-0.5)  # half left = -0.5 of the simulator's 25 degrees
    assert command.throttle == pytest.approx(0.2)
    np.testing.assert_allclose(command.next_x[:3], [0.0, 5.0, 10.0], atol=1e-9)  # car frame: straight ahead
    np.testing.assert_allclose(command.next_y[:3], 0.0, atol=1e-9)
    assert command.mpc_x == ()  # a spy plans nothing
    session.answer(t)
    assert not spy.seen[1][1]
    session.driven_by_hand()
    session.answer(t)
    assert spy.seen[2][1]  # the history no longer holds after manual driving


def test_known_waypoints_give_the_first_lap_the_full_view():
    """The lake file remembered in advance: the first observation (six waypoints sent) matches the
    environment's own to within centimetres over the whole 95 m; without it the six points (none
    behind the car at the start) give a curve that is off by decimetres."""
    env = TrackFollowEnv(track="lake", control_dt=0.1)
    obs, _ = env.reset(seed=0)
    sw = SimulatorWaypoints(env.track)
    pts = sw.around(0.0)
    t = Telemetry(ptsx=tuple(pts[:, 0]), ptsy=tuple(pts[:, 1]), x=float(obs["pose"][0]), y=float(obs["pose"][1]),
                  psi=float(obs["pose"][2]) % (2 * math.pi), psi_unity=0.0, speed=0.0, steering_angle=0.0, throttle=0.0)
    blind = ControllerSession(Spy(), env.task).observation(t)["waypoints"]
    primed = ControllerSession(Spy(), env.task, known_waypoints=sw.points)
    primed.reset()
    seen = primed.observation(t)["waypoints"]
    assert np.max(np.hypot(*(seen - obs["waypoints"]).T)) < 0.05
    assert np.max(np.hypot(*(blind - obs["waypoints"]).T)) > 0.2
