"""CasADi functions compiled to C with the system compiler, cached on disk.

``compile_functions`` generates C for a set of CasADi functions, compiles it
with ``cc -O3`` into a shared library named by the hash of the source (so a
second process, or a second run, loads it without compiling) and returns the
compiled functions. Where no compiler works it warns once and returns the
interpreted functions, which compute the same numbers, slower.

``FastCall`` wraps a function for the hot path: inputs and outputs are
preallocated float64 numpy arrays bound once through ``Function.buffer()``,
so a call costs well under a microsecond of overhead.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared")
_warned_no_compiler = False


def cache_dir() -> Path:
    """Where compiled libraries live: $CIDDP_CACHE_DIR, else ~/.cache/ciddp."""
    root = os.environ.get("CIDDP_CACHE_DIR") or Path.home() / ".cache" / "ciddp"
    return Path(root)


def _compiler() -> str | None:
    """$CC if it names a program that exists, else cc or gcc on the PATH; None if none."""
    if os.environ.get("CC"):
        return shutil.which(os.environ["CC"])
    return shutil.which("cc") or shutil.which("gcc")


def _warn_interpreted(reason: str) -> None:
    global _warned_no_compiler
    if not _warned_no_compiler:
        warnings.warn(f"running interpreted CasADi (slower): {reason}", RuntimeWarning, stacklevel=3)
        _warned_no_compiler = True


def library_path(functions: list[ca.Function], tag: str) -> tuple[Path, str]:
    """The cache path for these functions and their C source."""
    gen = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    key = hashlib.sha256("\n".join([source, " ".join(CFLAGS), ca.__version__]).encode()).hexdigest()[:20]
    return cache_dir() / f"{tag}-{key}.so", source


def compile_functions(functions: list[ca.Function], tag: str) -> tuple[dict[str, ca.Function], dict]:
    """Compile (or load from cache) and return ({name: function}, info).

    info has "compiled" (bool), "cached" (bool: loaded without compiling),
    "seconds" (time spent compiling) and "path".
    """
    if os.environ.get("CIDDP_INTERPRETED"):
        return {f.name(): f for f in functions}, {"compiled": False, "cached": False, "seconds": 0.0, "path": None}
    so_path, source = library_path(functions, tag)
    info = {"compiled": True, "cached": so_path.exists(), "seconds": 0.0, "path": str(so_path)}
    if not so_path.exists():
        cc = _compiler()
        if cc is None:
            _warn_interpreted(f"no C compiler found ({'CC=' + os.environ['CC'] if os.environ.get('CC') else 'cc, gcc'}"
                              f" not found; set CC or install gcc)")
            return {f.name(): f for f in functions}, {**info, "compiled": False}
        so_path.parent.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        with tempfile.TemporaryDirectory(dir=so_path.parent) as tmp:
            c_file = Path(tmp) / f"{tag}.c"
            c_file.write_text(source)
            tmp_so = Path(tmp) / "lib.so"
            try:
                proc = subprocess.run([cc, *CFLAGS, str(c_file), "-o", str(tmp_so), "-lm"],
                                      capture_output=True, text=True)
                failure = None if proc.returncode == 0 else (proc.stderr.strip().splitlines() or ["?"])[-1]
            except OSError as err:
                failure = str(err)
            if failure is not None:
                _warn_interpreted(f"{cc} failed: {failure}")
                return {f.name(): f for f in functions}, {**info, "compiled": False}
            os.replace(tmp_so, so_path)  # atomic: a concurrent process sees all or nothing
        info["seconds"] = time.perf_counter() - start
    return {f.name(): ca.external(f.name(), str(so_path)) for f in functions}, info


class FastCall:
    """A CasADi function bound to preallocated numpy buffers.

    ``inputs[i]`` / ``outputs[i]`` are float64 arrays shaped as the caller
    likes (time-major), whose C-order memory matches CasADi's column-major
    layout of the corresponding argument. Fill the inputs, call, read the
    outputs; nothing is allocated per call.
    """

    def __init__(self, function: ca.Function, inputs, outputs):
        """inputs / outputs: for each argument, a shape to allocate or an array to bind."""
        self.function = function
        self.inputs = [_array(a) for a in inputs]
        self.outputs = [_array(a) for a in outputs]
        for i, a in enumerate(self.inputs):
            assert a.size == function.nnz_in(i), (function.name(), "input", i, a.shape, function.size_in(i))
        for i, a in enumerate(self.outputs):
            assert a.size == function.nnz_out(i), (function.name(), "output", i, a.shape, function.size_out(i))
        self._buffer, self._evaluate = function.buffer()
        for i, a in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self):
        """Evaluate; returns the output arrays (the bound buffers, not copies)."""
        self._evaluate()
        return self.outputs


def _array(spec) -> np.ndarray:
    if isinstance(spec, np.ndarray):
        if spec.dtype != np.float64 or not spec.flags.c_contiguous:
            raise TypeError("buffers must be C-contiguous float64 arrays")
        return spec
    return np.zeros(spec)
