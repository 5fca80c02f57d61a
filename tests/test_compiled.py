"""The compiled hot path's build and binder.

The build: cached by a key of source, CPU and compiler, and indexed by a key of
its inputs (loaded without building its graphs); interpreted (with one
warning) without a compiler; a private temporary directory (with one warning)
when the cache cannot be written; the slow-build notice; temporary files
removed after SIGINT / SIGTERM, and after SIGKILL by the next build.
The binder: by name, with full shapes.
"""

import errno
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ciddp.planner import compiled
from samples import default_sigint

REPO = Path(__file__).resolve().parent.parent


def functions(scale=2.0):
    x = ca.SX.sym("x", 3)
    return [ca.Function("f_scaled", [x], [scale * ca.sin(x)], ["x"], ["y"]),
            ca.Function("g_sum", [x], [ca.sum1(x)], ["x"], ["s"])]


def evaluate(built):
    return [np.asarray(built["f_scaled"](np.arange(3.0))).ravel(), float(built["g_sum"](np.arange(3.0)))]


EXPECTED = 2 * np.sin(np.arange(3.0))


@pytest.fixture(autouse=True)
def fresh_process_state(monkeypatch):
    """Each test as a fresh process: no warning given yet, no private cache made yet."""
    monkeypatch.setattr(compiled, "_warned", set())
    monkeypatch.setattr(compiled, "_private_root", None)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(tmp_path))
    return tmp_path


def runtime_warnings(caught):
    return [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


# ------------------------------------------------------------------ the cache
def test_a_second_build_loads_the_cached_library(cache):
    first, info1 = compiled.compile_functions(functions(), "t")
    second, info2 = compiled.compile_functions(functions(), "t")
    assert info1["compiled"] and not info1["cached"] and info1["seconds"] > 0 and info1["persistent"]
    assert info2["compiled"] and info2["cached"] and info2["seconds"] == 0.0
    assert info1["path"] == info2["path"] and len(list(cache.glob("t-*.so"))) == 1
    assert np.array_equal(evaluate(first)[0], evaluate(second)[0])
    assert "External" in str(second["f_scaled"])
    assert not list(cache.glob(compiled.BUILD_PREFIX + "*")), "the build directory is removed"


def test_different_code_gets_a_different_library(cache):
    _, a = compiled.compile_functions(functions(2.0), "t")
    _, b = compiled.compile_functions(functions(3.0), "t")
    assert a["path"] != b["path"] and len(list(cache.glob("t-*.so"))) == 2


def test_another_cpu_or_compiler_never_loads_this_library(cache, monkeypatch):
    """A -march=native library is named by the CPU and the compiler that built it."""
    _, here = compiled.compile_functions(functions(), "t")
    monkeypatch.setattr(compiled, "cpu_identity", lambda: "Some Other CPU | avx512f sse2")
    _, other_cpu = compiled.compile_functions(functions(), "t")
    assert not other_cpu["cached"] and other_cpu["path"] != here["path"]
    monkeypatch.undo()
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(cache))
    monkeypatch.setattr(compiled, "_warned", set())

    # a compiler whose `cc --version` says something else (it compiles with the real one)
    real = compiled.find_compiler()
    wrapper = cache / "other-cc"
    wrapper.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then echo "othercc 99.1"; exit 0; fi\n'
                       f'exec {real} "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    assert compiled.compiler_version(str(wrapper)) == "othercc 99.1"
    _, other_cc = compiled.compile_functions(functions(), "t")
    assert not other_cc["cached"] and other_cc["path"] not in (here["path"], other_cpu["path"])
    # What the numbers' last bits depend on is named: the compiler, its optimisation flags, the CPU.
    assert other_cc["build"] == f"othercc 99.1 -O3 -march=native on {compiled.cpu_model()}"
    assert other_cpu["build"].endswith(" on Some Other CPU") and here["build"] != other_cc["build"]
    assert compiled.compiler_version(real) == subprocess.run([real, "--version"], capture_output=True,
                                                             text=True).stdout.splitlines()[0].strip()


def test_cpu_identity_names_the_model_and_its_flags():
    identity = compiled.cpu_identity()
    model, _, flags = identity.partition(" | ")
    assert model
    if Path("/proc/cpuinfo").exists() and "flags" in Path("/proc/cpuinfo").read_text():
        assert flags and flags == " ".join(sorted(flags.split()))


# ------------------------------------------------------------------ the index by inputs
def test_a_library_indexed_by_its_inputs_loads_without_its_graphs(cache):
    key = compiled.inputs_key("the graphs of functions()")
    built, info = compiled.compile_functions(functions(), "t", inputs=key)
    assert not info["by_inputs"] and len(list(cache.glob("t-*.index"))) == 1
    loaded, loaded_info = compiled.load_by_inputs("t", key)
    assert loaded_info["by_inputs"] and loaded_info["cached"] and loaded_info["path"] == info["path"]
    assert sorted(loaded) == ["f_scaled", "g_sum"] and "External" in str(loaded["g_sum"])
    assert np.array_equal(evaluate(loaded)[0], EXPECTED) and evaluate(loaded)[1] == 3.0
    assert compiled.load_by_inputs("t", compiled.inputs_key("other graphs")) is None
    assert compiled.load_by_inputs("other_tag", key) is None


def test_a_stale_or_unreadable_index_is_a_miss(cache):
    key = compiled.inputs_key("the graphs of functions()")
    compiled.compile_functions(functions(), "t", inputs=key)
    index = next(cache.glob("t-*.index"))
    good = index.read_text()
    for text in ["{not json", '{"library": "t.so"}', '["a list"]',
                 good.replace('"t-', '"../t-'), good.replace('"f_scaled"', '"no_such_function"')]:
        index.write_text(text)
        assert compiled.load_by_inputs("t", key) is None, text
    index.write_text(good)
    next(cache.glob("t-*.so")).unlink()
    assert compiled.load_by_inputs("t", key) is None


def test_the_index_key_names_the_planner_source_casadi_and_the_cpu(cache, monkeypatch):
    key = compiled.inputs_key("graphs")
    assert compiled.inputs_key("graphs") == key and compiled.inputs_key("graphs", "more") != key
    monkeypatch.setattr(compiled, "planner_source_digest", lambda: "an edited planner")
    assert compiled.inputs_key("graphs") != key
    monkeypatch.undo()
    monkeypatch.setattr(compiled, "cpu_identity", lambda: "Some Other CPU | avx")
    assert compiled.inputs_key("graphs") != key
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert compiled.inputs_key("graphs") is None


def test_interpreted_or_private_builds_are_not_indexed(cache, monkeypatch, tmp_path):
    key = compiled.inputs_key("graphs")
    monkeypatch.setenv("CIDDP_INTERPRETED", "1")
    compiled.compile_functions(functions(), "t", inputs=key)
    assert not list(cache.glob("t-*.index")) and compiled.load_by_inputs("t", key) is None
    monkeypatch.delenv("CIDDP_INTERPRETED")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(blocker))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, info = compiled.compile_functions(functions(), "t", inputs=key)
    assert not info["persistent"] and compiled.load_by_inputs("t", key) is None


# ------------------------------------------------------------------ no compiler
def test_without_a_compiler_it_warns_once_and_computes_the_same(cache, monkeypatch):
    reference, _ = compiled.compile_functions(functions(), "t")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    fresh = cache / "empty"
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(fresh))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built, info = compiled.compile_functions(functions(), "t")
        compiled.compile_functions(functions(3.0), "t")
    assert not info["compiled"] and info["build"] == compiled.INTERPRETED_BUILD
    messages = runtime_warnings(caught)
    assert len(messages) == 1 and "no C compiler" in messages[0] and "/nonexistent/cc" in messages[0]
    assert "External" not in str(built["f_scaled"])
    np.testing.assert_allclose(evaluate(built)[0], evaluate(reference)[0], rtol=0, atol=1e-15)
    assert not fresh.exists() or not list(fresh.glob("*.so"))


def test_a_failing_compiler_falls_back_too(cache, monkeypatch, tmp_path):
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    with pytest.warns(RuntimeWarning, match="internal error"):
        built, info = compiled.compile_functions(functions(), "t")
    assert not info["compiled"] and evaluate(built)[1] == 3.0
    assert not list(tmp_path.glob(compiled.BUILD_PREFIX + "*"))


def test_a_compiler_failing_without_a_word_is_named_by_its_exit_code(cache, monkeypatch):
    monkeypatch.setenv("CC", "/bin/false")
    compiled._warned.clear()
    with pytest.warns(RuntimeWarning, match="/bin/false failed: exit code 1, no message"):
        compiled.compile_functions(functions(), "silent")


# ------------------------------------------------------------------ a cache that cannot be written
def deny_writes_inside(directory: Path, monkeypatch) -> None:
    """Make `directory` read-only. As root, who writes anyway, the kernel's
    check is emulated: creating anything inside it fails with EACCES."""
    directory.chmod(0o555)
    if not os.access(directory, os.W_OK):
        return
    real_mkdir, real_open = os.mkdir, os.open
    root = directory.resolve()

    def inside(path) -> bool:
        p = Path(os.fsdecode(path)).absolute()
        return p != root and root in p.parents

    def mkdir(path, mode=0o777, *, dir_fd=None):
        if inside(path):
            raise PermissionError(errno.EACCES, "Permission denied", os.fsdecode(path))
        return real_mkdir(path, mode) if dir_fd is None else real_mkdir(path, mode, dir_fd=dir_fd)

    def open_(path, flags, mode=0o777, *, dir_fd=None):
        if inside(path) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise PermissionError(errno.EACCES, "Permission denied", os.fsdecode(path))
        return real_open(path, flags, mode) if dir_fd is None else real_open(path, flags, mode, dir_fd=dir_fd)

    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setattr(os, "open", open_)


def compile_twice_expecting_one_warning(expected_in_message: str):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built, info = compiled.compile_functions(functions(), "t")
        again, info2 = compiled.compile_functions(functions(3.0), "t")  # another build, no second warning
    messages = runtime_warnings(caught)
    assert len(messages) == 1, messages
    assert "\n" not in messages[0] and expected_in_message in messages[0] and "private temporary" in messages[0]
    assert info["compiled"] and not info["persistent"] and not info2["persistent"]
    assert "External" in str(built["f_scaled"])
    np.testing.assert_allclose(evaluate(built)[0], EXPECTED, rtol=1e-15)
    np.testing.assert_allclose(evaluate(again)[0], 1.5 * EXPECTED, rtol=1e-15)
    private = Path(info["path"]).parent
    assert private == compiled._private_root and Path(tempfile.gettempdir()) in private.parents
    # the same library again in this process: found in the private directory, not compiled again
    _, info3 = compiled.compile_functions(functions(), "t")
    assert info3["cached"] and not info3["persistent"] and info3["path"] == info["path"]
    return info


def test_a_read_only_empty_cache_dir_compiles_privately(tmp_path, monkeypatch):
    ro = tmp_path / "read-only"
    ro.mkdir()
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(ro))
    deny_writes_inside(ro, monkeypatch)
    compile_twice_expecting_one_warning(str(ro))
    monkeypatch.undo()
    assert list(ro.iterdir()) == []


def test_a_cache_dir_that_is_a_file_compiles_privately(tmp_path, monkeypatch):
    a_file = tmp_path / "cache.txt"
    a_file.write_text("not a directory")
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(a_file))
    compile_twice_expecting_one_warning(str(a_file))
    assert a_file.read_text() == "not a directory"


def test_a_read_only_home_compiles_privately(tmp_path, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.delenv("CIDDP_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", str(home))
    deny_writes_inside(home, monkeypatch)
    compile_twice_expecting_one_warning(str(home / ".cache" / "ciddp"))
    monkeypatch.undo()
    assert list(home.iterdir()) == []


def test_an_empty_home_never_puts_the_cache_at_the_root(monkeypatch):
    monkeypatch.delenv("CIDDP_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", "")
    assert compiled.cache_dir() is None
    existed = Path("/.cache/ciddp").exists()
    compile_twice_expecting_one_warning("HOME is empty")
    assert Path("/.cache/ciddp").exists() == existed


def test_the_private_cache_is_removed_at_exit(tmp_path):
    code = textwrap.dedent("""
        import warnings; warnings.simplefilter("ignore")
        import casadi as ca
        from ciddp.planner import compiled
        x = ca.SX.sym("x")
        built, info = compiled.compile_functions([ca.Function("f", [x], [2 * x], ["x"], ["y"])], "t")
        assert not info["persistent"]
        print(info["path"])
    """)
    env = {**os.environ, "CIDDP_CACHE_DIR": str(tmp_path / "x"), "PYTHONPATH": str(REPO)}
    (tmp_path / "x").write_text("a file")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    library = Path(proc.stdout.strip())
    assert library.name.startswith("t-") and not library.parent.exists()


# ------------------------------------------------------------------ slow builds, interrupted builds
def slow_compiler(tmp_path: Path, seconds: float) -> Path:
    """A compiler that waits, then compiles with the real one."""
    real = compiled.find_compiler()
    script = tmp_path / "slow-cc"
    script.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then exec {real} --version; fi\n'
                      f'sleep {seconds}\nexec {real} "$@"\n')
    script.chmod(0o755)
    return script


def test_a_slow_build_says_so_once(cache, monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("CC", str(slow_compiler(tmp_path, 1.5)))
    compiled.compile_functions(functions(), "slowtag")
    assert capsys.readouterr().err.count("ciddp: compiling slowtag ...") == 1
    compiled.compile_functions(functions(), "slowtag")  # cached: quick and quiet
    assert capsys.readouterr().err == ""


def test_a_quick_build_is_quiet(cache, capsys, monkeypatch):
    # A build quicker than SLOW_BUILD_S prints nothing (the threshold raised so a loaded machine cannot
    # make this build count as slow).
    monkeypatch.setattr(compiled, "SLOW_BUILD_S", 60.0)
    x = ca.SX.sym("x")
    compiled.compile_functions([ca.Function("tiny", [x], [x + 1], ["x"], ["y"])], "quick")
    assert "compiling" not in capsys.readouterr().err


BUILD_IN_CHILD = textwrap.dedent("""
    import sys, casadi as ca
    from ciddp.planner import compiled
    x = ca.SX.sym("x", 3)
    compiled.compile_functions([ca.Function("f", [x], [2 * ca.sin(x)], ["x"], ["y"])], "child")
    print("finished")
""")


def start_slow_build(cache: Path, tmp_path: Path) -> subprocess.Popen:
    hang = tmp_path / "hanging-cc"
    real = compiled.find_compiler()
    hang.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then exec {real} --version; fi\nexec sleep 60\n')
    hang.chmod(0o755)
    env = {**os.environ, "CIDDP_CACHE_DIR": str(cache), "CC": str(hang), "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-c", BUILD_IN_CHILD], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    deadline = time.monotonic() + 60
    while not list(cache.glob(compiled.BUILD_PREFIX + "*/*.c")):
        assert child.poll() is None and time.monotonic() < deadline, "the build never started"
        time.sleep(0.05)
    return child


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_build_removes_its_files(tmp_path, signum):
    cache = tmp_path / "cache"
    cache.mkdir()
    child = start_slow_build(cache, tmp_path)
    child.send_signal(signum)
    _, err = child.communicate(timeout=30)
    assert child.returncode != 0 and "finished" not in err
    assert list(cache.iterdir()) == [], "no build directory, no library"
    if signum == signal.SIGTERM:
        assert child.returncode == -signal.SIGTERM, "SIGTERM still ends the process as SIGTERM"


def test_a_killed_build_is_cleaned_up_by_the_next(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cache.mkdir()
    child = start_slow_build(cache, tmp_path)
    child.kill()
    child.wait(timeout=30)
    left = list(cache.glob(compiled.BUILD_PREFIX + "*"))
    assert len(left) == 1, "SIGKILL leaves its build directory behind"
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(cache))
    _, info = compiled.compile_functions(functions(), "t")
    assert info["compiled"] and not left[0].exists()
    assert [p.name for p in cache.iterdir()] == [Path(info["path"]).name]


def test_a_live_build_directory_is_left_alone(tmp_path):
    live = compiled._make_build_dir(tmp_path)  # this process: alive
    assert compiled.remove_stale_builds(tmp_path) == [] and live.exists()
    old = tmp_path / f"{compiled.BUILD_PREFIX}otherhost-1-abc"
    old.mkdir()
    os.utime(old, (time.time() - 2 * compiled.STALE_BUILD_S,) * 2)
    assert compiled.remove_stale_builds(tmp_path) == [old] and not old.exists() and live.exists()


# ------------------------------------------------------------------ the binder
def test_fastcall_binds_buffers_without_copies():
    f = functions()[0]
    x, y = np.arange(3.0), np.zeros(3)
    call = compiled.FastCall(f, {"x": x}, {"y": y})
    call()
    np.testing.assert_allclose(y, 2 * np.sin(np.arange(3.0)))
    x[:] = 1.0  # the caller writes its array; the next call sees it
    call()
    np.testing.assert_allclose(y, 2 * np.sin(1.0))
    with pytest.raises(TypeError):
        compiled.FastCall(f, {"x": np.arange(3)}, {"y": y})  # int64: not a float64 buffer


def two_same_shaped_arguments():
    a, b = ca.SX.sym("a", 2), ca.SX.sym("b", 2)
    return ca.Function("difference", [a, b], [a - b, 10 * a + b], ["a", "b"], ["a_minus_b", "ten_a_plus_b"])


def test_fastcall_binds_by_name_whatever_the_order():
    f = two_same_shaped_arguments()
    a, b, diff, mix = np.array([5.0, 7.0]), np.array([1.0, 2.0]), np.zeros(2), np.zeros(2)
    compiled.FastCall(f, {"b": b, "a": a}, {"ten_a_plus_b": mix, "a_minus_b": diff})()
    np.testing.assert_array_equal(diff, [4.0, 5.0])
    np.testing.assert_array_equal(mix, [51.0, 72.0])


def test_fastcall_refuses_missing_unknown_and_misshaped_arguments():
    f = two_same_shaped_arguments()
    two = {"a": np.zeros(2), "b": np.zeros(2)}
    outs = {"a_minus_b": np.zeros(2), "ten_a_plus_b": np.zeros(2)}
    with pytest.raises(ValueError, match="missing"):
        compiled.FastCall(f, {"a": np.zeros(2)}, outs)
    with pytest.raises(ValueError, match="unknown"):
        compiled.FastCall(f, {**two, "c": np.zeros(2)}, outs)
    M = ca.SX.sym("M", 2, 3)
    g = ca.Function("g", [M], [ca.sum2(M)], ["M"], ["rows"])
    compiled.FastCall(g, {"M": np.zeros((3, 2))}, {"rows": np.zeros(2)})  # C-order (3, 2) is CasADi's 2x3
    with pytest.raises(ValueError, match="2x3"):
        compiled.FastCall(g, {"M": np.zeros((2, 3))}, {"rows": np.zeros(2)})  # same size, other shape
    with pytest.raises(ValueError, match="2x3"):
        compiled.FastCall(g, {"M": np.zeros(6)}, {"rows": np.zeros(2)})


def test_casadi_shape_is_the_time_major_layout():
    assert compiled.casadi_shape(()) == (1, 1)
    assert compiled.casadi_shape((4,)) == (4, 1)
    assert compiled.casadi_shape((51, 8)) == (8, 51)          # X[N+1, nx]
    assert compiled.casadi_shape((50, 2, 8)) == (8, 100)      # K[N, nu, nx]: (nx, nu N)
