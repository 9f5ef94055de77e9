"""mpc-gym: a fast Gymnasium track-following environment with injected actuation delay.

``import mpc_gym`` registers ``mpc_gym/TrackFollow-v0``::

    import gymnasium as gym
    import mpc_gym

    env = gym.make("mpc_gym/TrackFollow-v0", track="lakeside", plant="dynamic", delay=0.1, laps=3)

``track=`` takes a name from :func:`list_tracks` (built-in designs and the real circuits shipped
in the package, e.g. ``"Spielberg"`` or ``"lake"``), ``"random:<seed>"``, a CSV path or a Track.
"""

from gymnasium.envs.registration import register

from .raceline import racing_line
from .reference import reference_lap_time, speed_profile
from .rewards import RewardWeights
from .task import TaskSpec
from .track import Track
from .track_library import BUILTIN_TRACKS, list_tracks, make_track
from .vehicle import VehicleParams

__version__ = "0.1.0"

__all__ = [
    "Track",
    "make_track",
    "list_tracks",
    "BUILTIN_TRACKS",
    "VehicleParams",
    "TaskSpec",
    "RewardWeights",
    "reference_lap_time",
    "racing_line",
    "speed_profile",
    "__version__",
]

register(
    id="mpc_gym/TrackFollow-v0",
    entry_point="mpc_gym.env:TrackFollowEnv",
    vector_entry_point="mpc_gym.vector_env:TrackFollowVectorEnv",  # gym.make_vec(..., num_envs=N)
)
