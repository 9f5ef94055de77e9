"""Named groups of tracks for training and evaluating learned agents, and the held-out split.

Generalisation is measured on tracks a policy never saw: the shipped real circuits are split once,
here, into the ones PPO may train on and the project's held-out set, and the procedural seeds used
for evaluation lie outside every training pool (training pools draw ``random:100000`` upwards).
A test checks that no training config names a held-out circuit.
"""

from __future__ import annotations

from mpc_gym.track.shipped import LAKE_TRACK, SHIPPED_TRACKS
from mpc_gym.track_library import BUILTIN_TRACKS

__all__ = ["TRAIN_CIRCUITS", "HELDOUT_CIRCUITS", "UNSEEN_PROCEDURAL", "GROUPS", "track_group"]

HELDOUT_CIRCUITS: tuple[str, ...] = (
    "BrandsHatch", "Budapest", "Hockenheim", "Melbourne", "Montreal", "Sakhir", "Spielberg", "YasMarina",
)
"""Real circuits kept out of every training pool (8 of the 20 TUM circuits; the benchmark's two
real circuits, Spielberg and Brands Hatch, among them)."""

TRAIN_CIRCUITS: tuple[str, ...] = tuple(
    name for name in SHIPPED_TRACKS if name != LAKE_TRACK and name not in HELDOUT_CIRCUITS
)
"""The other 12 TUM circuits: learned agents may train on them."""

UNSEEN_PROCEDURAL: tuple[str, ...] = tuple(f"random:{seed}" for seed in range(900_001, 900_011))
"""Ten procedural tracks that no training pool draws."""

GROUPS: dict[str, tuple[str, ...]] = {
    "builtin": tuple(BUILTIN_TRACKS),
    "lake": (LAKE_TRACK,),
    "train_circuits": TRAIN_CIRCUITS,
    "heldout": HELDOUT_CIRCUITS,
    "procedural": UNSEEN_PROCEDURAL,
    "tumftm": tuple(name for name in SHIPPED_TRACKS if name != LAKE_TRACK),
}
"""Every group by name: built-ins, the lake track, training circuits, held-out circuits, unseen
procedural tracks, and all 20 TUM circuits."""


def track_group(name: str) -> list[str]:
    """The track specs of group ``name`` (a key of :data:`GROUPS`); ValueError naming the groups."""
    if name not in GROUPS:
        raise ValueError(f"unknown track group {name!r}; known: {sorted(GROUPS)}")
    return list(GROUPS[name])
