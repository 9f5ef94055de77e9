"""The websocket server the simulator connects to: a :class:`ControllerSession` behind it.

:class:`ControllerServer` listens (loopback unless told otherwise, port 4567 by default) and
serves one simulator at a time (a second connection while one is served is closed with code
1013, "try again later"). Per connection it sends the engine.io open packet, answers pings
(``2`` -> ``3``, ``2probe`` -> ``3probe``) and a socket.io connect (``40`` -> ``40{"sid"}``),
and answers each telemetry with one steer frame (after ``sleep`` s of wall-clock time: the
lake-track controllers slept 100 ms to emulate latency) or ``42["manual",{}]`` when the car is
driven by hand. Anything it cannot use (a frame that is not socket.io, telemetry with missing
keys or NaN, an agent that raised) is logged and answered ``manual``, so the simulator's
lock-step goes on and the server never stops on bad input; other events are logged and skipped.

It stops by itself after ``idle_timeout`` s without a frame on a connection (that connection)
and after ``max_connections`` connections (the server), or on :meth:`ControllerServer.close`.
"""

from __future__ import annotations

import threading
import time
import uuid
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve

from .controller import LOGGER, ControllerSession
from .protocol import (DEFAULT_PORT, ENGINE_CLOSE, ENGINE_MESSAGE, ENGINE_PING, MANUAL, PONG, SIO_CONNECT,
                       SIO_DISCONNECT, ProtocolError, connect_reply, encode_event, open_packet, parse_frame)
from .telemetry import MessageError, Telemetry

__all__ = ["ControllerServer", "DEFAULT_HOST"]

DEFAULT_HOST = "127.0.0.1"
"""Loopback: the server is reachable from this machine only unless ``host`` says otherwise."""


class ControllerServer:
    """Serve ``session`` to the simulator on ``host:port`` (``port=0``: any free port, see :attr:`port`).

    Use as a context manager (``with ControllerServer(...) as server:``: served from a background
    thread, closed on exit) or call :meth:`serve_forever` (blocks; the command line). ``sleep``
    (s) is waited before each reply; ``idle_timeout`` (s, None: no limit) ends a connection that
    sends nothing for that long; ``max_connections`` (None: no limit) stops the server after that
    many connections have ended.
    """

    def __init__(self, session: ControllerSession, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *,
                 sleep: float = 0.0, idle_timeout: float | None = None, max_connections: int | None = None) -> None:
        if sleep < 0 or (idle_timeout is not None and idle_timeout <= 0):
            raise ValueError(f"need sleep >= 0 s and idle_timeout > 0 s (or None), got {sleep!r}, {idle_timeout!r}")
        self.session = session
        self.sleep = float(sleep)
        self.idle_timeout = idle_timeout
        self.max_connections = max_connections
        self.connections = 0
        """Connections that have ended."""
        self.skipped = 0
        """Frames that were logged and skipped (or answered ``manual``) because they were unusable."""
        self._busy = threading.Lock()
        self._thread: threading.Thread | None = None
        self._server = serve(self._handle, host, port, compression=None, max_size=2**20)
        self.host = host

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.socket.getsockname()[1])

    @property
    def url(self) -> str:
        """The websocket URL of the server (the simulator's path included)."""
        return f"ws://{self.host}:{self.port}"

    def serve_forever(self) -> None:
        """Serve until :meth:`close` (or ``max_connections``)."""
        LOGGER.info("controller listening on %s", self.url)
        self._server.serve_forever()

    def close(self) -> None:
        """Stop listening and end the connection being served."""
        self._server.shutdown()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)

    def __enter__(self) -> "ControllerServer":
        self._thread = threading.Thread(target=self.serve_forever, name="udacity-controller", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # One connection ---------------------------------------------------------------------------
    def _handle(self, conn: Any) -> None:
        if not self._busy.acquire(blocking=False):
            LOGGER.warning("refusing a second simulator from %s: one is being served", conn.remote_address)
            conn.close(1013, "a simulator is already connected to this controller")
            return
        try:
            LOGGER.info("simulator connected from %s (path %s)", conn.remote_address, conn.request.path)
            self.session.reset()
            sid = uuid.uuid4().hex[:20]
            conn.send(open_packet(sid))
            self._serve(conn, sid)
        except ConnectionClosed:
            LOGGER.info("simulator disconnected")
        except Exception as exc:  # noqa: BLE001 - a broken connection must not stop the server
            LOGGER.exception("connection ended by an error: %s", exc)
        finally:
            s = self.session
            LOGGER.info("connection ended: %d commands, %d manual, %d skipped", s.steps, s.manual, self.skipped)
            self.connections += 1
            self._busy.release()
            if self.max_connections is not None and self.connections >= self.max_connections:
                threading.Thread(target=self._server.shutdown, daemon=True).start()

    def _serve(self, conn: Any, sid: str) -> None:
        while True:
            try:
                frame = conn.recv(timeout=self.idle_timeout)
            except TimeoutError:
                LOGGER.warning("no frame for %s s: closing the connection", self.idle_timeout)
                conn.close(1000, "idle")
                return
            reply = self._reply(frame, sid)
            if reply is None:
                continue
            if reply == "":  # the client said goodbye
                conn.close(1000, "bye")
                return
            conn.send(reply)

    def _reply(self, frame: Any, sid: str) -> str | None:
        """The frame to send back for ``frame`` (None: nothing, "": close)."""
        try:
            packet = parse_frame(frame)
        except ProtocolError as exc:
            self.skipped += 1
            LOGGER.warning("skipping a frame: %s", exc)
            return None
        if packet.engine == ENGINE_PING:
            return PONG + ("probe" if packet.probe else "")
        if packet.engine == ENGINE_CLOSE:
            return ""
        if packet.engine != ENGINE_MESSAGE:
            return None
        if packet.socket == SIO_CONNECT:
            return connect_reply(sid)
        if packet.socket == SIO_DISCONNECT:
            return ""
        if not packet.is_event:
            return None
        if packet.event != "telemetry":
            self.skipped += 1
            LOGGER.warning("skipping event %r: a controller answers telemetry only", packet.event)
            return None
        if packet.data is None or packet.data == {}:
            self.session.driven_by_hand()
            return MANUAL
        try:
            command = self.session.answer(Telemetry.from_json(packet.data))
            reply = encode_event("steer", command.to_json())
        except (MessageError, ProtocolError) as exc:
            self.skipped += 1
            LOGGER.warning("answering manual to unusable telemetry: %s", exc)
            return MANUAL
        except Exception as exc:  # noqa: BLE001 - the agent raised: keep the lock-step going
            self.skipped += 1
            LOGGER.exception("the agent failed on this telemetry (%s); answering manual", exc)
            return MANUAL
        if self.sleep:
            time.sleep(self.sleep)
        return reply
