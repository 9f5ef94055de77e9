"""The Udacity term-2 simulator's protocol, both ways.

This package descends from the lake-track MPC controllers written for the Udacity
self-driving-car simulator (term 2, MPC project). The bridge makes the two interoperate:

* **serve** (:mod:`.controller`, :mod:`.server`): any agent of this package becomes a controller
  the simulator can drive with, ``python -m mpc_gym.udacity serve --agent mpc``;
* **connect** (:mod:`.simulator`): this package plays the simulator towards any controller
  written for it, on its own environment, scored like the benchmark,
  ``python -m mpc_gym.udacity connect --url ws://127.0.0.1:4567``.

Modules: :mod:`.protocol` (frames), :mod:`.telemetry` (the two messages, checked),
:mod:`.conventions` (units and signs), :mod:`.waypoints` (six waypoints <-> the observation's
layout), :mod:`.controller`, :mod:`.server`, :mod:`.simulator`, :mod:`.cli` (the command
line; the one module that reaches into ``agents`` and ``benchmarks``, imported only when run).

The conventions, and where each comes from
------------------------------------------
Read from the public sources of the simulator (``udacity/self-driving-car-sim``) and of the
project (``udacity/CarND-MPC-Project``):

* **Transport.** The controller is a websocket server on port 4567 (``main.cpp``: ``int port =
  4567``); the simulator connects as a client on ``ws://127.0.0.1:4567/socket.io/?EIO=4&
  transport=websocket`` (``SocketIOComponent.cs``, its ``url``). Frames are text.
* **Framing.** engine.io packet type first, then for messages the socket.io type:
  ``42["<event>",<data>]`` is an event (``main.cpp``: "42 ... The 4 signifies a websocket
  message, the 2 signifies a websocket event"; ``Encoder.cs``/``Decoder.cs``). The engine.io v4
  protocol (``socketio/engine.io-protocol``) has the server send an open packet
  ``0{"sid":...,"upgrades":[],"pingInterval":...,"pingTimeout":...}`` first; socket.io v5 has
  the client send ``40`` and the server answer ``40{"sid":...}``.
* **What the simulator's client really does.** It is an older socket.io client: it never sends
  ``40``, and *it* pings (``2``, every 25 s, ``RunPingThread``) and answers a server's ``2`` with
  ``3`` (``HandlePing``). It reads an open packet if one comes (``HandleOpen``) and works without
  one: the C++ controllers (uWebSockets, no socket.io at all) only ever send ``42`` frames and
  ignore everything that does not start with ``42``. So this bridge's server sends the open
  packet, answers ``2`` with ``3`` and ``40`` with ``40{"sid"}``; its client sends ``40`` once
  (harmless to the C++ controllers, needed by a socket.io v5 server) and answers pings. This is
  also why modern python-socketio servers and the simulator do not get along (the simulator's
  issues #96/#97: "GET /socket.io/?EIO=4&transport=websocket" 404, fixed by other versions).
* **Lock-step.** The simulator sends telemetry on connect (``OnOpen``) and after each ``steer``
  or ``manual`` reply (``OnSteer``/``onManual`` call ``EmitTelemetry``): one telemetry, one
  reply. The controllers typically sleep 100 ms before replying, "to mimic real driving
  conditions where the car does not actuate the commands instantly" (``main.cpp``).
* **Telemetry** ``42["telemetry",{...}]`` (``CommandServer_mpc.cs``, ``DATA.md``):
  ``ptsx``/``ptsy``, six waypoints in world coordinates, m (Unity's x and z; "a singular unity
  unit is equivalent to 1 meter"), the loop ``i = prev_wp .. prev_wp + 5``: the waypoint behind
  the car first; ``x``, ``y`` the car's position, m; ``psi`` the heading in rad, counter-clockwise
  from +x, in [0, 2 pi) (``convertAngle``: ``psi = 90 deg - yaw``); ``psi_unity`` Unity's yaw in
  rad, clockwise from north (+y), the navigation convention; ``speed`` in **mph**
  (``CarController.CurrentSpeed`` = |velocity| * 2.23693629); ``steering_angle`` in rad,
  ``CurrentSteerAngle`` (= command * 25 deg) * Deg2Rad, so **positive to the right** like the
  command; ``throttle`` in [-1, 1] per ``DATA.md`` (the Unity car reports its accelerator
  input, which it clamps to [0, 1]; this bridge sends the throttle acting on the car, braking
  negative). While the car is driven by hand the simulator sends ``42["telemetry",null]``
  (``CommandServer.cs``: an empty ``JSONObject``), and the controller answers manual.
* **Steer** ``42["steer",{...}]``: ``steering_angle`` = angle / 25 deg in [-1, 1], **positive =
  right turn** ("In the simulator however, a positive value implies a right turn and a negative
  value implies a left turn", the project's tips; ``CarController.Move``: ``steering *
  m_MaximumSteerAngle``), the opposite of this package's (positive = left); ``throttle`` in
  [-1, 1]; ``mpc_x``/``mpc_y`` the predicted path, drawn **green**, ``next_x``/``next_y`` the
  reference, drawn **yellow**, points in the **car frame**: "the x axis always points in the
  direction of the car's heading and the y axis points to the left of the car" (the project's
  instructions). ``42["manual",{}]`` when the controller has nothing to say (``main.cpp``); the
  simulator keeps its last command.

Everything here is SI inside (m, s, rad, m/s); mph and the simulator's steering sign exist only
in the messages (:mod:`.conventions`).
"""

from __future__ import annotations

from .conventions import MPH, SIM_MAX_STEER, mph_to_ms, ms_to_mph, steer_from_sim, steer_to_sim
from .controller import ControllerSession
from .protocol import DEFAULT_PORT, SOCKET_IO_PATH, ProtocolError, encode_event, parse_frame
from .server import DEFAULT_HOST, ControllerServer
from .simulator import ControllerError, ControllerUnavailable, RemoteController, controller_url
from .telemetry import MessageError, SteerCommand, Telemetry
from .waypoints import SimulatorWaypoints, WaypointMemory, resample_ahead

__all__ = [
    "MPH", "SIM_MAX_STEER", "mph_to_ms", "ms_to_mph", "steer_from_sim", "steer_to_sim",
    "ControllerSession", "ControllerServer", "DEFAULT_HOST", "DEFAULT_PORT", "SOCKET_IO_PATH",
    "ProtocolError", "encode_event", "parse_frame", "ControllerError", "ControllerUnavailable",
    "RemoteController", "controller_url", "MessageError", "SteerCommand", "Telemetry",
    "SimulatorWaypoints", "WaypointMemory", "resample_ahead",
]
