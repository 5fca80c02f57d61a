"""CasADi functions compiled to C with the system compiler, cached on disk.

``compile_functions`` generates C for a set of CasADi functions, compiles it
with ``cc -O3 -march=native`` into a shared library and returns the compiled
functions. The library is cached under a key made of the C source, the
flags, the CasADi version, this CPU (model and instruction-set flags) and the
compiler's version, so a second process loads it without compiling, and a
``-march=native`` binary built on another CPU (a shared home, a CI cache) is
never loaded here: it could die with SIGILL, which no fallback can catch.

Building the CasADi graphs that the C is generated from takes longer than
loading the library (go2's planner: about 10 s against 0.1 s). So a caller that
can name what the graphs are made from (``inputs``: a hash of the model's
equations, the settings that are compiled in, and this package's planner
source) gets an index entry beside the library, ``<tag>-<inputs>.index``: the
library's name and its functions' names. ``load_by_inputs`` then loads the
library without building anything. The index is only a shortcut to a library
whose own key was checked when it was built; a stale or unreadable entry is a
miss, never an error.

Where it cannot compile it still runs, with one warning line:

- no working compiler: the interpreted functions (the same numbers, slower);
- a cache it cannot write (``$CIDDP_CACHE_DIR`` read-only or a file, a
  read-only or empty ``$HOME``): it compiles into a private temporary
  directory, removed at exit, and compiles again in the next process.

A build that takes more than a second says so on stderr
(``ciddp: compiling <tag> ...``). Its temporary files are removed when it is
interrupted (SIGINT, SIGTERM); those of a killed build (SIGKILL) are removed
by the next build in the same directory.

``FastCall`` wraps a function for the hot path: inputs and outputs are
preallocated float64 numpy arrays, bound by argument name through
``Function.buffer()``, so a call costs well under a microsecond of overhead.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import hashlib
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Mapping
from pathlib import Path

import casadi as ca
import numpy as np

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared", "-lm")  # the hot path's; the compiler's arguments
SLOW_BUILD_S = 1.0          # a build longer than this prints "ciddp: compiling <tag> ..."
STALE_BUILD_S = 3600.0      # a build directory this old is abandoned, whoever made it
BUILD_PREFIX = ".build-"    # build directories inside the cache: .build-<host>-<pid>-<random>
PRIVATE_PREFIX = "ciddp-private-"  # a private cache in the system temporary directory

_warned: set[str] = set()   # the kinds of warning already given in this process
_private_root: Path | None = None


# ---------------------------------------------------------------- where
def cache_dir() -> Path | None:
    """Where compiled libraries live: $CIDDP_CACHE_DIR, else $HOME/.cache/ciddp.

    None when neither names a place: CIDDP_CACHE_DIR unset and HOME unset,
    empty or relative (an empty HOME would otherwise put the cache at /).
    """
    if os.environ.get("CIDDP_CACHE_DIR"):
        return Path(os.environ["CIDDP_CACHE_DIR"])
    home = os.environ.get("HOME", "")
    if not home or not os.path.isabs(home):
        return None
    return Path(home) / ".cache" / "ciddp"


def find_compiler() -> str | None:
    """$CC if it names a program that exists, else cc or gcc on the PATH; None if none."""
    if os.environ.get("CC"):
        return shutil.which(os.environ["CC"])
    return shutil.which("cc") or shutil.which("gcc")


@functools.lru_cache(maxsize=None)
def compiler_version(cc: str) -> str:
    """The first line of ``cc --version`` ("unknown" if it prints none)."""
    try:
        proc = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        lines = proc.stdout.strip().splitlines()
    except (OSError, subprocess.SubprocessError):
        lines = []
    return lines[0].strip() if lines else "unknown"


@functools.lru_cache(maxsize=None)
def cpu_identity() -> str:
    """This CPU's model name and instruction-set flags (what -march=native compiles for)."""
    model = flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and not model:
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:  # x86 / ARM
                    flags = " ".join(sorted(value.split()))
                if model and flags:
                    break
    except OSError:
        pass
    return f"{model or platform.processor() or platform.machine()} | {flags}"


def cpu_model() -> str:
    """This CPU's model name: cpu_identity() without its flags."""
    return cpu_identity().partition(" | ")[0]


def short_hash(parts) -> str:
    """20 hex digits of the SHA-256 of the strings `parts`, one per line: the cache's and the models' keys."""
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:20]


def cache_key(source: str, cc: str, flags: tuple[str, ...]) -> str:
    """The hash naming a library: C source, flags (with the libraries it links), CasADi, CPU and compiler."""
    return short_hash([source, " ".join(flags), ca.__version__, cpu_identity(), compiler_version(cc)])


@functools.lru_cache(maxsize=None)
def planner_source_digest() -> str:
    """A hash of every Python file of ciddp.planner: the code that turns a model into CasADi graphs."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def inputs_key(*parts: str) -> str | None:
    """The index key of a build made from `parts` (the caller's description of its graphs' inputs),
    on this planner source, CasADi, CPU and compiler; None when there is no compiler to key on."""
    cc = find_compiler()
    if cc is None:
        return None
    environment = [planner_source_digest(), " ".join(CFLAGS), ca.__version__, cpu_identity(), compiler_version(cc)]
    return short_hash([*parts, *environment])


def _index_path(tag: str, key: str) -> Path | None:
    cache = cache_dir()
    return None if cache is None else cache / f"{tag}-{key}.index"


def load_by_inputs(tag: str, key: str | None) -> tuple[dict[str, ca.Function], dict] | None:
    """The compiled functions an index entry names, loaded without building their graphs; None on
    a miss (no entry, an unreadable one, its library gone, or CIDDP_INTERPRETED set). info as in
    compile_functions, with "by_inputs": True."""
    path = None if key is None or os.environ.get("CIDDP_INTERPRETED") else _index_path(tag, key)
    if path is None or not _is_file(path):
        return None
    try:
        entry = json.loads(path.read_text())
        so_path = path.parent / entry["library"]
        names = [str(n) for n in entry["functions"]]
        if not _is_file(so_path) or Path(entry["library"]).name != entry["library"]:
            return None
        functions = {name: ca.external(name, str(so_path)) for name in names}
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        return None
    info = {**_new_info(), "compiled": True, "cached": True, "by_inputs": True, "path": str(so_path),
            "build": entry.get("build", "")}
    return functions, info


def _remember_inputs(tag: str, key: str, names: list[str], info: dict) -> None:
    """Write the index entry for a library built or found in the persistent cache (atomically;
    a cache that cannot take it only means the next process builds its graphs again)."""
    path = _index_path(tag, key)
    if path is None or not info["persistent"] or not info["compiled"]:
        return
    entry = {"library": Path(info["path"]).name, "functions": names, "build": info["build"]}
    try:
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(entry))
        os.replace(tmp, path)
    except OSError:
        pass


def generate_source(functions: list[ca.Function], tag: str) -> str:
    gen = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    return gen.dump()


# ---------------------------------------------------------------- warnings
def _warn_once(kind: str, message: str) -> None:
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def build_environment() -> tuple:
    """What besides the functions decides what compile_functions returns: the cache directory,
    $CC and $CIDDP_INTERPRETED (a cache of compiled functions keeps them apart by it)."""
    return str(cache_dir()), os.environ.get("CC"), os.environ.get("CIDDP_INTERPRETED")


INTERPRETED_BUILD = "interpreted CasADi"


def _new_info() -> dict:
    """What compile_library reports before it has done anything (see compile_functions)."""
    return {"compiled": False, "cached": False, "by_inputs": False, "seconds": 0.0, "path": None,
            "persistent": True, "build": INTERPRETED_BUILD}


def build_description(cc: str, flags: tuple[str, ...]) -> str:
    """What made a library, as far as its rounding depends on it: compiler, optimisation flags, CPU."""
    optimisation = " ".join(f for f in flags if f.startswith(("-O", "-march", "-f")) and f != "-fPIC")
    return f"{compiler_version(cc)} {optimisation} on {cpu_model()}"


def _interpreted(functions, info: dict) -> tuple[dict[str, ca.Function], dict]:
    return {f.name(): f for f in functions}, {**info, "compiled": False, "cached": False}


# ---------------------------------------------------------------- temporary build directories
def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _host() -> str:
    return socket.gethostname().replace("-", "_") or "host"


def remove_stale_builds(directory: Path, prefix: str = BUILD_PREFIX) -> list[Path]:
    """Remove the build directories left in `directory` by killed builds; returns them.

    A build directory is stale when its process (on this host) no longer
    runs, or when it is older than STALE_BUILD_S (another host's, or a pid
    reused since).
    """
    removed = []
    try:
        candidates = list(directory.glob(prefix + "*"))
    except OSError:
        return removed
    host = _host()
    for path in candidates:
        parts = path.name[len(prefix):].split("-")
        try:
            age = time.time() - path.stat().st_mtime
            pid = int(parts[1]) if len(parts) >= 3 else -1
        except (OSError, ValueError):
            continue
        dead = len(parts) >= 3 and parts[0] == host and not _process_alive(pid)
        if dead or age > STALE_BUILD_S:
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def _make_build_dir(root: Path) -> Path:
    """A fresh temporary directory inside root, named so a later build can tell if it is stale."""
    return Path(tempfile.mkdtemp(prefix=f"{BUILD_PREFIX}{_host()}-{os.getpid()}-", dir=root))


def _private_cache() -> Path:
    """This process's private cache in the system temporary directory (removed at exit)."""
    global _private_root
    if _private_root is None or not _private_root.is_dir():
        tmp = Path(tempfile.gettempdir())
        remove_stale_builds(tmp, PRIVATE_PREFIX)
        _private_root = Path(tempfile.mkdtemp(prefix=f"{PRIVATE_PREFIX}{_host()}-{os.getpid()}-"))
        atexit.register(shutil.rmtree, _private_root, True)
    return _private_root


class _Terminated(BaseException):
    """SIGTERM during a build (a BaseException, like KeyboardInterrupt)."""


@contextlib.contextmanager
def _unwind_on_sigterm():
    """While building, SIGTERM unwinds the stack like Ctrl-C does (so every
    ``with`` removes its temporary files), then is delivered again to the
    handler that was there before (by default: the process ends)."""
    previous = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is not threading.main_thread() or previous is signal.SIG_IGN:
        yield
        return

    def handler(signum, frame):
        raise _Terminated

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    except _Terminated:
        signal.signal(signal.SIGTERM, previous)
        os.kill(os.getpid(), signal.SIGTERM)
        raise SystemExit(128 + signal.SIGTERM)  # reached only if the previous handler returns
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _announce_if_slow(tag: str):
    """Print "ciddp: compiling <tag> ..." to stderr once the build has taken SLOW_BUILD_S."""
    timer = threading.Timer(SLOW_BUILD_S, lambda: print(f"ciddp: compiling {tag} ...", file=sys.stderr,
                                                        flush=True))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def _build(cc: str, source: str, tag: str, root: Path, so_name: str,
           flags: tuple[str, ...]) -> tuple[Path | None, str | None]:
    """Compile into root/so_name; (path, None) on success, (None, reason) on failure.

    OSError from root itself (cannot create or write it) propagates.
    """
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_builds(root)
    with _unwind_on_sigterm(), _announce_if_slow(tag):
        tmp = _make_build_dir(root)
        try:
            c_file, tmp_so = tmp / f"{tag}.c", tmp / "lib.so"
            c_file.write_text(source)
            try:
                proc = subprocess.run([cc, str(c_file), "-o", str(tmp_so), *flags],
                                      capture_output=True, text=True)
            except OSError as err:
                return None, str(err)
            if proc.returncode != 0:
                said = proc.stderr.strip().splitlines()
                return None, said[-1] if said else f"exit code {proc.returncode}, no message"
            so_path = root / so_name
            os.replace(tmp_so, so_path)  # atomic: a concurrent process sees all or nothing
            return so_path, None
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------- compile
def compile_functions(functions: list[ca.Function], tag: str,
                      inputs: str | None = None) -> tuple[dict[str, ca.Function], dict]:
    """Compile (or load from cache) and return ({name: function}, info).

    inputs: an inputs_key for the functions' graphs; the library is then indexed under it
    for load_by_inputs.

    info: "compiled" (bool), "cached" (loaded without compiling), "seconds"
    (time spent compiling), "path" (the library), "persistent" (False
    when the library lives in a private temporary directory) and "build"
    (build_description, or INTERPRETED_BUILD: what the last bits of the
    numbers depend on).
    """
    if os.environ.get("CIDDP_INTERPRETED"):
        return _interpreted(functions, _new_info())
    path, info = compile_library(generate_source(functions, tag), tag, fallback="running interpreted CasADi")
    if path is None:
        return _interpreted(functions, info)
    if inputs is not None:
        _remember_inputs(tag, inputs, [f.name() for f in functions], info)
    return _load(functions, path), info


def compile_library(source: str, tag: str, *, flags: tuple[str, ...] = CFLAGS,
                    fallback: str) -> tuple[Path | None, dict]:
    """C source compiled into a shared library, or found in the cache: (its path, info).

    flags: the compiler's arguments besides the source and the output (libraries too).
    The path is None when it cannot be compiled: then one warning (once per
    process and kind) says why and what happens instead, ``fallback``
    (e.g. "running interpreted CasADi"). info as in :func:`compile_functions`.
    """
    info = _new_info()
    cc = find_compiler()
    if cc is None:
        wanted = f"CC={os.environ['CC']}" if os.environ.get("CC") else "cc, gcc"
        _warn_once(f"compiler {fallback}", f"{fallback} (slower): no C compiler found ({wanted} not found; "
                                           f"set CC or install gcc)")
        return None, info
    so_name = f"{tag}-{cache_key(source, cc, flags)}.so"
    cache = cache_dir()
    built = {"compiled": True, "build": build_description(cc, flags)}
    if cache is not None and _is_file(cache / so_name):
        info.update(built, cached=True, path=str(cache / so_name))
        return cache / so_name, info

    start = time.perf_counter()
    so_path = failure = None
    try:
        if cache is None:
            raise OSError("no cache directory: CIDDP_CACHE_DIR is unset and HOME is empty or unset")
        so_path, failure = _build(cc, source, tag, cache, so_name, flags)
    except OSError as err:
        where = cache if cache is not None else "(none)"
        reason = err.strerror or str(err)
        try:
            private = _private_cache()
            if _is_file(private / so_name):  # built earlier in this process
                info.update(built, cached=True, persistent=False, path=str(private / so_name))
                return private / so_name, info
            so_path, failure = _build(cc, source, tag, private, so_name, flags)
            _warn_once("cache", f"cannot write the compile cache {where} ({reason}); compiling into a private "
                                f"temporary directory instead, again in every process (set CIDDP_CACHE_DIR to a "
                                f"writable directory to keep the compiled code)")
            info["persistent"] = False
        except OSError as err2:
            _warn_once(f"cache {fallback}", f"{fallback} (slower): cannot write the compile cache {where} "
                                            f"({reason}) nor a temporary directory ({err2.strerror or err2})")
            return None, info
    if failure is not None:
        _warn_once(f"compiler {fallback}", f"{fallback} (slower): {cc} failed: {failure}")
        return None, info
    info.update(built, seconds=time.perf_counter() - start, path=str(so_path))
    return so_path, info


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:  # e.g. a cache directory we may not search
        return False


def _load(functions, so_path: Path) -> dict[str, ca.Function]:
    return {f.name(): ca.external(f.name(), str(so_path)) for f in functions}


# ---------------------------------------------------------------- the hot-path binder
def casadi_shape(shape: tuple[int, ...]) -> tuple[int, int]:
    """The CasADi (rows, cols) whose column-major memory is a C-order array of this shape.

    ``(n,)`` -> (n, 1); ``(a, b)`` -> (b, a); ``(a, b, c)`` -> (c, a b): the
    last axis is a column, the others run along the columns (time-major
    arrays X[N+1, nx] are CasADi's (nx, N+1), K[N, nu, nx] its (nx, nu N)).
    """
    if len(shape) == 0:
        return 1, 1
    return shape[-1], math.prod(shape[:-1])


class FastCall:
    """A CasADi function bound to preallocated numpy buffers, argument by name.

    ``FastCall(f, {"x": x, "u": u}, {"x_next": x_next})`` binds each of f's
    arguments to the array given under its CasADi name (``f.name_in()``,
    ``f.name_out()``; every name must be given, no other). An array may be
    given as a shape, to allocate. Each array must be C-contiguous float64,
    and its shape must be the argument's (``casadi_shape``): two arguments
    of the same size but different shapes cannot be swapped; two of the same
    shape cannot, because they are bound by name. Fill the inputs, call,
    read the outputs; nothing is allocated per call. ``inputs`` and
    ``outputs`` list the bound arrays in the function's argument order.

    (A sequence instead of a mapping binds in order, with the same checks:
    for the few callers of small functions whose arguments differ in shape.)
    """

    def __init__(self, function: ca.Function, inputs, outputs):
        self.function = function
        self.inputs = self._bind(inputs, function.name_in(), function.sparsity_in, "input")
        self.outputs = self._bind(outputs, function.name_out(), function.sparsity_out, "output")
        self._buffer, self._evaluate = function.buffer()
        for i, a in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))

    def _bind(self, given, names: list[str], sparsity, kind: str) -> list[np.ndarray]:
        fname = self.function.name()
        if isinstance(given, Mapping):
            missing, unknown = set(names) - set(given), set(given) - set(names)
            if missing or unknown:
                raise ValueError(f"{fname}: {kind}s {names}; missing {sorted(missing)}, unknown {sorted(unknown)}")
            ordered = [given[name] for name in names]
        else:
            ordered = list(given)
            if len(ordered) != len(names):
                raise ValueError(f"{fname}: {len(names)} {kind}s {names}, got {len(ordered)}")
        bound = []
        for i, (name, spec) in enumerate(zip(names, ordered)):
            array = _array(spec)
            sp = sparsity(i)
            if not sp.is_dense():
                raise ValueError(f"{fname}: {kind} {name!r} is sparse; bind dense arguments only")
            if casadi_shape(array.shape) != (sp.size1(), sp.size2()):
                raise ValueError(f"{fname}: {kind} {name!r} is {sp.size1()}x{sp.size2()}; an array of shape "
                                 f"{array.shape} is {casadi_shape(array.shape)[0]}x{casadi_shape(array.shape)[1]}")
            bound.append(array)
        return bound

    def __call__(self) -> list[np.ndarray]:
        """Evaluate; returns the output arrays (the bound buffers, not copies)."""
        self._evaluate()
        return self.outputs


def _array(spec) -> np.ndarray:
    if isinstance(spec, np.ndarray):
        if spec.dtype != np.float64 or not spec.flags.c_contiguous:
            raise TypeError("buffers must be C-contiguous float64 arrays")
        return spec
    return np.zeros(spec)
