"""The wire format: engine.io packets carrying socket.io events, as text websocket frames.

A frame starts with the engine.io packet type (one digit); a message packet (``4``) carries a
socket.io packet whose type is the second digit; an event (``2``) carries a JSON array
``[name, data]``. What the simulator and the controllers exchange, and what this module
builds and reads (see :mod:`mpc_gym.udacity` for the sources):

============================  =====================================================
frame                         meaning
============================  =====================================================
``0{"sid": ..., ...}``        engine.io *open*: the server's handshake (JSON)
``1``                         engine.io *close*
``2`` / ``3``                 engine.io *ping* / *pong* (``2probe``/``3probe`` too)
``40`` / ``40{"sid": ..}``    socket.io *connect* to the default namespace / its answer
``41``                        socket.io *disconnect*
``42["telemetry",{...}]``     an event: the simulator's telemetry
``42["telemetry",null]``      telemetry while the car is driven by hand
``42["steer",{...}]``         the controller's command
``42["manual",{}]``           the controller has no command
============================  =====================================================

:func:`parse_frame` never raises anything but :class:`ProtocolError` (a ``ValueError``) for
bad input, whose message quotes the start of the frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ProtocolError",
    "Packet",
    "parse_frame",
    "encode_event",
    "open_packet",
    "connect_reply",
    "PING",
    "PONG",
    "CONNECT",
    "DISCONNECT",
    "CLOSE",
    "MANUAL",
    "SOCKET_IO_PATH",
    "DEFAULT_PORT",
    "ENGINE_OPEN",
    "ENGINE_CLOSE",
    "ENGINE_PING",
    "ENGINE_PONG",
    "ENGINE_MESSAGE",
    "SIO_CONNECT",
    "SIO_DISCONNECT",
    "SIO_EVENT",
]

DEFAULT_PORT = 4567
"""The port every lake-track controller listens on and the simulator connects to."""
SOCKET_IO_PATH = "/socket.io/?EIO=4&transport=websocket"
"""The path the simulator's socket.io client opens its websocket on."""

ENGINE_OPEN, ENGINE_CLOSE, ENGINE_PING, ENGINE_PONG, ENGINE_MESSAGE, ENGINE_UPGRADE, ENGINE_NOOP = range(7)
"""engine.io packet types (the first digit of a frame)."""
SIO_CONNECT, SIO_DISCONNECT, SIO_EVENT, SIO_ACK, SIO_CONNECT_ERROR, SIO_BINARY_EVENT, SIO_BINARY_ACK = range(7)
"""socket.io packet types (the second digit of a message frame)."""

PING = "2"
PONG = "3"
CLOSE = "1"
CONNECT = "40"
DISCONNECT = "41"
MANUAL = '42["manual",{}]'
"""The controller's answer when it has no command (the simulator then sends the next telemetry)."""

_QUOTE = 60
"""Characters of a bad frame quoted in an error message."""


class ProtocolError(ValueError):
    """A frame that is not what the protocol allows; the message quotes its start."""


def _quote(text: str) -> str:
    return repr(text[:_QUOTE] + ("..." if len(text) > _QUOTE else ""))


@dataclass(frozen=True)
class Packet:
    """One decoded frame.

    ``engine`` is the engine.io type; for messages ``socket`` is the socket.io type, ``event``
    the event name and ``data`` its first argument (None when absent or JSON ``null``); for an
    open packet ``data`` is the handshake dict. ``probe`` is true for ``2probe``/``3probe``.
    """

    engine: int
    socket: int | None = None
    event: str | None = None
    data: Any = None
    namespace: str = "/"
    probe: bool = False

    @property
    def is_event(self) -> bool:
        """True for a socket.io event (``42[...]``)."""
        return self.engine == ENGINE_MESSAGE and self.socket == SIO_EVENT


def _json(text: str, frame: str, what: str) -> Any:
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"{what} is not valid JSON ({exc}): {_quote(frame)}") from None


def parse_frame(frame: str | bytes) -> Packet:
    """Decode one text frame; :class:`ProtocolError` saying what is wrong with it otherwise.

    Accepts every engine.io packet type; for messages every socket.io type with an optional
    namespace (``/nsp,``) and ack id. An event's payload must be a JSON array whose first item
    is the event name (a string).
    """
    if isinstance(frame, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"binary frame of {len(frame)} bytes: this protocol sends text frames only")
    if not isinstance(frame, str):
        raise ProtocolError(f"a frame is text, got {type(frame).__name__}")
    if not frame:
        raise ProtocolError("empty frame: expected an engine.io packet type (a digit 0-6) first")
    head = frame[0]
    if head not in "0123456":
        raise ProtocolError(f"frame does not start with an engine.io packet type (a digit 0-6): {_quote(frame)}")
    engine = int(head)
    rest = frame[1:]
    if engine in (ENGINE_PING, ENGINE_PONG):
        return Packet(engine, probe=rest == "probe")
    if engine == ENGINE_OPEN:
        handshake = _json(rest, frame, "the open packet's handshake") if rest else {}
        if not isinstance(handshake, dict):
            raise ProtocolError(f"the open packet's handshake must be a JSON object: {_quote(frame)}")
        return Packet(engine, data=handshake)
    if engine != ENGINE_MESSAGE:
        return Packet(engine)
    if not rest or rest[0] not in "0123456":
        raise ProtocolError(f"message frame without a socket.io packet type (a digit 0-6 after the 4): {_quote(frame)}")
    sio = int(rest[0])
    body = rest[1:]
    if sio in (SIO_BINARY_EVENT, SIO_BINARY_ACK):
        raise ProtocolError(f"binary socket.io packets are not part of this protocol: {_quote(frame)}")
    namespace = "/"
    if body.startswith("/"):
        comma = body.find(",")
        namespace, body = (body, "") if comma < 0 else (body[:comma], body[comma + 1:])
    i = 0
    while i < len(body) and body[i].isdigit():  # an ack id
        i += 1
    body = body[i:]
    if sio != SIO_EVENT:
        data = _json(body, frame, "the packet's payload") if body else None
        return Packet(engine, sio, data=data, namespace=namespace)
    payload = _json(body, frame, "the event's payload")
    if not isinstance(payload, list) or not payload or not isinstance(payload[0], str):
        raise ProtocolError(f"an event's payload must be a JSON array starting with the event name: {_quote(frame)}")
    return Packet(engine, sio, event=payload[0], data=payload[1] if len(payload) > 1 else None, namespace=namespace)


def _finite(value: Any) -> bool:
    """True when every number in ``value`` (nested lists/dicts) is finite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_finite(v) for v in value)
    return True


def encode_event(event: str, data: Any) -> str:
    """The frame ``42["<event>",<data as JSON>]``; :class:`ProtocolError` for data JSON cannot
    carry (NaN/inf included: JSON has no such numbers)."""
    if not _finite(data):
        raise ProtocolError(f"event {event!r} carries NaN or inf, which JSON cannot encode")
    try:
        body = json.dumps([event, data], separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"event {event!r} cannot be encoded as JSON: {exc}") from None
    return "42" + body


def open_packet(sid: str, ping_interval: float = 25.0, ping_timeout: float = 20.0,
                max_payload: int = 1_000_000) -> str:
    """The engine.io v4 *open* packet a server sends first: ``0{"sid": ..., "upgrades": [],
    "pingInterval": ms, "pingTimeout": ms, "maxPayload": bytes}`` (intervals given in s)."""
    handshake = {"sid": sid, "upgrades": [], "pingInterval": int(ping_interval * 1000),
                 "pingTimeout": int(ping_timeout * 1000), "maxPayload": int(max_payload)}
    return "0" + json.dumps(handshake, separators=(",", ":"))


def connect_reply(sid: str) -> str:
    """The socket.io v5 server's answer to a client's connect (``40``): ``40{"sid": ...}``."""
    return "40" + json.dumps({"sid": sid}, separators=(",", ":"))
