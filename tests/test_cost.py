"""The tracking cost's derivatives against central differences of its value.

The soft range penalty pen(x) = w/2 sum (max(0, x - hi)^2 + max(0, lo - x)^2)
is piecewise quadratic: its gradient is continuous and its Hessian jumps at
the bounds, so the points are kept away from the kinks (where a central
difference would straddle them).
"""

import dataclasses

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


# ----------------------------------------------------------------------------- the pitch-rate term
ROCK = dataclasses.replace(WEIGHTS, pitch_rate_weight=7.0, pitch_rate_target=3.0)
RATE = 3  # the index of the "pitch rate" in x for these tests (a velocity of a 2-DOF x)


@pytest.fixture(scope="module")
def rocking_stage():
    x, u, xr = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("x_ref", NX)
    w = ca.DM(ROCK.vector(NX, NU, rocking=True))
    return ca.Function("stage", [x, u, xr], list(cost.stage(x, u, xr, w, NX, NU, RANGED, RATE)))


def rock_alone(rate, weight=ROCK.pitch_rate_weight, target=ROCK.pitch_rate_target):
    """(value, d/d rate, exact d2/d rate2) of w_p/2 r^2, r = (rate^2 - W^2) / (2 W), by hand."""
    r = (rate ** 2 - target ** 2) / (2 * target)
    return 0.5 * weight * r ** 2, weight * r * rate / target, weight * (3 * rate ** 2 - target ** 2) / (2 * target ** 2)


def test_the_pitch_rate_term_adds_its_two_parameters_only_when_on():
    n = cost.parameter_count(NX, NU)
    assert len(WEIGHTS.vector(NX, NU)) == n and len(ROCK.vector(NX, NU, rocking=True)) == n + cost.ROCK_PARAMETERS
    np.testing.assert_array_equal(ROCK.vector(NX, NU, rocking=True)[n:], [7.0, 3.0])
    assert not WEIGHTS.rocking and ROCK.rocking
    with pytest.raises(ValueError, match="pitch-rate term"):
        ROCK.vector(NX, NU)  # a weight > 0 needs a planner built with the term


def test_the_pitch_rate_term_by_hand(rocking_stage, functions):
    """Against the cost without it: the value, gradient and (Gauss-Newton) Hessian add the term's
    own, on the pitch rate's entry only."""
    stage, _ = functions
    rng = np.random.default_rng(3)
    for x in points_off_the_kinks(rng, 20):
        u, xr = rng.normal(size=NU), rng.normal(size=NX) * 0.3
        with_term = [np.asarray(v).ravel() for v in rocking_stage(x, u, xr)]
        without = [np.asarray(v).ravel() for v in stage(x, u, xr)]
        value_, grad, _ = rock_alone(x[RATE])
        r, g = (x[RATE] ** 2 - 9.0) / 6.0, x[RATE] / 3.0
        assert with_term[0][0] == pytest.approx(without[0][0] + value_, rel=1e-12)
        np.testing.assert_allclose(with_term[1] - without[1], np.eye(NX)[RATE] * grad, atol=1e-12)
        np.testing.assert_allclose(with_term[3] - without[3], np.eye(NX)[RATE] * 7.0 * g * g, atol=1e-12)
        np.testing.assert_array_equal(with_term[2], without[2])
        np.testing.assert_array_equal(with_term[4], without[4])
        assert grad == pytest.approx(7.0 * r * g)


def test_the_pitch_rate_gradient_matches_central_differences_and_its_hessian_is_gauss_newton(rocking_stage):
    """l_x against central differences of l; l_xx against central differences of l_x minus the
    dropped part w_p r r'' (r'' = 1/W on the rate), which is the exact Hessian's negative
    curvature for |rate| < W / sqrt(3); the GN value is never negative."""
    rng = np.random.default_rng(4)
    rates = [0.0, 0.3, 0.7, 1.7, 2.9, 3.0, 3.4, -2.2, -4.5]  # off the range penalty's kinks at +-0.5
    for x in points_off_the_kinks(rng, len(rates)):
        x[RATE] = rates.pop()
        u, xr = rng.normal(size=NU), rng.normal(size=NX) * 0.3
        _, lx, _, lxx, _ = (np.asarray(v).ravel() for v in rocking_stage(x, u, xr))
        np.testing.assert_allclose(lx, central_gradient(lambda z: value(rocking_stage, z, u, xr), x),
                                   rtol=1e-6, atol=1e-6)
        exact = np.array([(np.asarray(rocking_stage(x + H * e, u, xr)[1]).ravel()
                           - np.asarray(rocking_stage(x - H * e, u, xr)[1]).ravel()) / (2 * H) for e in np.eye(NX)]).T
        r = (x[RATE] ** 2 - 9.0) / 6.0
        dropped = np.zeros((NX, NX))
        dropped[RATE, RATE] = 7.0 * r / 3.0     # w_p r d2r/drate2
        np.testing.assert_allclose(exact - dropped, np.diag(lxx), rtol=1e-6, atol=1e-5)
        assert exact[RATE, RATE] == pytest.approx(rock_alone(x[RATE])[2] + lxx[RATE] - 7.0 * (x[RATE] / 3.0) ** 2,
                                                  rel=1e-5, abs=1e-5)
        term_gn = 7.0 * (x[RATE] / 3.0) ** 2
        assert term_gn >= 0 and term_gn >= min(0.0, rock_alone(x[RATE])[2])


def test_the_pitch_rate_term_is_a_reward_for_rocking():
    """Zero at |rate| = W either way; a trunk at rest pays w_p W^2 / 8; the exact curvature at rest is
    -w_p / 2 (a maximum), the Gauss-Newton one 0."""
    assert rock_alone(3.0)[0] == 0.0 and rock_alone(-3.0)[0] == 0.0
    assert rock_alone(0.0)[0] == pytest.approx(7.0 * 9.0 / 8)
    assert rock_alone(0.0)[2] == pytest.approx(-3.5)


# ----------------------------------------------------------------------------- the height terms (H1)-(H5)
SHAPED = dataclasses.replace(WEIGHTS, height_pair_weights=(40.0, 15.0), height_pairs=(("a", "b"), ("a", "c")),
                             clearance_weight=25.0, clearance_target=0.3, clearance_contacts=("b", "c"),
                             support_weight=9.0, support_groups=(("a",), ("b", "c")))
SHAPING = cost.HeightShaping(pairs=((0, 1), (0, 2)), clearance=(1, 2), support=((0,), (1, 2)))


def toy_heights(x):
    """Three 'contact heights' of a 4-state x, nonlinear in the positions x0, x1 only (as phi is of q)."""
    return ca.vertcat(ca.sin(x[0]) + 0.5 * x[1], x[1] ** 2 - 0.2 * x[0], 0.4 * ca.cos(x[0] * x[1]))


def height_terms_by_hand(x):
    """(value, gradient, Gauss-Newton Hessian) of (H1) + (H4), with numpy and central differences."""
    def h(z):
        return np.asarray(ca.Function("h", [xs := ca.SX.sym("x", NX)], [toy_heights(xs)])(z)).ravel()

    def dh(z):
        return np.array([(h(z + H * e) - h(z - H * e)) / (2 * H) for e in np.eye(NX)]).T  # (3, NX)

    heights, J = h(x), dh(x)
    value, grad, hess = 0.0, np.zeros(NX), np.zeros((NX, NX))
    for (a, b), w in (((0, 1), 40.0), ((0, 2), 15.0)):
        r, j = heights[a] - heights[b], J[a] - J[b]
        value += 0.5 * w * r * r
        grad += w * r * j
        hess += w * np.outer(j, j)
    for i in (1, 2):
        c = min(heights[i] - 0.3, 0.0)
        value += 0.5 * 25.0 * c * c
        grad += 25.0 * c * J[i]
        hess += 25.0 * (heights[i] < 0.3) * np.outer(J[i], J[i])
    lower = 0 if heights[0] < (heights[1] + heights[2]) / 2 else None
    s, j = (heights[0], J[0]) if lower == 0 else ((heights[1] + heights[2]) / 2, (J[1] + J[2]) / 2)
    value += 0.5 * 9.0 * s * s
    grad += 9.0 * s * j
    hess += 9.0 * np.outer(j, j)
    return value, grad, hess


def test_the_height_terms_by_hand_their_gradient_and_gauss_newton_factor():
    rng = np.random.default_rng(7)
    x = ca.SX.sym("x", NX)
    w = ca.DM(SHAPED.vector(NX, NU, shaping=SHAPING))
    function = ca.Function("f", [x], list(cost.height_terms(x, w, NX, NU, toy_heights(x), SHAPING)))
    cleared = 0
    for _ in range(20):
        z = rng.uniform(-1.5, 1.5, NX)
        value, grad, rows = (np.asarray(v) for v in function(z))
        rows = rows.reshape(SHAPING.rows, NX)
        v_hand, g_hand, hess_hand = height_terms_by_hand(z)
        h = np.asarray(ca.Function("h", [x], [toy_heights(x)])(z)).ravel()
        if np.min(np.abs(h[1:] - 0.3)) < 10 * H or abs(h[0] - (h[1] + h[2]) / 2) < 10 * H:
            continue  # a central difference across the clearance's or the support's kink
        cleared += int(np.any(h[1:] >= 0.3))
        assert value.item() == pytest.approx(v_hand, rel=1e-12)
        np.testing.assert_allclose(grad.ravel(), g_hand, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(rows.T @ rows, hess_hand, rtol=1e-7, atol=1e-8)  # (H3): lxr^T lxr
        assert np.all(rows[:, 2:] == 0)  # the velocities: no height, no row
    assert cleared > 0  # some points had a contact above H, where (H4) is flat


def test_the_height_terms_parameters_follow_the_others_and_each_needs_its_build():
    n = cost.parameter_count(NX, NU)
    vector = SHAPED.vector(NX, NU, shaping=SHAPING)
    assert len(vector) == n + 5 == cost.parameter_count(NX, NU, shaping=SHAPING)
    np.testing.assert_array_equal(vector[n:], [40.0, 15.0, 25.0, 0.3, 9.0])
    assert SHAPED.shaped and not WEIGHTS.shaped
    with pytest.raises(ValueError, match="built with them"):
        SHAPED.vector(NX, NU, shaping=cost.HeightShaping(clearance=(1, 2)))
    with pytest.raises(ValueError, match="one per pair"):
        dataclasses.replace(SHAPED, height_pair_weights=(1.0,)).vector(NX, NU, shaping=SHAPING)
    for bad in (cost.HeightShaping(pairs=((0, 0),)), cost.HeightShaping(pairs=((0, 3),)),
                cost.HeightShaping(clearance=(1, 1)), cost.HeightShaping(support=((0,), (0, 1))),
                cost.HeightShaping(support=((0,),))):
        with pytest.raises(ValueError):
            bad.check(3)


# ----------------------------------------------------------------------------- the placement term (H7)-(H8)
PLACED = dataclasses.replace(WEIGHTS, placement_weight=30.0, placement_contacts=("a", "c"))
PLACING = cost.HeightShaping(placement=(0, 2), heading=1, horizontal_axes=2)


def toy_points(x):
    """Three contacts' horizontal (x, y) and a base point's, nonlinear in the positions x0, x1 (x1 the yaw)."""
    horizontal = ca.vertcat(ca.horzcat(ca.sin(x[0]) + 0.3, 0.5 * ca.cos(x[0] * x[1])),
                            ca.horzcat(0.2 * x[0] ** 2, -0.4 + x[1]),
                            ca.horzcat(-0.3 + 0.1 * x[1], 0.2 * ca.sin(x[0] + x[1])))
    return horizontal, ca.vertcat(0.5 * x[0], 0.1 * x[1] ** 2)


def offsets_by_hand(z):
    """d(q) of (H7) with numpy: R(yaw)^T (p_i - p_b), yaw = z[1]."""
    p = np.array([[np.sin(z[0]) + 0.3, 0.5 * np.cos(z[0] * z[1])], [0.2 * z[0] ** 2, -0.4 + z[1]],
                  [-0.3 + 0.1 * z[1], 0.2 * np.sin(z[0] + z[1])]])
    rel = p - np.array([0.5 * z[0], 0.1 * z[1] ** 2])
    c, s = np.cos(z[1]), np.sin(z[1])
    return np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)


@pytest.fixture(scope="module")
def placement_function():
    x, xr = ca.SX.sym("x", NX), ca.SX.sym("x_ref", NX)
    q, q_ref = ca.SX.sym("q", 2), ca.SX.sym("q_ref", 2)
    d = cost.heading_offsets(*toy_points(q), q, PLACING.heading)
    offsets, offsets_ref = ca.substitute(d, q, x[:2]), ca.substitute(d, q, xr[:2])
    w = ca.DM(PLACED.vector(NX, NU, shaping=PLACING))
    terms = cost.height_terms(x, w, NX, NU, ca.SX.zeros(3), PLACING, offsets=offsets, offsets_ref=offsets_ref)
    return ca.Function("place", [x, xr], list(terms)), ca.Function("d", [q], [d])


def test_the_heading_offsets_turn_with_the_yaw():
    """A foot 1 m along world x from the base, the base turned +90 degrees: in its heading frame the
    foot is 1 m to its right (d = (0, -1)); a planar robot's single axis is not turned."""
    q = ca.SX.sym("q", 1)
    d = ca.Function("d", [q], [cost.heading_offsets(ca.DM([[1.0, 0.0]]), ca.DM([0.0, 0.0]), q, 0)])
    np.testing.assert_allclose(np.asarray(d(np.pi / 2)), [[0.0, -1.0]], atol=1e-15)
    planar = ca.Function("d", [q], [cost.heading_offsets(ca.DM([[0.7], [-0.2]]), ca.DM([0.1]), q, 0)])
    np.testing.assert_allclose(np.asarray(planar(1.0)).ravel(), [0.6, -0.3])


def test_the_placement_term_by_hand_its_gradient_and_gauss_newton_factor(placement_function):
    """Value w_f/2 sum_i |d_i(x) - d_i(x_ref)|^2 over the placed contacts (0 and 2, not 1); l_x against
    central differences of the value; the factor's lxr^T lxr the Gauss-Newton w_f sum_i J_i^T J_i."""
    place, d = placement_function
    rng = np.random.default_rng(8)
    for _ in range(20):
        z, zr = rng.uniform(-1.5, 1.5, NX), rng.uniform(-1.5, 1.5, NX)
        value, grad, rows = (np.asarray(v) for v in place(z, zr))
        rows = rows.reshape(PLACING.rows, NX)
        np.testing.assert_allclose(np.asarray(d(z[:2])), offsets_by_hand(z), rtol=1e-12, atol=1e-14)
        r = (offsets_by_hand(z) - offsets_by_hand(zr))[[0, 2]]
        assert value.item() == pytest.approx(0.5 * 30.0 * np.sum(r * r), rel=1e-12)
        np.testing.assert_allclose(grad.ravel(), central_gradient(lambda y: float(place(y, zr)[0]), z),
                                   rtol=1e-6, atol=1e-7)
        J = np.array([(offsets_by_hand(z + H * e) - offsets_by_hand(z - H * e))[[0, 2]].ravel() / (2 * H)
                      for e in np.eye(NX)]).T                                  # (4 residuals, NX)
        np.testing.assert_allclose(rows.T @ rows, 30.0 * J.T @ J, rtol=1e-6, atol=1e-7)
        assert np.all(rows[:, 2:] == 0)  # the velocities: no position, no row
    zero, grad_zero, _ = (np.asarray(v) for v in place(z, z))  # at the reference's posture: nothing
    assert zero.item() == 0.0 and np.all(grad_zero == 0)


def test_the_placement_term_parameter_follows_the_height_terms_and_needs_its_build():
    both = dataclasses.replace(SHAPED, placement_weight=30.0, placement_contacts=("a", "c"))
    shaping = dataclasses.replace(SHAPING, placement=(0, 2), heading=1)
    n = cost.parameter_count(NX, NU)
    vector = both.vector(NX, NU, shaping=shaping)
    assert len(vector) == n + 6 == cost.parameter_count(NX, NU, shaping=shaping)
    np.testing.assert_array_equal(vector[n:], [40.0, 15.0, 25.0, 0.3, 9.0, 30.0])
    assert shaping.rows == SHAPING.rows + 4 and PLACED.shaped
    with pytest.raises(ValueError, match="2 placed and 0 slip contacts need a planner built"):
        both.vector(NX, NU, shaping=SHAPING)
    for bad in (cost.HeightShaping(placement=(2, 2)), cost.HeightShaping(placement=(3,)),
                cost.HeightShaping(placement=(0,), horizontal_axes=3)):
        with pytest.raises(ValueError):
            bad.check(3)


# ----------------------------------------------------------------------------- the slip term (H9)-(H10)
SLIPPING = dataclasses.replace(WEIGHTS, slip_weight=12.0, slip_height=0.5, slip_contacts=("b", "c"))
SLIP = cost.HeightShaping(slip=(1, 2), horizontal_axes=2)


def toy_slips(x):
    """Three contacts' tangential velocities (x, y): linear in the velocities x2, x3, the coefficients
    nonlinear in the positions (as T(q) qd is)."""
    return ca.vertcat(ca.horzcat(ca.cos(x[0]) * x[2], x[3]),
                      ca.horzcat(x[2] + 0.3 * x[1] * x[3], ca.sin(x[1]) * x[2]),
                      ca.horzcat(0.5 * x[3] - x[0] * x[2], ca.cos(x[0] + x[1]) * x[3]))


def slip_residuals_by_hand(z):
    """e_i of (H9) for contacts 1, 2 with numpy: max(0, 1 - phi_i / h0) v_i."""
    phi = np.array([np.sin(z[0]) + 0.5 * z[1], z[1] ** 2 - 0.2 * z[0], 0.4 * np.cos(z[0] * z[1])])
    v = np.array([[np.cos(z[0]) * z[2], z[3]], [z[2] + 0.3 * z[1] * z[3], np.sin(z[1]) * z[2]],
                  [0.5 * z[3] - z[0] * z[2], np.cos(z[0] + z[1]) * z[3]]])
    gate = np.maximum(0.0, 1.0 - phi / 0.5)
    return (gate[:, None] * v)[[1, 2]], phi


def test_the_slip_term_by_hand_its_gradient_and_gauss_newton_factor():
    """Value w_v/2 sum_i |g_i v_i|^2 over contacts 1 and 2 (g_i = max(0, 1 - phi_i / h0)), l_x against
    central differences, lxr^T lxr the Gauss-Newton w_v sum_i E_i^T E_i; a contact above h0 adds nothing."""
    x = ca.SX.sym("x", NX)
    w = ca.DM(SLIPPING.vector(NX, NU, shaping=SLIP))
    function = ca.Function("f", [x], list(cost.height_terms(x, w, NX, NU, toy_heights(x), SLIP, slips=toy_slips(x))))
    rng = np.random.default_rng(9)
    free, gated = 0, 0
    while free + gated < 20:
        z = rng.uniform(-1.5, 1.5, NX)
        e, phi = slip_residuals_by_hand(z)
        if np.min(np.abs(phi[1:] - 0.5)) < 10 * H:
            continue  # a central difference across the gate's kink
        free += int(np.any(phi[1:] >= 0.5))
        gated += int(np.all(phi[1:] < 0.5))
        value, grad, rows = (np.asarray(v) for v in function(z))
        rows = rows.reshape(SLIP.rows, NX)
        assert value.item() == pytest.approx(0.5 * 12.0 * np.sum(e * e), rel=1e-12)
        np.testing.assert_allclose(grad.ravel(), central_gradient(lambda y: float(function(y)[0]), z),
                                   rtol=1e-6, atol=1e-7)
        E = np.array([(slip_residuals_by_hand(z + H * u)[0] - slip_residuals_by_hand(z - H * u)[0]).ravel() / (2 * H)
                      for u in np.eye(NX)]).T
        np.testing.assert_allclose(rows.T @ rows, 12.0 * E.T @ E, rtol=1e-6, atol=1e-7)
    assert free > 0 and gated > 0  # both sides of h0 were tested
    at_rest = np.array([0.3, -0.2, 0.0, 0.0])  # no velocity: no slip, whatever the heights
    assert float(function(at_rest)[0]) == 0.0


def test_the_slip_term_parameters_come_last_and_need_their_build():
    shaping = dataclasses.replace(SHAPING, placement=(0,), slip=(1, 2))
    weights = dataclasses.replace(SHAPED, placement_weight=30.0, placement_contacts=("a",), **{
        "slip_weight": 12.0, "slip_height": 0.5, "slip_contacts": ("b", "c")})
    n = cost.parameter_count(NX, NU)
    np.testing.assert_array_equal(weights.vector(NX, NU, shaping=shaping)[n:], [40.0, 15.0, 25.0, 0.3, 9.0, 30.0,
                                                                                 12.0, 0.5])
    assert cost.parameter_count(NX, NU, shaping=shaping) == n + 8 and shaping.rows == SHAPING.rows + 2 + 4
    with pytest.raises(ValueError, match="0 placed and 2 slip contacts need a planner built"):
        SLIPPING.vector(NX, NU)
    with pytest.raises(ValueError):
        cost.HeightShaping(slip=(1, 1)).check(3)
