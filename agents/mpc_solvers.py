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
    damaged or foreign library is rebuilt). Loaded through ctypes. Without a compiler it warns
    once and uses ``"sqp"``.

Gauss-Newton converges to a KKT point of the true problem (the gradient ``J'r`` is exact; only
the Hessian is approximated), so every variant agrees with IPOPT at convergence.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import os
import platform
import shutil
import stat
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .mpc_model import Problem

__all__ = ["SolveResult", "IpoptSolver", "SQPSolver", "make_solver", "cache_dir", "cache_location", "compiler"]

_WARNED: set[str] = set()


def _warn_once(key: str, message: str) -> None:
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


CACHE_ENV = "MPC_GYM_CACHE"
"""Environment variable naming the folder for compiled solvers."""


def cache_location() -> Path:
    """Where compiled solvers are cached: ``$MPC_GYM_CACHE``, else ``$XDG_CACHE_HOME/mpc_gym``, else
    ``~/.cache/mpc_gym`` (not created or checked here; see :func:`cache_dir`)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "mpc_gym"


def _unsafe(path: Path) -> str | None:
    """Why the folder ``path`` must not hold libraries we load, or None when it is private."""
    st = path.stat()
    if not stat.S_ISDIR(st.st_mode):
        return "it is not a directory"
    if st.st_uid != os.getuid():
        return f"it is owned by uid {st.st_uid}, not by you (uid {os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"it is writable by other users (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def cache_dir() -> Path | None:
    """The private folder for compiled solvers (:func:`cache_location`, created with mode 0700).

    None, with a warning, when it cannot be created or is not private (not owned by you, or
    writable by group or others): solvers are then built in a private temporary folder that is
    deleted afterwards. A shared temporary directory is never used as the cache.
    """
    base = cache_location()
    try:
        base.mkdir(mode=0o700, parents=True, exist_ok=True)
        why = _unsafe(base)
    except OSError as exc:
        why = f"it cannot be created ({exc.strerror or exc})"
    if why is None:
        return base
    _warn_once(f"cache:{base}", f"agents.mpc: not caching compiled solvers in {base}: {why}. Building in a private "
                                f"temporary folder instead (deleted afterwards; slower start). Point {CACHE_ENV} at a "
                                "folder you own with mode 0700 to cache them.")
    return None


def compiler() -> str | None:
    """The system C compiler (``$CC``, gcc, cc or clang), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and shutil.which(name):
            return name
    return None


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


LIBRARY = "mpc_sqp.so"
MANIFEST = "manifest.json"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@functools.lru_cache(maxsize=None)
def _toolchain(cc: str) -> str:
    """What else decides the library's bytes: compiler (resolved path and version), CasADi, and the
    machine (``-march=native``: architecture, CPU model and flags)."""
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        version = ""
    cpu = ""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = "\n".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags"))}))
    except OSError:
        pass
    return "\n".join([str(shutil.which(cc)), version, ca.__version__, platform.machine(), cpu])


def _compile_flags(qp_solver: str) -> tuple[list[str], list[str]]:
    """C compiler flags and libraries for the generated SQP."""
    casadi_dir = Path(ca.__file__).parent
    flags = ["-O3", "-fPIC", "-shared", "-march=native", "-fno-math-errno"]
    libs: list[str] = []
    if qp_solver == "daqp":
        flags += ["-I" + str(casadi_dir / "include")]
        libs = [str(casadi_dir / "libdaqpstat.a"), "-lm"]
    return flags, libs


def _verified_library(entry: Path, source_sha: str) -> bytes | None:
    """The cached library's bytes if ``entry`` holds the one built from this source (both hashes
    recorded at build time match), else None with a warning saying what was wrong."""
    if not entry.exists():
        return None
    try:
        manifest = json.loads((entry / MANIFEST).read_text())
        lib = (entry / LIBRARY).read_bytes()
    except (OSError, ValueError) as exc:
        why = f"unreadable ({exc})"
    else:
        if not isinstance(manifest, dict) or manifest.get("source_sha256") != source_sha:
            why = "it was built from other code"
        elif manifest.get("library_sha256") != _sha256(lib):
            why = "the library is damaged or was replaced"
        else:
            return lib
    warnings.warn(f"agents.mpc: the cached solver {entry} failed its check ({why}); rebuilding it", RuntimeWarning,
                  stacklevel=4)
    return None


def _build_library(qp_solver: str, cc: str, work: Path) -> bytes | None:
    """Compile ``work/mpc_sqp.c`` in the folder ``work``; the library's bytes, or None if the compiler fails."""
    flags, libs = _compile_flags(qp_solver)
    out = work / LIBRARY
    proc = subprocess.run([cc, *flags, str(work / "mpc_sqp.c"), "-o", str(out), *libs], capture_output=True, text=True)
    if proc.returncode != 0:
        _warn_once("cc-fail", f"agents.mpc: compiling the SQP failed ({proc.stderr[-300:]}); using the uncompiled SQP")
        return None
    return out.read_bytes()


def _install(work: Path, entry: Path, source_sha: str, lib: bytes) -> None:
    """Move the build folder ``work`` into the cache as ``entry``, atomically (rename), with a manifest
    of both hashes; a damaged entry it replaces is moved aside and deleted first."""
    (work / "mpc_sqp.c").unlink()
    manifest = {"source_sha256": source_sha, "library_sha256": _sha256(lib), "casadi": ca.__version__}
    (work / MANIFEST).write_text(json.dumps(manifest, indent=1))
    if entry.exists():
        trash = Path(tempfile.mkdtemp(prefix=".trash-", dir=entry.parent))
        os.replace(entry, trash / "old")
        shutil.rmtree(trash, ignore_errors=True)
    try:
        os.rename(work, entry)
    except OSError:
        pass  # another process installed it meanwhile: ours is loaded from memory anyway


def _sweep(base: Path, age: float = 3600.0) -> None:
    """Delete build, trash and load leftovers older than ``age`` s in the cache ``base`` (a process
    killed by SIGKILL/SIGTERM cannot clean up after itself; any other exit does)."""
    now = time.time()
    for path in base.glob(".*-*"):
        try:
            if path.name.startswith((".build-", ".trash-", ".load-")) and now - path.lstat().st_mtime > age:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        except OSError:
            pass


def _compile(fun: ca.Function, qp_solver: str) -> bytes | None:
    """The compiled library of ``fun``, from the cache when it verifies, else built (and cached).

    The cache entry's name hashes the generated C, the flags and the toolchain (:func:`_toolchain`);
    its manifest records the SHA-256 of the source and of the library, both checked before use.
    Code generation and compilation happen in a temporary folder (inside the private cache, or a
    private temporary folder when there is none) removed on any exit, interruptions included.
    None without a C compiler or when it fails.
    """
    cc = compiler()
    if cc is None:
        _warn_once("no-cc", "agents.mpc: no C compiler found; using the uncompiled SQP (slower)")
        return None
    base = cache_dir()
    if base is not None:
        _sweep(base)
    with tempfile.TemporaryDirectory(prefix=".build-", dir=base) as tmp:
        work = Path(tmp) / "entry"
        work.mkdir(mode=0o700)
        cg = ca.CodeGenerator("mpc_sqp.c", {"with_header": False})
        cg.add(fun)
        cg.generate(str(work) + os.sep)
        source = (work / "mpc_sqp.c").read_bytes()
        flags, libs = _compile_flags(qp_solver)
        source_sha = _sha256(source)
        key = _sha256("\0".join([source_sha, *flags, *libs, _toolchain(cc)]).encode())[:32]
        entry = base / key if base is not None else None
        lib = _verified_library(entry, source_sha) if entry is not None else None
        if lib is not None:
            return lib
        lib = _build_library(qp_solver, cc, work)
        if lib is not None and entry is not None:
            _install(work, entry, source_sha, lib)
        return lib


def _load(lib: bytes) -> ctypes.CDLL:
    """Load the library ``lib`` (verified bytes) from a private file of its own, deleted once loaded.

    A file of its own: later changes to the cache (a rebuild, damage) never touch the mapped copy
    (no SIGBUS), and ``dlopen`` cannot hand back an older library loaded under the same name.
    """
    fd, name = tempfile.mkstemp(suffix=".so", prefix=".load-", dir=cache_dir())
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(lib)
        return ctypes.CDLL(name)
    finally:
        os.unlink(name)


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
                self._c = _CtypesCall(_load(lib), "mpc_sqp", n_in, n_out)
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
