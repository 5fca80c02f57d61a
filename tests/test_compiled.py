"""The compiled hot path's build: cached by content hash, and interpreted (with one warning) without a compiler."""

import warnings

import casadi as ca
import numpy as np
import pytest

from planner import compiled


def functions(scale=2.0):
    x = ca.SX.sym("x", 3)
    return [ca.Function("f_scaled", [x], [scale * ca.sin(x)]), ca.Function("g_sum", [x], [ca.sum1(x)])]


def evaluate(built):
    return [np.asarray(built["f_scaled"](np.arange(3.0))).ravel(), float(built["g_sum"](np.arange(3.0)))]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiled, "_warned_no_compiler", False)
    return tmp_path


def test_a_second_build_loads_the_cached_library(cache):
    first, info1 = compiled.compile_functions(functions(), "t")
    second, info2 = compiled.compile_functions(functions(), "t")
    assert info1["compiled"] and not info1["cached"] and info1["seconds"] > 0
    assert info2["compiled"] and info2["cached"] and info2["seconds"] == 0.0
    assert info1["path"] == info2["path"] and len(list(cache.glob("t-*.so"))) == 1
    assert np.array_equal(evaluate(first)[0], evaluate(second)[0])
    assert "External" in str(second["f_scaled"])


def test_different_code_gets_a_different_library(cache):
    _, a = compiled.compile_functions(functions(2.0), "t")
    _, b = compiled.compile_functions(functions(3.0), "t")
    assert a["path"] != b["path"] and len(list(cache.glob("t-*.so"))) == 2


def test_without_a_compiler_it_warns_once_and_computes_the_same(cache, monkeypatch):
    reference, _ = compiled.compile_functions(functions(), "t")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    fresh = cache / "empty"
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(fresh))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built, info = compiled.compile_functions(functions(), "t")
        compiled.compile_functions(functions(3.0), "t")
    assert not info["compiled"]
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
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


def test_fastcall_binds_buffers_without_copies():
    f = functions()[0]
    x, y = np.arange(3.0), np.zeros(3)
    call = compiled.FastCall(f, [x], [y])
    call()
    np.testing.assert_allclose(y, 2 * np.sin(np.arange(3.0)))
    x[:] = 1.0  # the caller writes its array; the next call sees it
    call()
    np.testing.assert_allclose(y, 2 * np.sin(1.0))
    with pytest.raises(TypeError):
        compiled.FastCall(f, [np.arange(3)], [y])  # int64: not a float64 buffer
