"""Compiled C, built once and cached: the MPC's solver and the batched simulation's kernels.

Generated C (`agents.mpc_solvers`' SQP, `mpc_gym.kernels`' physics) is compiled with the system C
compiler (``$CC``, gcc, cc or clang) and cached in a private folder (``$MPC_GYM_CACHE``, else
``$XDG_CACHE_HOME/mpc_gym`` or ``~/.cache/mpc_gym``, mode 0700; see :func:`cache_dir`), one entry
per hash of the source, flags and toolchain, with the SHA-256 of source and library recorded at
build time and checked before every load (a damaged or foreign library is rebuilt). Code
generation and compilation happen in a temporary folder removed on any exit. Without a compiler,
or when it fails, :func:`compile_library` warns once and returns None: callers then use their
uncompiled path.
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
from pathlib import Path
from typing import Sequence

__all__ = ["CACHE_ENV", "cache_location", "cache_dir", "compiler", "compile_library", "load_library", "warn_once"]

_WARNED: set[str] = set()

CACHE_ENV = "MPC_GYM_CACHE"
"""Environment variable naming the folder for compiled libraries."""
MANIFEST = "manifest.json"


def warn_once(key: str, message: str, stacklevel: int = 3) -> None:
    """A RuntimeWarning ``message``, once per process for each ``key``."""
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(message, RuntimeWarning, stacklevel=stacklevel)


def cache_location() -> Path:
    """Where compiled libraries are cached: ``$MPC_GYM_CACHE``, else ``$XDG_CACHE_HOME/mpc_gym``, else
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
    """The private folder for compiled libraries (:func:`cache_location`, created with mode 0700).

    None, with a warning, when it cannot be created or is not private (not owned by you, or
    writable by group or others): libraries are then built in a private temporary folder that is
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
    warn_once(f"cache:{base}", f"mpc_gym: not caching compiled solvers and kernels in {base}: {why}. Building in "
                               f"a private temporary folder instead (deleted afterwards; slower start). Point "
                               f"{CACHE_ENV} at a folder you own with mode 0700 to cache them.")
    return None


def compiler() -> str | None:
    """The system C compiler (``$CC``, gcc, cc or clang), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@functools.lru_cache(maxsize=None)
def _toolchain(cc: str) -> str:
    """What else decides the library's bytes: compiler (resolved path and version), CasADi, and the
    machine (``-march=native``: architecture, CPU model and flags)."""
    import casadi as ca  # its version decides the generated code's helpers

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


def _verified_library(entry: Path, name: str, source_sha: str) -> bytes | None:
    """The cached library's bytes if ``entry`` holds the one built from this source (both hashes
    recorded at build time match), else None with a warning saying what was wrong."""
    if not entry.exists():
        return None
    try:
        manifest = json.loads((entry / MANIFEST).read_text())
        lib = (entry / f"{name}.so").read_bytes()
    except (OSError, ValueError) as exc:
        why = f"unreadable ({exc})"
    else:
        if not isinstance(manifest, dict) or manifest.get("source_sha256") != source_sha:
            why = "it was built from other code"
        elif manifest.get("library_sha256") != _sha256(lib):
            why = "the library is damaged or was replaced"
        else:
            return lib
    warnings.warn(f"mpc_gym: the cached library {entry} failed its check ({why}); rebuilding it", RuntimeWarning,
                  stacklevel=4)
    return None


def _install(work: Path, entry: Path, name: str, source_sha: str, lib: bytes) -> None:
    """Move the build folder ``work`` into the cache as ``entry``, atomically (rename), with a manifest
    of both hashes; a damaged entry it replaces is moved aside and deleted first."""
    import casadi as ca

    (work / f"{name}.c").unlink()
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


def compile_library(source: str, name: str, flags: Sequence[str], libs: Sequence[str] = (), *,
                    label: str = "mpc_gym", what: str = "the generated code", fallback: str = "the uncompiled path",
                    quiet: bool = False) -> bytes | None:
    """The shared library built from the C ``source``, from the cache when it verifies, else compiled.

    ``name`` names the files of the entry (``name.c``, ``name.so``); ``flags`` and ``libs`` go to the
    compiler (``-shared -fPIC`` are the caller's to give). The entry's name hashes the source, the
    flags and the toolchain; its manifest records the SHA-256 of source and library, both checked
    before use. None without a C compiler or when it fails: a warning (once, naming ``label``,
    ``what`` and the ``fallback``) unless ``quiet`` (a caller that tries several flag sets).
    """
    cc = compiler()
    if cc is None:
        if not quiet:
            warn_once(f"{label}:no-cc", f"{label}: no C compiler found; using {fallback} (slower)")
        return None
    base = cache_dir()
    if base is not None:
        _sweep(base)
    with tempfile.TemporaryDirectory(prefix=".build-", dir=base) as tmp:
        work = Path(tmp) / "entry"
        work.mkdir(mode=0o700)
        data = source.encode()
        (work / f"{name}.c").write_bytes(data)
        source_sha = _sha256(data)
        key = _sha256("\0".join([source_sha, *flags, *libs, _toolchain(cc)]).encode())[:32]
        entry = base / key if base is not None else None
        lib = _verified_library(entry, name, source_sha) if entry is not None else None
        if lib is not None:
            return lib
        out = work / f"{name}.so"
        proc = subprocess.run([cc, *flags, str(work / f"{name}.c"), "-o", str(out), *libs], capture_output=True,
                              text=True)
        if proc.returncode != 0:
            if not quiet:
                warn_once(f"{label}:cc-fail", f"{label}: compiling {what} failed ({proc.stderr[-300:]}); "
                                              f"using {fallback}")
            return None
        lib = out.read_bytes()
        if entry is not None:
            _install(work, entry, name, source_sha, lib)
        return lib


def load_library(lib: bytes) -> ctypes.CDLL:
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
