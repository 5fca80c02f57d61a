"""The tracking cost's derivatives against central differences of its value.

The soft range penalty pen(x) = w/2 sum (max(0, x - hi)^2 + max(0, lo - x)^2)
is piecewise quadratic: its gradient is continuous and its Hessian jumps at
the bounds, so the points are kept away from the kinks (where a central
difference would straddle them).
"""

import casadi as ca
import numpy as np
import pytest

from ciddp.planner import cost

NX, NU = 4, 2
WEIGHTS = cost.CostWeights(state=(1.0, 2.0, 0.5, 0.1), control=(0.1, 0.01), terminal=(10.0, 3.0, 1.0, 0.5),
                           state_lower=(-1.0, -cost.NO_BOUND, 0.2, -0.5), state_upper=(1.0, 0.5, cost.NO_BOUND, 0.5),
                           range_weight=300.0)
RANGED = cost.bounded_states(WEIGHTS, NX)
H = 1e-5
KINK_MARGIN = 10 * H


@pytest.fixture(scope="module")
def functions():
    x, u, xr = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("x_ref", NX)
    w = ca.DM(WEIGHTS.vector(NX, NU))
    stage = ca.Function("stage", [x, u, xr], list(cost.stage(x, u, xr, w, NX, NU, RANGED)))
    terminal = ca.Function("terminal", [x, xr], list(cost.terminal(x, xr, w, NX, NU, RANGED)))
    return stage, terminal


def points_off_the_kinks(rng, count):
    """States inside, below and above the soft ranges, at least KINK_MARGIN from any bound."""
    lo, hi = np.array(WEIGHTS.state_lower), np.array(WEIGHTS.state_upper)
    points = []
    while len(points) < count:
        x = rng.uniform(-2.0, 2.0, NX)
        if np.all(np.minimum(np.abs(x - lo), np.abs(x - hi)) > KINK_MARGIN):
            points.append(x)
    return points


def central_gradient(f, x):
    return np.array([(f(x + H * e) - f(x - H * e)) / (2 * H) for e in np.eye(len(x))])


def value(f, *args):
    return float(f(*args)[0])


def test_bounded_states_are_the_ones_with_a_finite_bound():
    assert RANGED == (0, 1, 2, 3)
    assert cost.bounded_states(cost.CostWeights(state=(1,) * NX, control=(1,) * NU), NX) == ()


def test_the_penalty_is_active_in_the_test_points(functions):
    """Without this the checks below would test the quadratic terms only."""
    stage, _ = functions
    rng = np.random.default_rng(0)
    lo, hi = np.array(WEIGHTS.state_lower), np.array(WEIGHTS.state_upper)
    outside = [np.any((x < lo) | (x > hi)) for x in points_off_the_kinks(rng, 40)]
    assert 10 < sum(outside) < 40


def test_stage_gradient_and_hessian_match_central_differences(functions):
    stage, _ = functions
    rng = np.random.default_rng(1)
    for x in points_off_the_kinks(rng, 40):
        u, xr = rng.normal(size=NU), rng.normal(size=NX) * 0.3
        _, lx, lu, lxx, luu = (np.asarray(v).ravel() for v in stage(x, u, xr))
        np.testing.assert_allclose(lx, central_gradient(lambda z: value(stage, z, u, xr), x), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(lu, central_gradient(lambda v: value(stage, x, v, xr), u), rtol=1e-6, atol=1e-6)
        # the Hessian is diagonal: central differences of the exact gradient, column by column
        hessian = np.array([(np.asarray(stage(x + H * e, u, xr)[1]).ravel() - np.asarray(stage(x - H * e, u, xr)[1])
                             .ravel()) / (2 * H) for e in np.eye(NX)]).T
        np.testing.assert_allclose(hessian, np.diag(lxx), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(luu, WEIGHTS.control, rtol=0)


def test_terminal_gradient_and_hessian_match_central_differences(functions):
    _, terminal = functions
    rng = np.random.default_rng(2)
    for x in points_off_the_kinks(rng, 40):
        xr = rng.normal(size=NX) * 0.3
        _, lx, lxx = (np.asarray(v).ravel() for v in terminal(x, xr))
        np.testing.assert_allclose(lx, central_gradient(lambda z: value(terminal, z, xr), x), rtol=1e-6, atol=1e-6)
        hessian = np.array([(np.asarray(terminal(x + H * e, xr)[1]).ravel() - np.asarray(terminal(x - H * e, xr)[1])
                             .ravel()) / (2 * H) for e in np.eye(NX)]).T
        np.testing.assert_allclose(hessian, np.diag(lxx), rtol=1e-6, atol=1e-6)


def test_the_penalty_alone_by_hand(functions):
    """One state above its bound by 0.3 and one below by 0.2, everything else on target:
    pen = w/2 (0.3^2 + 0.2^2), grad = w (0.3, -0.2), hess = w on those two."""
    _, terminal = functions
    w = WEIGHTS.range_weight
    x = np.array([1.3, 0.0, 0.0, 0.0])  # x0 above hi = 1
    x[2] = 0.0                          # x2 below lo = 0.2 by 0.2
    xr = x.copy()                       # no tracking term
    l, lx, lxx = (np.asarray(v).ravel() for v in terminal(x, xr))
    assert l[0] == pytest.approx(w / 2 * (0.3 ** 2 + 0.2 ** 2))
    np.testing.assert_allclose(lx, [w * 0.3, 0, -w * 0.2, 0], atol=1e-12)
    np.testing.assert_allclose(lxx, np.array(WEIGHTS.terminal) + [w, 0, w, 0])
