"""The numbers of the scorecard, computed once for the report and the plots.

A :class:`Cell` folds the seeds of one (plant, delay, track, agent); :func:`compare` sets two
agents side by side on the tracks *both* finished; :func:`agent_summary` is an agent over the
tracks *it* finished; :func:`pareto_front` finds the agents no other beats on both lap time and
cross-track error. Everything reads only the run records, and only the fields the results schema
requires plus ``laps``, ``stalled``, ``completion`` and ``solve_ms``: extra fields are ignored.

Definitions (the report's captions quote them):

* a run **finished** when it drove all its laps without an error and without leaving the track;
  a cell finished when every seed of it did;
* **best lap** of a cell: the mean over its finished seeds of each seed's best lap (s), and its
  spread the standard deviation across those seeds; **vs ref** the same for
  ``100 * (best lap / reference lap - 1)`` (%);
* **mean |cte|** of a cell: the mean over its seeds' runs of each run's mean |cte| (m), finished or
  not (a cell that did not finish is marked so wherever it is shown).
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Iterable

__all__ = ["Cell", "aggregate", "run_finished", "Comparison", "compare", "AgentSummary", "agent_summary",
           "pareto_front", "track_fronts", "order_agents", "PREFERRED_ORDER", "baseline_agent", "spread"]

PREFERRED_ORDER = ("mpc", "mpc_udacity", "mpc_nocomp", "mpcc", "ppo", "ppo_bc", "ppo_race", "pure_pursuit")
"""Agents listed first, in this order, when present; any other agent follows in order of appearance."""


def order_agents(values: Iterable[str]) -> list[str]:
    """The distinct agents of ``values``: :data:`PREFERRED_ORDER` first, the others as they come."""
    vals = list(dict.fromkeys(values))
    return [p for p in PREFERRED_ORDER if p in vals] + [v for v in vals if v not in PREFERRED_ORDER]


def baseline_agent(agents: list[str]) -> str:
    """The agent the others are compared with: ``mpc`` when present, else the first."""
    return "mpc" if "mpc" in agents else agents[0]


def run_finished(run: dict[str, Any]) -> bool:
    """All laps driven, no error, never off the track."""
    return (run.get("error") is None and not run.get("off_track")
            and int(run.get("laps_completed") or 0) >= int(run.get("laps") or 1))


def _mean(values: list[float]) -> float | None:
    return statistics.fmean(values) if values else None


def spread(values: list[float]) -> float | None:
    """Sample standard deviation, None for fewer than two values."""
    return statistics.stdev(values) if len(values) > 1 else None


@dataclass(frozen=True)
class Cell:
    """One (plant, delay, track, agent) over its seeds (see the module docstring for definitions)."""

    plant: str
    delay: float
    """Actuation delay, s."""
    track: str
    agent: str
    seeds: int
    """Runs (seeds) in the cell."""
    errors: tuple[str, ...]
    """The errors of the runs that failed."""
    finished_seeds: int
    reference_lap_time: float | None
    """Quasi-steady-state centre-line lap of the same car, s."""
    best_lap_time: float | None
    """Mean over the finished seeds of their best laps, s."""
    best_lap_sd: float | None
    """Standard deviation of the best laps across the finished seeds, s."""
    over_reference: float | None
    """Mean over the finished seeds of their best lap over the reference, %."""
    over_reference_sd: float | None
    mean_abs_cte: float | None
    """Mean over the seeds' runs (finished or not) of each run's mean |cte|, m."""
    mean_abs_cte_sd: float | None
    max_abs_cte: float | None
    """Worst |cte| of any seed, m."""
    completion: float
    """Mean fraction of the distance driven."""
    laps_completed: int
    laps_target: int
    off_track: int
    """Seeds that left the track."""
    stalled: int
    """Seeds that stalled (no progress for 30 s)."""
    mean_speed: float | None
    solve_median: float | None
    solve_p99: float | None
    failures: int

    @property
    def finished(self) -> bool:
        """Every seed finished."""
        return self.seeds > 0 and self.finished_seeds == self.seeds

    @property
    def errored(self) -> bool:
        """Every seed failed with an error."""
        return self.seeds > 0 and len(self.errors) == self.seeds


def _values(runs: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in runs if isinstance(r.get(key), (int, float)) and not isinstance(r[key], bool)
            and math.isfinite(float(r[key]))]


def _cell(key: tuple, rs: list[dict[str, Any]]) -> Cell:
    ok = [r for r in rs if r.get("error") is None]
    fin = [r for r in rs if run_finished(r) and r.get("best_lap_time") is not None]
    refs = _values(rs, "reference_lap_time")
    ref = refs[0] if refs else None
    bests = _values(fin, "best_lap_time")
    overs = [100.0 * (b / ref - 1.0) for b in bests] if ref else []
    ctes = _values(ok, "mean_abs_cte")
    solve = [r.get("solve_ms") or {} for r in ok]
    medians = [s["median"] for s in solve if isinstance(s.get("median"), (int, float))]
    p99s = [s["p99"] for s in solve if isinstance(s.get("p99"), (int, float))]
    return Cell(
        plant=key[0], delay=key[1], track=key[2], agent=key[3], seeds=len(rs),
        errors=tuple(str(r["error"]) for r in rs if r.get("error")), finished_seeds=len(fin),
        reference_lap_time=ref, best_lap_time=_mean(bests), best_lap_sd=spread(bests),
        over_reference=_mean(overs), over_reference_sd=spread(overs),
        mean_abs_cte=_mean(ctes), mean_abs_cte_sd=spread(ctes),
        max_abs_cte=max(_values(ok, "max_abs_cte"), default=None),
        completion=_mean(_values(ok, "completion")) or 0.0,
        laps_completed=sum(int(r.get("laps_completed") or 0) for r in ok),
        laps_target=sum(int(r.get("laps") or 0) for r in rs),
        off_track=sum(1 for r in ok if r.get("off_track")), stalled=sum(1 for r in ok if r.get("stalled")),
        mean_speed=_mean(_values(ok, "mean_speed")),
        solve_median=statistics.median(medians) if medians else None, solve_p99=max(p99s, default=None),
        failures=sum(int(r.get("failures") or 0) for r in ok),
    )


def aggregate(runs: list[dict[str, Any]]) -> dict[tuple, Cell]:
    """Cells keyed by ``(plant, delay, track, agent)``, the seeds of each folded."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        groups[(r["plant"], float(r["delay"]), r["track"], r["agent"])].append(r)
    return {key: _cell(key, rs) for key, rs in groups.items()}


@dataclass(frozen=True)
class Comparison:
    """Agent ``a`` against agent ``b`` on the tracks both finished (``tracks``)."""

    a: str
    b: str
    tracks: tuple[str, ...]
    """Tracks both finished (every seed of both)."""
    only_b: tuple[str, ...]
    """Tracks ``b`` finished and ``a`` did not."""
    only_a: tuple[str, ...]
    """Tracks ``a`` finished and ``b`` did not."""
    lap_change: float | None
    """Mean over ``tracks`` of ``100 * (a's best lap / b's - 1)``, % (positive: ``a`` is slower)."""
    cte_a: float | None
    """Mean |cte| of ``a`` over ``tracks``, m (mean of the cells)."""
    cte_b: float | None

    @property
    def cte_ratio(self) -> float | None:
        """``cte_a / cte_b`` (None without common tracks)."""
        if self.cte_a is None or not self.cte_b:
            return None
        return self.cte_a / self.cte_b


def compare(cells: dict[tuple, Cell], plant: str, delay: float, a: str, b: str, tracks: list[str]) -> Comparison:
    """``a`` against ``b`` over the tracks of ``tracks`` both finished."""
    def fin(t: str, agent: str) -> bool:
        c = cells.get((plant, delay, t, agent))
        return bool(c and c.finished and c.best_lap_time)

    both = [t for t in tracks if fin(t, a) and fin(t, b)]
    pairs = [(cells[(plant, delay, t, a)], cells[(plant, delay, t, b)]) for t in both]
    return Comparison(
        a=a, b=b, tracks=tuple(both),
        only_b=tuple(t for t in tracks if fin(t, b) and not fin(t, a)),
        only_a=tuple(t for t in tracks if fin(t, a) and not fin(t, b)),
        lap_change=_mean([100.0 * (ca.best_lap_time / cb.best_lap_time - 1.0) for ca, cb in pairs]),
        cte_a=_mean([ca.mean_abs_cte for ca, _ in pairs if ca.mean_abs_cte is not None]),
        cte_b=_mean([cb.mean_abs_cte for _, cb in pairs if cb.mean_abs_cte is not None]),
    )


@dataclass(frozen=True)
class AgentSummary:
    """One agent over the tracks it finished (``finished`` of ``tracks``)."""

    agent: str
    tracks: tuple[str, ...]
    """Tracks the agent has a cell on."""
    finished: tuple[str, ...]
    errored: tuple[str, ...]
    """Tracks where every seed failed with an error."""
    over_reference: float | None
    """Mean over the finished tracks of the cells' best lap over the reference, %."""
    over_reference_sd: float | None
    """Standard deviation of it across the finished tracks, %."""
    mean_abs_cte: float | None
    """Mean over the finished tracks of the cells' mean |cte|, m."""
    mean_abs_cte_sd: float | None
    worst_abs_cte: float | None
    """Worst |cte| over the finished tracks, m."""
    laps_completed: int
    """Over every track, finished or not."""
    laps_target: int


def agent_summary(cells: dict[tuple, Cell], plant: str, delay: float, agent: str, tracks: list[str]) -> AgentSummary:
    """``agent`` over the tracks of ``tracks`` it finished."""
    cs = [cells[(plant, delay, t, agent)] for t in tracks if (plant, delay, t, agent) in cells]
    fin = [c for c in cs if c.finished]
    overs = [c.over_reference for c in fin if c.over_reference is not None]
    ctes = [c.mean_abs_cte for c in fin if c.mean_abs_cte is not None]
    return AgentSummary(
        agent=agent, tracks=tuple(c.track for c in cs), finished=tuple(c.track for c in fin),
        errored=tuple(c.track for c in cs if c.errored),
        over_reference=_mean(overs), over_reference_sd=spread(overs),
        mean_abs_cte=_mean(ctes), mean_abs_cte_sd=spread(ctes),
        worst_abs_cte=max((c.max_abs_cte for c in fin if c.max_abs_cte is not None), default=None),
        laps_completed=sum(c.laps_completed for c in cs), laps_target=sum(c.laps_target for c in cs),
    )


def pareto_front(points: dict[str, tuple[float, float]]) -> list[str]:
    """The names whose point no other point beats on both coordinates (both minimised), in the
    order of ``points``: a point is beaten by one at most as large on each and smaller on one."""
    def beaten(p: tuple[float, float]) -> bool:
        return any(q[0] <= p[0] and q[1] <= p[1] and q != p for q in points.values())

    return [name for name, p in points.items() if not beaten(p)]


def track_fronts(cells: dict[tuple, Cell], plant: str, delay: float, agents: list[str],
                 tracks: list[str]) -> dict[str, list[str]]:
    """Per track, the Pareto front of (best lap over the reference, mean |cte|) among the agents
    that finished it."""
    out = {}
    for t in tracks:
        pts = {a: (c.over_reference, c.mean_abs_cte) for a in agents
               if (c := cells.get((plant, delay, t, a))) is not None and c.finished
               and c.over_reference is not None and c.mean_abs_cte is not None}
        out[t] = pareto_front(pts)
    return out
