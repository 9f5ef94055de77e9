"""Solvers for the condensed MPC problem of :mod:`agents.mpc_model`.

Variants (``MPCConfig.solver``):

``"ipopt"``
    CasADi ``nlpsol`` + IPOPT on the same problem (SX expressions): the accuracy baseline, and the
    fallback where no C compiler is available.
``"sqp"``
    Gauss-Newton SQP on the condensed problem, evaluated by CasADi's virtual machine (no
    compiler needed). Each iteration builds the QP ``min 0.5 d'(J'J)d + (J'r)'d`` subject to the
    control bounds and solves it with a small dense QP solver from the
    casadi wheel (``qp_solver``: ``"daqp"`` or ``"qrqp"``).
``"sqp_c"`` (default)
    The very same SQP (all iterations, with an early exit once the step is below ``tol``)
    generated as C by ``casadi.CodeGenerator``, compiled once with the system C compiler and
    cached in a private folder (``$MPC_GYM_CACHE``, else ``$XDG_CACHE_HOME/mpc_gym`` or
    ``~/.cache/mpc_gym``, mode 0700; see :func:`cache_dir`), one entry per hash of the generated C,
    flags and toolchain, with the SHA-256 of source and library checked before every load (a
    damaged or foreign library is rebuilt; `mpc_gym.native`). Loaded through ctypes. Without a compiler it warns
    once and uses ``"sqp"``.

Gauss-Newton converges to a KKT point of the true problem (the gradient ``J'r`` is exact; only
the Hessian is approximated), so every variant agrees with IPOPT at convergence.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from mpc_gym.native import cache_dir, cache_location, compile_library, compiler, load_library

from .mpc_model import Problem

__all__ = ["SolveResult", "IpoptSolver", "SQPSolver", "make_solver", "cache_dir", "cache_location", "compiler"]


@dataclass
class SolveResult:
    """Outcome of one solve: controls ``u`` (N, nu) normalised, ``states`` (N+1, nx) car frame,
    ``iterations``, ``status`` ("ok", "max_iter", "failed"), ``step_norm`` (inf-norm of the last
    SQP step) and ``success`` (usable solution)."""

    u: np.ndarray
    states: np.ndarray
    iterations: int
    status: str
    step_norm: float
    success: bool


def _qp_options(qp_solver: str) -> dict[str, Any]:
    if qp_solver == "qrqp":
        return {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}
    if qp_solver == "daqp":
        return {"error_on_fail": False}
    raise ValueError(f"unknown qp_solver {qp_solver!r}; use 'daqp' or 'qrqp'")


class IpoptSolver:
    """IPOPT on the condensed problem; ``tol`` is IPOPT's (tight by default: the accuracy baseline)."""

    name = "ipopt"

    def __init__(self, problem: Problem, tol: float = 1e-10, max_iter: int = 200) -> None:
        self.problem = problem
        nlp = {"x": problem.u, "p": problem.p, "f": 0.5 * ca.sumsqr(problem.residual)}
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": tol,
            "ipopt.acceptable_tol": tol,
            "ipopt.max_iter": max_iter,
            "ipopt.mu_strategy": "adaptive",
            "error_on_fail": False,
        }
        self._solver = ca.nlpsol("mpc_ipopt", "ipopt", nlp, opts)
        self._states = ca.Function("states", [problem.u, problem.p], [problem.states])
        self._lbu, self._ubu = np.array(problem.lbu), np.array(problem.ubu)

    def solve(self, p: np.ndarray, u_init: np.ndarray) -> SolveResult:
        """Solve for parameters ``p`` from the warm start ``u_init`` (2N,)."""
        sol = self._solver(x0=u_init, p=p, lbx=self._lbu, ubx=self._ubu)
        stats = self._solver.stats()
        u = np.asarray(sol["x"]).ravel()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(u)))
        states = np.asarray(self._states(u, p)).T
        return SolveResult(u.reshape(-1, self.problem.nu), states, int(stats.get("iter_count", 0)),
                           "ok" if ok else str(stats.get("return_status", "failed")), 0.0, ok)


EXPAND_MAX_N = 12
"""Longest horizon (stages) whose QP data (J'J, J'r) are expanded to scalar code (SX) before code
generation. Expanded, the default N = 10 solves 2.3x faster (`benchmarks/mpc_speed.py`: median
0.136 against 0.310 ms, the same 600 lakeside problems) but its C grows as ~N^2.5 (build, gcc
included: 4.4 s at N = 10, 6.5 s and 140 MB at N = 12, 11.5 s at N = 15, 45 s and 1 GB at N = 30);
kept as MX chains of stage sensitivities it grows near-linearly (2.5 s at N = 10, 5.1 s and 99 MB at
N = 30; the C about doubles from N = 13 to 26, 2.6x from 26 to 52 as the sparsity patterns grow as N^2)."""


def build_sqp_function(problem: Problem, qp_solver: str, max_iter: int, tol: float,
                       regularisation: float = 1e-9,
                       line_search: tuple[float, ...] = (0.5, 0.25)) -> ca.Function:
    """The whole SQP as one CasADi function ``(u0, p) -> (u, states, iterations, step_norm)``.

    Each iteration takes the full Gauss-Newton step or, when the objective is lower there, one
    of the shorter steps ``line_search`` (fractions of it): this stops the cycling a full-step
    Gauss-Newton method shows at the kinks of the throttle map and the soft constraints.

    Iterations are unrolled ``max_iter`` times; each is a ``Function.conditional`` that skips the
    QP once the previous step's inf-norm is below ``tol``, so converged solves cost little.
    """
    nu, npar = problem.u.numel(), problem.p.numel()
    # The Jacobian by stage-wise sensitivities and J'J as one sparse product (MX): the generated
    # code grows linearly with N. Short horizons expand it to scalar code (SX), which solves faster
    # but grows as ~N^2.5 (see EXPAND_MAX_N).
    u, p = ca.MX.sym("u", nu), ca.MX.sym("p", npar)
    r, jac = problem.gauss_newton(u, p)
    hess = ca.mtimes(jac.T, jac) + regularisation * ca.MX.eye(nu)
    grad = ca.mtimes(jac.T, r)
    lbu, ubu = ca.DM(problem.lbu), ca.DM(problem.ubu)
    outs = [ca.densify(hess), ca.densify(grad), lbu - u, ubu - u]
    names = ["H", "g", "lbx", "ubx"]
    qp_data = ca.Function("qp_data", [u, p], outs, ["u", "p"], names)
    if nu // problem.nu <= EXPAND_MAX_N:
        qp_data = qp_data.expand()

    qp_struct = {"h": ca.Sparsity.dense(nu, nu), "a": ca.Sparsity.dense(0, nu)}  # box constraints only
    qp = ca.conic("mpc_qp", qp_solver, qp_struct, _qp_options(qp_solver))

    um = ca.MX.sym("u", nu)
    pm = ca.MX.sym("p", npar)
    dn = ca.MX.sym("dn")
    data = qp_data(um, pm)
    args = dict(zip(names, data))
    d = qp(h=args["H"], g=args["g"], lbx=args["lbx"], ubx=args["ubx"])["x"]
    # Globalisation: the best of a few step lengths on the objective (the QP step stays inside
    # the box for every length in (0, 1], so the objective is the merit function).
    f_obj = ca.Function("objective", [problem.u, problem.p], [0.5 * ca.sumsqr(problem.residual)])
    best, f_best = um + d, f_obj(um + d, pm)
    for alpha in line_search:
        cand = um + alpha * d
        f_c = f_obj(cand, pm)
        better = f_c < f_best
        best = ca.if_else(better, cand, best)
        f_best = ca.if_else(better, f_c, f_best)
    step = ca.Function("sqp_step", [um, pm, dn], [best, ca.norm_inf(best - um), ca.MX(1)])
    skip = ca.Function("sqp_skip", [um, pm, dn], [um, dn, ca.MX(0)])
    cond = ca.Function.conditional("sqp_iter", [skip], step)

    u0 = ca.MX.sym("u0", nu)
    pp = ca.MX.sym("p", npar)
    uk, dk, iters = u0, ca.MX(np.inf), ca.MX(0)
    for _ in range(max_iter):
        idx = ca.if_else(dk < tol, 0, 1)
        uk, dk, inc = cond(idx, uk, pp, dk)
        iters = iters + inc
    states_f = ca.Function("states", [problem.u, problem.p], [problem.states])
    return ca.Function("mpc_sqp", [u0, pp], [uk, states_f(uk, pp), iters, dk],
                       ["u0", "p"], ["u", "states", "iterations", "step_norm"])


def _compile_flags(qp_solver: str) -> tuple[list[str], list[str]]:
    """C compiler flags and libraries for the generated SQP."""
    casadi_dir = Path(ca.__file__).parent
    flags = ["-O3", "-fPIC", "-shared", "-march=native", "-fno-math-errno"]
    libs: list[str] = []
    if qp_solver == "daqp":
        flags += ["-I" + str(casadi_dir / "include")]
        libs = [str(casadi_dir / "libdaqpstat.a"), "-lm"]
    return flags, libs


def _compile(fun: ca.Function, qp_solver: str) -> bytes | None:
    """The compiled library of ``fun`` (`mpc_gym.native.compile_library`: cached, verified), or None
    without a C compiler or when it fails."""
    cg = ca.CodeGenerator("mpc_sqp.c", {"with_header": False})
    cg.add(fun)
    flags, libs = _compile_flags(qp_solver)
    return compile_library(cg.dump(), "mpc_sqp", flags, libs, label="agents.mpc", what="the SQP",
                           fallback="the uncompiled SQP")



class _CtypesCall:
    """Call a compiled CasADi function directly through ctypes (a few microseconds of overhead).

    Uses the standard entry points of CasADi-generated code: ``<name>(arg, res, iw, w, mem)``
    and ``<name>_work``.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, n_in: list[int], n_out: list[int]) -> None:
        self._lib = lib
        dbl_p = ctypes.POINTER(ctypes.c_double)
        ll = ctypes.c_longlong
        work = getattr(self._lib, name + "_work")
        work.argtypes = [ctypes.POINTER(ll)] * 4
        work.restype = ctypes.c_int
        sz = [ll() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sz]) != 0:
            raise RuntimeError("casadi work query failed")
        sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sz)
        self._fn = getattr(self._lib, name)
        self._fn.argtypes = [ctypes.POINTER(dbl_p), ctypes.POINTER(dbl_p), ctypes.POINTER(ll), dbl_p, ctypes.c_int]
        self._fn.restype = ctypes.c_int
        for hook in ("incref", "checkout"):
            f = getattr(self._lib, f"{name}_{hook}", None)
            if f is not None:
                f.restype = ctypes.c_int
                f()
        self.inputs = [np.zeros(n) for n in n_in]
        self.outputs = [np.zeros(n) for n in n_out]
        self._arg = (dbl_p * max(sz_arg, len(n_in)))()
        self._res = (dbl_p * max(sz_res, len(n_out)))()
        for i, a in enumerate(self.inputs):
            self._arg[i] = a.ctypes.data_as(dbl_p)
        for i, a in enumerate(self.outputs):
            self._res[i] = a.ctypes.data_as(dbl_p)
        self._iw = (ll * max(sz_iw, 1))()
        self._w = (ctypes.c_double * max(sz_w, 1))()

    def __call__(self) -> int:
        return int(self._fn(self._arg, self._res, self._iw, self._w, 0))


class SQPSolver:
    """Gauss-Newton SQP on the condensed problem, uncompiled (``compiled=False``) or as C."""

    def __init__(self, problem: Problem, qp_solver: str = "daqp", max_iter: int = 15, tol: float = 1e-9,
                 compiled: bool = True, accept_tol: float = 1e-2) -> None:
        self.problem = problem
        self.accept_tol = accept_tol
        self.max_iter = max_iter
        self.tol = tol
        self._n = problem.u.numel() // problem.nu
        self._nx = problem.states.size1()
        self._fun = build_sqp_function(problem, qp_solver, max_iter, tol)
        self.compiled = False
        self._c: _CtypesCall | None = None
        if compiled:
            lib = _compile(self._fun, qp_solver)
            if lib is not None:
                n_in = [problem.u.numel(), problem.p.numel()]
                n_out = [problem.u.numel(), self._nx * (self._n + 1), 1, 1]
                self._c = _CtypesCall(load_library(lib), "mpc_sqp", n_in, n_out)
                self.compiled = True
        self.name = ("sqp_c" if self.compiled else "sqp") + f"/{qp_solver}"

    def solve(self, p: np.ndarray, u_init: np.ndarray) -> SolveResult:
        """Solve for parameters ``p`` from the warm start ``u_init`` (2N,)."""
        if self._c is not None:
            self._c.inputs[0][:] = u_init
            self._c.inputs[1][:] = p
            flag = self._c()
            u, states, it, dn = (o.copy() for o in self._c.outputs)
            if flag != 0:
                return SolveResult(u.reshape(-1, self.problem.nu), states.reshape(-1, self._nx), int(it[0]), "failed", np.inf, False)
        else:
            out = self._fun(u_init, p)
            u = np.asarray(out[0]).ravel()
            states = np.asarray(out[1]).T.ravel()
            it, dn = np.asarray(out[2]).ravel(), np.asarray(out[3]).ravel()
        step_norm = float(dn[0])
        finite = bool(np.all(np.isfinite(u)) and np.all(np.isfinite(states)))
        if not finite:
            status = "failed"
        elif step_norm <= self.tol:
            status = "ok"
        else:
            status = "max_iter"
        # Not converged within max_iter but the last step was small: usable (status "max_iter").
        success = finite and step_norm <= max(self.tol, self.accept_tol)
        return SolveResult(u.reshape(-1, self.problem.nu), states.reshape(-1, self._nx), int(it[0]), status, step_norm, success)


def make_solver(problem: Problem, name: str, qp_solver: str = "daqp", max_iter: int = 15,
                tol: float = 1e-9, accept_tol: float = 1e-2) -> IpoptSolver | SQPSolver:
    """Solver variant ``name`` ("sqp_c", "sqp" or "ipopt") for ``problem``."""
    if name == "ipopt":
        return IpoptSolver(problem)
    if name in ("sqp", "sqp_c"):
        return SQPSolver(problem, qp_solver=qp_solver, max_iter=max_iter, tol=tol, compiled=name == "sqp_c",
                         accept_tol=accept_tol)
    raise ValueError(f"unknown solver {name!r}; use 'sqp_c', 'sqp' or 'ipopt'")
