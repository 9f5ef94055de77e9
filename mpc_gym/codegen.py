"""Straight-line C from CasADi expressions, and the compiled loops built from it.

The batched simulation's kernels (`mpc_gym.kernels`: vehicle physics; `mpc_gym.track.kernel`:
spline queries) are not written in C by hand: their arithmetic is a Python function written once
against a math namespace (NumPy for the reference path, CasADi symbols here), printed as C
statements by :func:`c_statements` inside a small loop over the cars. :func:`build` compiles such
a source with vector math where the platform has it (x86-64 glibc's libmvec: sin, cos, atan, ...
four or eight cars at a time), else plainly, through `mpc_gym.native` (cached, verified).
"""

from __future__ import annotations

import ctypes
import math
import platform
from typing import Any, Sequence

from .native import compile_library, load_library, warn_once

__all__ = ["c_statements", "vector_math_declarations", "build"]

_BINARY = {"OP_ADD": "+", "OP_SUB": "-", "OP_MUL": "*", "OP_DIV": "/", "OP_LT": "<", "OP_LE": "<=", "OP_EQ": "==",
           "OP_NE": "!=", "OP_AND": "&&", "OP_OR": "||"}
"""CasADi operations printed as C operators (comparisons and logic give 0.0 or 1.0)."""
_CALLS = {"OP_SIN": "sin", "OP_COS": "cos", "OP_TAN": "tan", "OP_ATAN": "atan", "OP_TANH": "tanh",
          "OP_EXP": "exp", "OP_LOG": "log", "OP_SQRT": "sqrt", "OP_FABS": "fabs", "OP_ATAN2": "atan2",
          "OP_FLOOR": "floor"}
_VECTOR_MATH = ("sin", "cos", "tan", "atan", "tanh", "exp", "log")
"""Functions glibc's libmvec has in vector form (one argument)."""


def c_statements(fun: Any, inputs: Sequence[Sequence[str]], outputs: Sequence[str]) -> tuple[list[str], set[str]]:
    """Straight-line C of the scalar CasADi SX function ``fun``: (statements, math functions called).

    ``inputs[i][j]`` names the C variable holding element j of input i, ``outputs[j]`` the one that
    receives element j of the (only) output. The statements use work variables ``w0..w{sz_w-1}``
    (declared by the caller) in CasADi's evaluation order, so the arithmetic is the model's, operation
    for operation. ``fmax``/``fmin`` are written as comparisons that propagate NaN like NumPy's
    ``maximum``/``minimum`` (and, unlike the C functions, vectorise).
    """
    import casadi as ca

    names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
    lines: list[str] = []
    used: set[str] = set()
    for k in range(fun.n_instructions()):
        op = names[fun.instruction_id(k)]
        i, o = fun.instruction_input(k), fun.instruction_output(k)
        if op == "OP_INPUT":
            lines.append(f"w{o[0]} = {inputs[i[0]][i[1]]};")
        elif op == "OP_OUTPUT":
            lines.append(f"{outputs[o[1]]} = w{i[0]};")
        elif op == "OP_CONST":
            value = float(fun.instruction_constant(k))
            if not math.isfinite(value):
                raise ValueError(f"c_statements: non-finite constant {value} in the model")
            lines.append(f"w{o[0]} = {value!r};")
        elif op in _BINARY:
            lines.append(f"w{o[0]} = w{i[0]} {_BINARY[op]} w{i[1]};")
        elif op == "OP_IF_ELSE_ZERO":
            lines.append(f"w{o[0]} = w{i[0]} ? w{i[1]} : 0.0;")
        elif op == "OP_NOT":
            lines.append(f"w{o[0]} = !w{i[0]};")
        elif op == "OP_NEG":
            lines.append(f"w{o[0]} = -w{i[0]};")
        elif op == "OP_SQ":
            lines.append(f"w{o[0]} = w{i[0]} * w{i[0]};")
        elif op == "OP_TWICE":
            lines.append(f"w{o[0]} = w{i[0]} + w{i[0]};")
        elif op in ("OP_FMAX", "OP_FMIN"):
            cmp = ">=" if op == "OP_FMAX" else "<="
            a, b = f"w{i[0]}", f"w{i[1]}"
            lines.append(f"w{o[0]} = ({a} {cmp} {b} || {a} != {a}) ? {a} : {b};")
        elif op in _CALLS:
            args = ", ".join(f"w{j}" for j in i)
            lines.append(f"w{o[0]} = {_CALLS[op]}({args});")
            used.add(_CALLS[op])
        else:
            raise NotImplementedError(f"c_statements: CasADi operation {op} is not supported; add it to mpc_gym.kernels")
    return lines, used


def vector_math_declarations(used: set[str]) -> str:
    """``#pragma omp declare simd`` declarations of the math functions ``used`` that libmvec has in vector
    form, guarded by ``MPC_GYM_SIMD_MATH`` (defined by :func:`build`'s vector flag set)."""
    decls = "\n".join(f"#pragma omp declare simd notinbranch\nextern double {f}(double) __attribute__((const, nothrow));"
                      for f in sorted(used & set(_VECTOR_MATH)))
    return f"#ifdef MPC_GYM_SIMD_MATH\n{decls}\n#endif"


_COMMON = ["-O3", "-fPIC", "-shared", "-fno-math-errno", "-ffp-contract=off"]
_FLAG_SETS: list[tuple[str, list[str], list[str]]] = [
    # Vector math (x86-64 glibc): the sin/cos builtins must stay calls, or gcc fuses them into one
    # sincos that has no vector form and the loop stays scalar.
    ("simd", [*_COMMON, "-march=native", "-mprefer-vector-width=512", "-fopenmp-simd", "-fno-builtin-sin",
              "-fno-builtin-cos", "-DMPC_GYM_SIMD_MATH"], ["-lmvec", "-lm"]),
    ("scalar", _COMMON, ["-lm"]),
]


def build(source: str, name: str, what: str, fallback: str) -> tuple[ctypes.CDLL | None, str]:
    """Compile and load ``source``: (library, mode) with mode "simd" or "scalar", or (None, "numpy")
    with a warning (once) when no flag set compiles and loads."""
    sets = _FLAG_SETS if platform.machine() in ("x86_64", "AMD64") else _FLAG_SETS[1:]
    for k, (mode, flags, libs) in enumerate(sets):
        lib = compile_library(source, name, flags, libs, label="mpc_gym", what=what, fallback=fallback,
                              quiet=k < len(sets) - 1)
        if lib is None:
            continue
        try:
            return load_library(lib), mode
        except OSError as exc:  # a library that builds but does not load (e.g. no libmvec at run time)
            warn_once(f"load:{name}:{mode}", f"mpc_gym: loading {what} ({mode}) failed ({exc})")
    return None, "numpy"
