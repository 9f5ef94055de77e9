"""The simulator's side: an external controller, over the protocol, as an agent of this package.

:class:`RemoteController` connects to a controller written for the Udacity simulator (a C++
``./mpc`` of the lake-track project, or ``python -m mpc_gym.udacity serve``) and plays the
simulator's part: each ``predict(obs)`` sends the telemetry the simulator would send for the car
of the observation (the track's six waypoints around the car in the world frame, heading, speed
in mph, the steering acting now in rad positive to the right, the throttle), waits for the
controller's reply, and returns it as this environment's action (steering sign flipped, scaled
by the 25 degree lock). The environment applies it through its own delay line, so the episode
is timed in simulated time however long the controller takes; the wall-clock time from sending
the telemetry to the reply is kept per step (:meth:`solve_stats`, in ``solve_ms`` of the run's
record).

A controller that is not listening is a :class:`ControllerUnavailable` when the agent is built.
One that disconnects mid-run (many of these programs exit when the socket closes), replies with
a frame that is not socket.io or a steer message it cannot read, or does not reply within
``timeout`` s, ends the run: the agent records why in :attr:`RemoteController.stop_reason` and
from then on returns the braking command; the episode loop
(:func:`agents.evaluation.run_episode`) ends the episode there and the run keeps what was driven.
``42["manual",{}]`` replies keep the previous command, as the simulator does.
"""

from __future__ import annotations

import contextlib
import math
import time
from typing import Any, Mapping

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import connect

from ..render import CENTRE_LINE_COLOUR, PREDICTION_COLOUR
from ..task import TaskSpec
from ..track import Track
from .conventions import (ms_to_mph, psi_to_sim, psi_unity_from_psi, steer_angle_to_sim, steer_from_sim,
                          to_world_frame)
from .controller import LOGGER
from .protocol import (CONNECT, ENGINE_CLOSE, ENGINE_MESSAGE, ENGINE_OPEN, ENGINE_PING, PONG, SIO_DISCONNECT, SOCKET_IO_PATH,
                       ProtocolError, encode_event, parse_frame)
from .telemetry import MessageError, SteerCommand, Telemetry
from .waypoints import SimulatorWaypoints

__all__ = ["RemoteController", "ControllerError", "ControllerUnavailable", "controller_url", "BRAKE"]

BRAKE = (0.0, -1.0)
"""The command once the controller is gone: straight ahead, full brake (normalised)."""


class ControllerError(RuntimeError):
    """The external controller cannot drive (any more); the message says why and what to do."""


class ControllerUnavailable(ControllerError):
    """Nothing answers at the controller's URL."""


def controller_url(url: str) -> str:
    """``url`` with the simulator's socket.io path when it names only a host and port.

    ``ws://127.0.0.1:4567`` -> ``ws://127.0.0.1:4567/socket.io/?EIO=4&transport=websocket``;
    a URL with a path is kept. ValueError unless it starts with ``ws://`` or ``wss://``.
    """
    text = str(url).strip()
    if not text.startswith(("ws://", "wss://")):
        raise ValueError(f"controller URL must start with ws:// or wss://, got {url!r} (e.g. ws://127.0.0.1:4567)")
    rest = text.split("://", 1)[1]
    if "/" not in rest:
        return text + SOCKET_IO_PATH
    return text


class RemoteController:
    """An external controller, driven over the simulator's protocol, with stable-baselines3's ``predict``.

    ``url`` of the controller (see :func:`controller_url`); ``task`` the task the car is on (the
    vehicle's steering lock converts the command); ``track`` the track the car drives, whose
    waypoints are sent (:class:`SimulatorWaypoints`, or ``waypoints``). ``timeout`` s for each
    reply, ``open_timeout`` s to connect. ``env``: an environment with ``render_mode`` and
    ``set_overlay`` to draw the controller's paths on (see :meth:`for_env`).
    """

    def __init__(self, url: str, task: TaskSpec, track: Track, *, timeout: float = 5.0,
                 open_timeout: float = 5.0, waypoints: SimulatorWaypoints | None = None, env: Any = None) -> None:
        if not (timeout > 0 and open_timeout > 0):
            raise ValueError(f"timeout and open_timeout must be > 0 s, got {timeout!r}, {open_timeout!r}")
        self.url = controller_url(url)
        self.task = task
        self.track = track
        self.timeout = float(timeout)
        self.waypoints = waypoints if waypoints is not None else SimulatorWaypoints(track)
        self._env = env
        self.stop_reason: str | None = None
        """Why the controller can no longer drive (None while it can): read by the episode loop."""
        self.last_command: SteerCommand | None = None
        """The last steer message received."""
        self.handshake: dict[str, Any] | None = None
        """The engine.io open packet the controller sent, if any."""
        self._s: float | None = None
        self._action = np.zeros(2, dtype=np.float32)
        self.reset_stats()
        self._closing = contextlib.ExitStack()
        try:  # as a context manager: the form every websockets version supports alike
            self._ws = self._closing.enter_context(
                connect(self.url, open_timeout=open_timeout, proxy=None, compression=None, max_size=2**20))
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise ControllerUnavailable(
                f"no controller answers at {self.url} ({type(exc).__name__}: {exc}); start it first (e.g. the "
                "project's ./mpc, or python -m mpc_gym.udacity serve --agent mpc) and check host and port") from None
        try:
            self._ws.send(CONNECT)  # socket.io v5 servers want it; the lake-track controllers ignore it
        except ConnectionClosed:
            self.stop_reason = "the controller closed the connection right after it opened"

    @classmethod
    def for_env(cls, env: Any, url: str, **options: Any) -> "RemoteController":
        """A controller for ``env`` (its task and track; its overlays when it renders)."""
        base = env.unwrapped
        return cls(url, base.task, base.track, env=base, **options)

    # The agent interface ------------------------------------------------------------------------
    def reset(self) -> None:
        """A new episode on this side (the protocol has no reset message: the controller's own
        history carries on, as it does when the simulator restarts)."""
        self._s = None
        self._action = np.zeros(2, dtype=np.float32)

    def reset_stats(self) -> None:
        """Clear the latency and reply counts."""
        self._latency: list[float] = []
        self.manual = 0
        """Replies ``42["manual",{}]`` (the previous command kept)."""
        self.skipped = 0
        """Frames received that were neither a reply nor control (other events), skipped."""

    def solve_stats(self) -> dict[str, Any]:
        """The controller's wall-clock reply latency (``median_ms``, ``p99_ms``, ``max_ms``: from
        sending the telemetry to receiving the reply, its own sleep included), the replies
        counted, and ``stop_reason``; ``failures`` is 1 when the controller stopped the run."""
        t = np.asarray(self._latency) * 1e3
        stat = (lambda f: float(f(t)) if len(t) else math.nan)
        return {"solver": "external", "url": self.url, "solves": int(len(t)), "median_ms": stat(np.median),
                "p99_ms": stat(lambda a: np.percentile(a, 99)), "max_ms": stat(np.max),
                "mean_ms": stat(np.mean), "manual": self.manual, "skipped": self.skipped,
                "failures": int(self.stop_reason is not None), "stop_reason": self.stop_reason}

    def predict(self, observation: Mapping[str, Any], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The controller's command for ``observation`` (this env's action, float32 (2,)).

        Never raises: once the controller has failed (see the module docstring) it returns
        :data:`BRAKE` and :attr:`stop_reason` says why.
        """
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        if self.stop_reason is not None:
            return np.array(BRAKE, dtype=np.float32), state
        try:
            telemetry = self.telemetry(observation)
            t0 = time.perf_counter()
            self._ws.send(encode_event("telemetry", telemetry.to_json()))
            command = self._await_reply()
            self._latency.append(time.perf_counter() - t0)
        except (ControllerError, ProtocolError, MessageError, ValueError, KeyError) as exc:
            self._stop(str(exc))
            return np.array(BRAKE, dtype=np.float32), state
        except ConnectionClosed as exc:
            self._stop(f"the controller closed the connection after {len(self._latency)} replies ({exc}); "
                       "many of these programs exit when the socket closes: restart it for the next run")
            return np.array(BRAKE, dtype=np.float32), state
        if command is None:
            self.manual += 1
        else:
            self.last_command = command
            self._action = np.array([steer_from_sim(command.steering_angle, self.task.vehicle.max_steer),
                                     min(max(command.throttle, -1.0), 1.0)], dtype=np.float32)
            self._draw(command, telemetry)
        return self._action.copy(), state

    def close(self) -> None:
        """Close the connection (the controller sees the simulator leave)."""
        try:
            self._closing.close()
        except Exception:  # noqa: BLE001 - closing a broken socket
            pass

    # Internals ------------------------------------------------------------------------------------
    def telemetry(self, obs: Mapping[str, Any]) -> Telemetry:
        """The telemetry the simulator would send for observation ``obs`` (its units and signs)."""
        pose = np.asarray(obs["pose"], dtype=float).reshape(-1)
        x, y, psi = float(pose[0]), float(pose[1]), float(pose[2])
        speed = float(np.asarray(obs["speed"], dtype=float).reshape(-1)[0])
        steering = float(np.asarray(obs["steering"], dtype=float).reshape(-1)[0])
        throttle = float(np.asarray(obs["throttle"], dtype=float).reshape(-1)[0])
        self._s = self.track.project(x, y, self._s)[0]
        pts = self.waypoints.around(self._s)
        return Telemetry(ptsx=tuple(float(v) for v in pts[:, 0]), ptsy=tuple(float(v) for v in pts[:, 1]),
                         x=x, y=y, psi=psi_to_sim(psi), psi_unity=psi_unity_from_psi(psi), speed=ms_to_mph(speed),
                         steering_angle=steer_angle_to_sim(steering, self.task.vehicle.max_steer), throttle=throttle)

    def _await_reply(self) -> SteerCommand | None:
        """The steer reply (None for ``manual``); answers pings meanwhile; ControllerError otherwise."""
        deadline = time.monotonic() + self.timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                frame = self._ws.recv(timeout=max(remaining, 0.0))
            except TimeoutError:
                raise ControllerError(f"the controller did not reply within {self.timeout:g} s "
                                      f"(after {len(self._latency)} replies); raise --timeout if it is slow") from None
            try:
                packet = parse_frame(frame)
            except ProtocolError as exc:
                raise ControllerError(f"the controller replied with something that is not socket.io: {exc}") from None
            if packet.engine == ENGINE_PING:
                self._ws.send(PONG + ("probe" if packet.probe else ""))
                continue
            if packet.engine == ENGINE_CLOSE or (packet.engine == ENGINE_MESSAGE and packet.socket == SIO_DISCONNECT):
                raise ControllerError(f"the controller said goodbye after {len(self._latency)} replies")
            if packet.engine == ENGINE_OPEN and isinstance(packet.data, dict):
                self.handshake = packet.data
                continue
            if not packet.is_event:
                continue  # pong, socket.io connect answer, noop
            if packet.event == "manual":
                return None
            if packet.event == "steer":
                try:
                    return SteerCommand.from_json(packet.data)
                except MessageError as exc:
                    raise ControllerError(f"the controller's steer message is unusable: {exc}") from None
            self.skipped += 1
            LOGGER.warning("skipping event %r from the controller (expected steer or manual)", packet.event)

    def _stop(self, reason: str) -> None:
        self.stop_reason = reason
        LOGGER.error("external controller stopped the run: %s", reason)
        self.close()

    def _draw(self, command: SteerCommand, t: Telemetry) -> None:
        """The controller's paths (car frame of the telemetry) as overlays of a rendering env."""
        env = self._env
        if env is None or not getattr(env, "render_mode", None):
            return
        psi = float(np.arctan2(math.sin(t.psi), math.cos(t.psi)))
        for name, xs, ys, colour in (("controller_prediction", command.mpc_x, command.mpc_y, PREDICTION_COLOUR),
                                     ("controller_reference", command.next_x, command.next_y, CENTRE_LINE_COLOUR)):
            pts = np.column_stack((xs, ys)) if xs else np.zeros((0, 2))
            env.set_overlay(name, to_world_frame(pts, t.x, t.y, psi), colour)
