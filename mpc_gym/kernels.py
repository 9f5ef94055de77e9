"""The batched simulation's physics as one compiled loop, generated from `mpc_gym.vehicle`.

`StepKernel` compiles it together with the track queries of `mpc_gym.track.kernel` and the step's
episode arithmetic (``rules``: `mpc_gym.laps.arc_step`, `mpc_gym.env.is_off_track`, `edge_margin`,
`mpc_gym.geometry.wrap_angle` and `mpc_gym.rewards.reward_terms`, evaluated on CasADi symbols like the
plant) into one entry point, ``sim_step``: a whole control period's numbers (physics, projection,
widths, waypoints, progress, off-track test, rewards) in one call from Python.

`PhysicsKernel` advances ``n`` cars by ``substeps`` physics steps in one call. Its C is not
written by hand: the plant's step function (`mpc_gym.vehicle.PLANTS`, the very function the
single env runs in floats and the MPC differentiates) is evaluated once on CasADi symbols, and
the resulting expression graph is printed as straight-line C (`mpc_gym.codegen.c_statements`)
inside a loop over the cars that the compiler vectorises (``#pragma omp simd``; glibc's vector math,
libmvec, evaluates sin/cos/atan four or eight cars at a time). The library is built once and
cached by `mpc_gym.native` (verified before every load). Where no compiler works the kernel
runs the same step function in NumPy (`NUMPY_OPS`), the reference the compiled form is tested
against (1e-9; in practice they differ by a few ulp).

Why this and not numba: the model is already written once against a math namespace and CasADi
is already a dependency, so the C is derived from the one model with no new package; numba would
need the model rewritten in a form it compiles (no namespace objects, no dataclass of parameters),
a JIT warm-up in every process (tests, subprocess envs) or its pickled cache (code loaded from a
data file), and it trails NumPy releases. A NumPy control period of the dynamic plant is ~500
array operations (10 physics steps of ~50); the kernel is one call, vectorised across cars.
"""

from __future__ import annotations

import ctypes
import warnings
from functools import cached_property, lru_cache
from types import SimpleNamespace
from typing import Any, Callable, Sequence

import numpy as np

from .codegen import build, c_statements, vector_math_declarations
from .rewards import RewardWeights
from .track.kernel import CAR_COLUMNS, track_source
from .vehicle import CASADI_OPS, NUMPY_OPS, PLANTS, STATE_NAMES, VehicleParams

__all__ = ["substep", "CAR_INPUTS", "CarParams", "nominal_car", "PhysicsKernel", "StepKernel", "RULE_ROWS"]

CAR_INPUTS: tuple[str, ...] = ("mu", "mass_scale")
"""The per-car inputs of the kernels, rows of their ``car`` array (2, n): tyre-road friction (dimensionless)
and the mass scale (mass and yaw inertia are the nominal car's times it)."""


class CarParams:
    """`VehicleParams` with a car's own friction and mass scale: the plant a randomised car drives.

    ``mu`` (dimensionless) and ``mass_scale`` (mass and yaw inertia are ``base``'s times it, as
    `mpc_gym.scenarios.Scenario.mass_scale` does) may be floats, NumPy arrays (one value per car) or
    CasADi symbols (the kernels' inputs). Every other field is ``base``'s; the derived values (axle loads,
    ``max_lateral_accel``, ...) are `VehicleParams`' own properties evaluated on these fields, so each
    equation stays written once (in `mpc_gym.vehicle`).
    """

    def __init__(self, base: VehicleParams, mu: Any, mass_scale: Any) -> None:
        self.base = base
        self.mu = mu
        self.mass = base.mass * mass_scale
        self.yaw_inertia = base.yaw_inertia * mass_scale

    def __getattr__(self, name: str) -> Any:
        derived = getattr(VehicleParams, name, None)
        if isinstance(derived, cached_property):  # computed from this car's fields, then kept
            value = self.__dict__[name] = derived.func(self)  # type: ignore[arg-type]
            return value
        return getattr(self.__dict__["base"], name)


def substep(plant: str, state: Sequence[Any], steer: Any, throttle: Any, dt: float, p: VehicleParams,
            ops: Any) -> tuple:
    """One physics step (``dt`` s) of ``plant`` with a normalised steering command (fraction of
    ``max_steer``) and throttle in [-1, 1]: what every car of the batched simulation integrates."""
    return PLANTS[plant](state, steer * p.max_steer, throttle, dt, p, ops)


def _physics_source(plant: str, p: VehicleParams, dt: float, per_car: bool) -> str:
    """C of ``physics(n, substeps, state, steer, ..., car)``: ``substeps`` of `substep` for ``n`` cars.

    ``state`` is (d, n) component-major, updated in place; ``steer``/``throttle`` (substeps, n) given
    by pointer and strides; ``car`` (2, n) each car's `CAR_INPUTS` (friction, mass scale: `CarParams`)
    when ``per_car``, else unread: every car is ``p``, whose values the compiler folds into the arithmetic
    (the nominal simulation's kernel, a few percent faster than reading them per car)."""
    import casadi as ca

    d = len(STATE_NAMES[plant])
    x, u, q = ca.SX.sym("x", d), ca.SX.sym("u", 2), ca.SX.sym("q", len(CAR_INPUTS))
    car: Any = CarParams(p, q[0], q[1]) if per_car else p
    out = substep(plant, tuple(x[j] for j in range(d)), u[0], u[1], dt, car, CASADI_OPS)
    fun = ca.Function("substep", [x, u, q], [ca.vertcat(*out)])
    body, used = c_statements(fun, [[f"x{j}" for j in range(d)], ["u0", "u1"], ["q0", "q1"]],
                              [f"y{j}" for j in range(d)])
    load_car = "const double q0 = mu[i], q1 = mass_scale[i];" if per_car else "(void)mu; (void)mass_scale;"
    comps = ", ".join(f"double* restrict s{j}" for j in range(d))
    load = " ".join(f"const double x{j} = s{j}[i];" for j in range(d))
    store = " ".join(f"s{j}[i] = y{j};" for j in range(d))
    work = ", ".join(f"w{j}" for j in range(fun.sz_w()))
    ys = ", ".join(f"y{j}" for j in range(d))
    inner = "\n        ".join(body)
    args = ", ".join(f"state + {j} * n" for j in range(d))
    kind = "per-car friction and mass scale" if per_car else "one car"
    return f"""/* Generated by mpc_gym.kernels from mpc_gym.vehicle ({plant} plant, dt = {dt!r} s, {kind}): do not edit. */
#include <math.h>
{vector_math_declarations(used)}

__attribute__((noinline)) static void substep_all(long n, {comps}, const double* restrict steer, long steer_i,
                                                  const double* restrict throttle, long throttle_i,
                                                  const double* restrict mu, const double* restrict mass_scale) {{
    #pragma omp simd
    for (long i = 0; i < n; ++i) {{
        double {work};
        double {ys};
        {load}
        const double u0 = steer[i * steer_i], u1 = throttle[i * throttle_i];
        {load_car}
        {inner}
        {store}
    }}
}}

/* steer/throttle: element (k, i) at [k * _k + i * _i] (strides in doubles: views need no copy);
   car: (2, n), each car's friction then its mass scale (read by a per-car kernel only). */
void physics(long n, long substeps, double* state, const double* steer, long steer_k, long steer_i,
             const double* throttle, long throttle_k, long throttle_i, const double* car) {{
    for (long k = 0; k < substeps; ++k)
        substep_all(n, {args}, steer + k * steer_k, steer_i, throttle + k * throttle_k, throttle_i, car, car + n);
}}
"""


def nominal_car(vehicle: VehicleParams, n: int) -> np.ndarray:
    """The kernels' ``car`` array (2, n) of ``n`` nominal cars: ``vehicle``'s friction, mass scale 1."""
    car = np.empty((len(CAR_INPUTS), n))
    car[0], car[1] = vehicle.mu, 1.0
    return car


class PhysicsKernel:
    """``substeps`` physics steps of ``n`` cars at once: compiled from the plant, else NumPy.

    ``compiled=False`` (or no working C compiler) runs `substep` with `NUMPY_OPS`. ``mode`` says which
    ran: "simd", "scalar" (compiled without vector math) or "numpy". ``per_car``: every call takes each car's
    friction and mass scale (`CarParams`); without it every car is ``vehicle``.
    """

    def __init__(self, plant: str, vehicle: VehicleParams, dt: float, compiled: bool = True,
                 per_car: bool = False) -> None:
        if plant not in PLANTS:
            raise ValueError(f"unknown plant {plant!r}; choose one of {sorted(PLANTS)}")
        self.plant, self.vehicle, self.dt = plant, vehicle, float(dt)
        self.per_car = bool(per_car)
        self.dim = len(STATE_NAMES[plant])
        self.mode = "numpy"
        self._fn: Callable[..., None] | None = None
        self._unread_car = np.zeros((len(CAR_INPUTS), 0))
        if compiled:
            self._fn, self.mode = _compiled(plant, vehicle, self.dt, self.per_car)

    def __call__(self, state: np.ndarray, steer: np.ndarray, throttle: np.ndarray,
                 car: np.ndarray | None = None) -> np.ndarray:
        """The state (d, n) after ``len(steer)`` physics steps with the commands ``steer``/``throttle``
        (substeps, n; normalised); a new array (``state`` is not modified). ``car`` (2, n): each car's
        friction and mass scale (`CAR_INPUTS`), given exactly when the kernel is ``per_car``."""
        if (car is not None) != self.per_car:
            raise ValueError("PhysicsKernel: pass car (each car's friction and mass scale) exactly when the kernel "
                             f"was built with per_car=True (this one: per_car={self.per_car})")
        if car is not None and np.shape(car) != (len(CAR_INPUTS), state.shape[1]):
            raise ValueError(f"PhysicsKernel: car must have shape ({len(CAR_INPUTS)}, {state.shape[1]}), "
                             f"got {np.shape(car)}")
        if self._fn is None:
            p: Any = self.vehicle if car is None else CarParams(self.vehicle, car[0], car[1])
            s = tuple(state)
            for k in range(steer.shape[0]):
                s = substep(self.plant, s, steer[k], throttle[k], self.dt, p, NUMPY_OPS)
            return np.stack(s)
        out = np.array(state, dtype=np.float64, order="C")
        n = out.shape[1]
        if car is None:  # unread by the nominal kernel: any array of the shape, kept rather than made per call
            if self._unread_car.shape[1] != n:
                self._unread_car = np.zeros((len(CAR_INPUTS), n))
            car = self._unread_car
        else:
            car = np.ascontiguousarray(car, dtype=np.float64)
        steer, throttle = _doubles(steer), _doubles(throttle)
        (sk, si), (tk, ti) = (_strides(steer), _strides(throttle))
        self._fn(n, steer.shape[0], out.ctypes.data, steer.ctypes.data, sk, si, throttle.ctypes.data, tk, ti,
                 car.ctypes.data)
        return out


def _doubles(a: np.ndarray) -> np.ndarray:
    """``a`` as float64 with strides that are whole doubles (a view when it already is one)."""
    a = np.asarray(a)
    if a.dtype != np.float64 or any(st % 8 for st in a.strides):
        a = np.ascontiguousarray(a, dtype=np.float64)
    return a


def _strides(a: np.ndarray) -> tuple[int, int]:
    """The strides of the 2-d float64 array ``a`` in doubles."""
    return a.strides[0] // 8, a.strides[1] // 8


_compiled_cache: dict[tuple[Any, ...], tuple[Callable[..., None] | None, str]] = {}


def _compiled(plant: str, vehicle: VehicleParams, dt: float, per_car: bool) -> tuple[Callable[..., None] | None, str]:
    """The compiled ``physics`` entry point for this plant, car and step, and its mode (built once per process)."""
    key = (plant, vehicle, dt, per_car)
    if key not in _compiled_cache:
        name = f"physics_{plant}" + ("_per_car" if per_car else "")
        lib, mode = build(_physics_source(plant, vehicle, dt, per_car), name, "the physics kernel",
                          "the NumPy physics")
        fn = None
        if lib is not None:
            fn = lib.physics
            long, ptr = ctypes.c_long, ctypes.c_void_p
            fn.argtypes = [long, long, ptr, ptr, long, long, ptr, long, long, ptr]
            fn.restype = None
        _compiled_cache[key] = (fn, mode)
    return _compiled_cache[key]


RULE_ROWS: tuple[str, ...] = ("ds", "off_track", "edge_margin", "epsi")
"""The first rows of `StepKernel`'s episode arithmetic (``rules``, (rows, n)): the arc length driven (m,
`mpc_gym.laps.arc_step`), off the road (1.0/0.0, `mpc_gym.env.is_off_track`), the edge margin (m,
`mpc_gym.env.edge_margin`) and the heading error (rad, `mpc_gym.geometry.wrap_angle`); then one row per
reward term (`mpc_gym.rewards.reward_terms`, in its order) and the reward (their sum, in that order)."""


@lru_cache(maxsize=None)  # one per (weights, car width): the source and the reward names ask for it
def _rules_function(weights: RewardWeights, half_width: float) -> tuple[Any, tuple[str, ...]]:
    """The episode arithmetic of one car's step as a CasADi function of (s_prev, s, n, track heading, psi,
    track length, width left, width right, d_steer, d_throttle), and the names of its reward terms.

    Not retyped: the single env's own functions (`arc_step`, `is_off_track`, `edge_margin`, `wrap_angle`,
    `reward_terms`, ``sum``) evaluated on CasADi symbols, with a road whose widths are the inputs; the weights
    and the half body width (m) are folded in as constants."""
    import casadi as ca

    from .env import edge_margin, is_off_track
    from .geometry import wrap_angle
    from .laps import arc_step
    from .rewards import reward_terms

    v = ca.SX.sym("v", 10)
    s_prev, s, n, head, psi, length, left, right, d_steer, d_throttle = (v[j] for j in range(10))
    road = SimpleNamespace(width_left=lambda _s: left, width_right=lambda _s: right)
    with warnings.catch_warnings():  # CasADi's notice that NumPy functions (np.exp, np.where) met its symbols
        warnings.simplefilter("ignore", FutureWarning)
        ds = arc_step(s_prev, s, length)
        off = is_off_track(road, s, n)
        margin = edge_margin(road, s, n, half_width)
        terms = reward_terms(ds, n, d_steer, d_throttle, off, weights, margin)
        outs = [ds, off, margin, wrap_angle(psi - head), *terms.values(),
                sum(terms.values())]
    return ca.Function("rules", [v], [ca.vertcat(*outs)]), tuple(terms)


def _rules_source(weights: RewardWeights, half_width: float) -> str:
    """C of ``rules(n, ...)``: `_rules_function` for every car, out (rows, n) as `RULE_ROWS`."""
    fun, _ = _rules_function(weights, half_width)
    rows = fun.size1_out(0)
    col = {name: k for k, name in enumerate(CAR_COLUMNS)}
    body, used = c_statements(fun, [[f"v{j}" for j in range(10)]], [f"out[{k} * n + i]" for k in range(rows)])
    work = ", ".join(f"w{j}" for j in range(fun.sz_w()))
    inner = "\n        ".join(body)
    return f"""/* Generated by mpc_gym.kernels from mpc_gym.env, laps, geometry and rewards: do not edit. */
{vector_math_declarations(used)}
static void rules(i64 n, const double* restrict s_prev, const double* restrict proj, const double* restrict state,
                  const double* restrict cars, const double* restrict width, const double* restrict dcmd,
                  double* restrict out) {{
    #pragma omp simd
    for (i64 i = 0; i < n; ++i) {{
        double {work};
        const double v0 = s_prev[i], v1 = proj[i], v2 = proj[n + i], v3 = proj[2 * n + i], v4 = state[2 * n + i];
        const double v5 = cars[{len(CAR_COLUMNS)} * i + {col['length']}], v6 = width[i], v7 = width[n + i];
        const double v8 = dcmd[2 * i], v9 = dcmd[2 * i + 1];
        {inner}
    }}
}}
"""


def _step_source(plant: str, p: VehicleParams, dt: float, per_car: bool, weights: RewardWeights) -> str:
    """C of ``sim_step``: `_physics_source`, `mpc_gym.track.kernel.track_source` and `_rules_source` in one
    library, called in sequence (the glue adds no arithmetic of its own but the projection's warm start)."""
    return f"""{_physics_source(plant, p, dt, per_car)}
{track_source()}
{_rules_source(weights, 0.5 * p.width)}
/* One control period of every car, the numeric part of mpc_gym.vector.BatchedTrackSim.step: the physics
   substeps (each car's friction and mass scale in car, (2, n)) on a copy of state_in (d, n) into state,
   the projection of the new positions warm-started at s_prev + speed * control_dt (proj (11, n) as
   `project`'s out), then the widths (2, n), the waypoints (n, count, 2) at the new s and the episode rules
   (rule (rows, n): `rules`, with the change of the commands since the last step dcmd, (n, 2)). Returns `project`'s
   count of points to redo globally (their widths, waypoints and rules are to be redone too; the rules are
   then not computed), or -1 (nothing after the physics done). */
i64 sim_step(i64 n, i64 d, i64 substeps, const double* restrict state_in, double* restrict state,
             const double* steer, i64 steer_k, i64 steer_i, const double* throttle, i64 throttle_k, i64 throttle_i,
             const double* restrict car, const double* restrict coef, const double* restrict cars,
             const double* restrict wtable, const double* restrict s_prev, double control_dt, i64 max_iter, i64 count,
             double spacing, const double* restrict dcmd, double* restrict guess,
             double* restrict proj, double* restrict width_out, double* restrict wp, double* restrict rule) {{
    for (i64 i = 0; i < d * n; ++i) state[i] = state_in[i];
    physics(n, substeps, state, steer, steer_k, steer_i, throttle, throttle_k, throttle_i, car);
    for (i64 i = 0; i < n; ++i) guess[i] = s_prev[i] + state[3 * n + i] * control_dt;  /* component 3: speed */
    const i64 bad = project(n, coef, cars, state, guess, max_iter, proj);
    if (bad < 0) return bad;
    widths(n, wtable, cars, proj, width_out);
    waypoints(n, count, spacing, coef, cars, proj, wp);
    if (bad == 0) rules(n, s_prev, proj, state, cars, width_out, dcmd, rule);
    return bad;
}}
"""


class StepKernel:
    """The numeric part of a control period of every car in one compiled call (``sim_step``): the
    physics (`PhysicsKernel`'s C), the projection, widths and waypoints (`mpc_gym.track.kernel`'s C) and the
    episode arithmetic of the step (``rules``: progress, off-track test, edge margin, heading error and the
    reward terms, generated from the single env's functions with ``weights`` folded in; `RULE_ROWS`).

    One call instead of four, with one output block per step and no intermediate arrays: at a few
    hundred cars the Python around each call costs as much as its arithmetic. ``available`` is False
    without a working compiler (the simulation then calls the kernels one by one, or NumPy). ``per_car``:
    the physics reads each car's friction and mass scale (`PhysicsKernel`'s ``per_car``).
    """

    def __init__(self, plant: str, vehicle: VehicleParams, dt: float, per_car: bool = False,
                 weights: RewardWeights | None = None) -> None:
        if plant not in PLANTS:
            raise ValueError(f"unknown plant {plant!r}; choose one of {sorted(PLANTS)}")
        weights = RewardWeights() if weights is None else weights
        self.dim = len(STATE_NAMES[plant])
        self.per_car = bool(per_car)
        key = ("step", plant, vehicle, float(dt), self.per_car, weights)
        if key not in _compiled_cache:
            name = f"sim_step_{plant}" + ("_per_car" if per_car else "")
            lib, mode = build(_step_source(plant, vehicle, float(dt), self.per_car, weights), name,
                              "the step kernel", "the kernels one by one")
            fn = None
            if lib is not None:
                fn = lib.sim_step
                i64, ptr, d = ctypes.c_longlong, ctypes.c_void_p, ctypes.c_double
                fn.argtypes = [i64, i64, i64, ptr, ptr, ptr, i64, i64, ptr, i64, i64, ptr, ptr, ptr, ptr, ptr, d,
                               i64, i64, d, ptr, ptr, ptr, ptr, ptr, ptr]
                fn.restype = i64
            _compiled_cache[key] = (fn, mode)
        self._fn, self.mode = _compiled_cache[key]
        self.available = self._fn is not None
        self.reward_names: tuple[str, ...] = _rules_function(weights, 0.5 * vehicle.width)[1]
        """The reward terms' names, in the order of the rule rows after `RULE_ROWS`."""
        self.rule_rows = len(RULE_ROWS) + len(self.reward_names) + 1
        self._last: list[tuple[np.ndarray, int]] = []

    def __call__(self, state: np.ndarray, commands: np.ndarray, car: int, coef: int, cars: int, wtable: int,
                 s_prev: np.ndarray, control_dt: float, max_iter: int, count: int, spacing: float,
                 dcmd: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(bad, new state (d, n), projection (11, n): s, n, heading, bad, ..., widths (2, n), waypoints
        (n, count, 2), rules (rule_rows, n): `RULE_ROWS`, the reward terms, the reward) after ``len(commands)``
        physics steps with the normalised commands ``commands`` (substeps, 2 n): steering of car i in column i,
        throttle in column n + i (`mpc_gym.vector.CommandLine`). ``car`` is the address of each car's friction
        and mass scale ((2, n), `CAR_INPUTS`; read only by a ``per_car`` kernel, else 0 will do); it,
        ``coef``, ``cars``, ``wtable`` and ``dcmd`` (the change of each car's command since the last step, (n, 2),
        for the action-rate term) are addresses (C-contiguous float64 arrays kept alive by the caller).
        ``bad`` > 0: that many points need a global search (their widths and waypoints are to be redone
        after it, and the rules, which are then not computed); -1: a position is not finite.

        The outputs are views of one new block, so an observation may hold them after the next step.
        """
        d, n = state.shape
        # One block: state | projection (11 rows) | widths (2) | waypoints (2 count) | rules | guess (scratch).
        rows = d + 13 + 2 * count + self.rule_rows + 1
        block = np.empty(rows * n)
        base = block.ctypes.data
        wp_end = d + 13 + 2 * count
        at = [base + 8 * n * r for r in (d, d + 11, d + 13, wp_end, rows - 1)]
        commands = _doubles(commands)
        ck, ci = _strides(commands)
        state_in, s_prev = self._address(state), self._address(s_prev)
        steer_at = commands.ctypes.data
        throttle_at = steer_at + 8 * ci * n
        bad = self._fn(n, d, commands.shape[0], state_in, base, steer_at, ck, ci, throttle_at, ck, ci, car, coef, cars,
                       wtable, s_prev, control_dt, max_iter, count, spacing, dcmd, at[4], at[0], at[1], at[2],
                       at[3])
        new_state = block[:d * n].reshape(d, n)
        proj = block[d * n:(d + 11) * n].reshape(11, n)
        # The next step passes this state and s back: their addresses are known.
        self._last = [(new_state, base), (proj[0], at[0])]
        return (bad, new_state, proj, block[(d + 11) * n:(d + 13) * n].reshape(2, n),
                block[(d + 13) * n:wp_end * n].reshape(n, count, 2), block[wp_end * n:(rows - 1) * n].reshape(-1, n))

    def _address(self, a: np.ndarray) -> int:
        """The data address of the C-contiguous float64 array ``a`` (known without asking for the outputs of
        the last call, which the simulation hands back; ``ndarray.ctypes`` costs microseconds)."""
        for kept, address in self._last:
            if kept is a:
                return address
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            raise ValueError("StepKernel: state and s must be C-contiguous float64 arrays")
        return a.ctypes.data
