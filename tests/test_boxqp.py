"""Both symbolic box QPs (the unrolled projected Newton, the enumeration of active sets)
against the numpy enumeration reference."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ciddp.planner import boxqp
from ciddp.planner.ddp import DDPSettings

ITERATIONS = DDPSettings().boxqp_iterations


METHODS = ("projected", "enumerated")


def qp_function(n: int, method: str, iterations: int = ITERATIONS) -> ca.Function:
    H, g = ca.SX.sym("H", n, n), ca.SX.sym("g", n)
    lo, hi, x0 = ca.SX.sym("lo", n), ca.SX.sym("hi", n), ca.SX.sym("x0", n)
    largest_enumerated = n if method == "enumerated" else 0
    x, free, pd, L = boxqp.solve_sx(H, g, lo, hi, x0, iterations, enumeration_max=largest_enumerated)
    B = ca.SX.sym("B", n, 3)
    K = -boxqp.cholesky_solve(L, ca.diag(free) @ B)  # the DDP's feedback gains
    return ca.Function("qp", [H, g, lo, hi, x0, B], [x, free, pd, K])


@pytest.fixture(scope="module", params=METHODS)
def qp2(request):
    return qp_function(2, request.param)


@pytest.fixture(scope="module")
def projected2():
    return qp_function(2, "projected")


def test_the_solver_uses_the_enumeration_for_small_boxes():
    """solve_sx's default: enumeration up to ENUMERATION_MAX (the warm start is then
    unused), projected Newton above it (the warm start is an input of the expression)."""
    for n in (1, 2, 3, 4):
        H, g = ca.SX.sym("H", n, n), ca.SX.sym("g", n)
        lo, hi, x0 = ca.SX.sym("lo", n), ca.SX.sym("hi", n), ca.SX.sym("x0", n)
        f = ca.Function("x", [H, g, lo, hi, x0], [boxqp.solve_sx(H, g, lo, hi, x0, ITERATIONS)[0]])
        assert (f.jac_sparsity(0, 4).nnz() > 0) == (n > boxqp.ENUMERATION_MAX)


def objective(H, g, x):
    return 0.5 * x @ H @ x + g @ x


def random_problems(rng, count, n):
    """Random convex box QPs, a third of them ill-conditioned (cond up to 1e8)."""
    problems = []
    for i in range(count):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        if i % 3 == 0:
            eig = 10.0 ** rng.uniform(-4, 4, n)
        else:
            eig = 10.0 ** rng.uniform(-1, 1, n)
        H = Q @ np.diag(eig) @ Q.T
        H = 0.5 * (H + H.T)
        g = rng.normal(size=n) * 10.0 ** rng.uniform(-2, 2)
        # DDP's boxes: lo = u_min - u <= 0 <= hi = u_max - u; some not containing 0 too
        lo = -rng.uniform(0, 3, n)
        hi = rng.uniform(0, 3, n)
        if i % 5 == 0:
            shift = rng.normal(size=n) * 2
            lo, hi = lo + shift, hi + shift
        x0 = lo + rng.uniform(0, 1, n) * (hi - lo)  # a feasible warm start
        if i % 7 == 0:
            x0 = np.where(rng.uniform(size=n) < 0.5, lo, hi)  # warm start on a vertex
        problems.append((H, g, lo, hi, x0))
    return problems


def solve_many(f, problems):
    n = len(problems[0][1])
    cols = [np.column_stack([p[j].reshape(-1, order="F") for p in problems]) for j in range(5)]
    H = np.hstack([p[0] for p in problems])
    B = np.zeros((n, 3 * len(problems)))
    out = f.map(len(problems))(H, cols[1], cols[2], cols[3], cols[4], B)
    x, free, pd = (np.asarray(o) for o in out[:3])
    return x.T, free.T, pd.ravel()


@pytest.mark.parametrize("method, iterations", [("projected", ITERATIONS), ("projected", ITERATIONS + 1),
                                               ("enumerated", None)])
def test_2d_matches_enumeration_on_thousands_of_problems(method, iterations):
    """Projected Newton with the DDP's default number of unrolled iterations (3), and one more
    (extra iterations stay put); the symbolic enumeration."""
    rng = np.random.default_rng(2014)
    problems = random_problems(rng, 3000, 2)
    X, FREE, PD = solve_many(qp_function(2, method, iterations or ITERATIONS), problems)
    worst, active = 0.0, {0: 0, 1: 0, 2: 0}
    for (H, g, lo, hi, _), x, free, pd in zip(problems, X, FREE, PD):
        assert np.all(x >= lo) and np.all(x <= hi)  # always feasible, exactly
        x_ref = boxqp.solve_by_enumeration(H, g, lo, hi)
        f, f_ref = objective(H, g, x), objective(H, g, x_ref)
        gap = (f - f_ref) / max(1.0, abs(f_ref))
        worst = max(worst, gap)
        assert gap < 1e-9, (H, g, lo, hi, x, x_ref)
        assert pd == 1
        active[int(2 - free.sum())] += 1
    print(f"{method}{f' ({iterations} iterations)' if iterations else ''}, 3000 2-D QPs: worst relative objective gap {worst:.1e}; solutions with 0/1/2 clamped: {active}")
    assert min(active.values()) > 100  # every kind of active set is exercised


@pytest.mark.parametrize("iterations, exact_share", [(ITERATIONS, 0.90), (6, 0.98)])
def test_4d_projected_newton_is_feasible_descends_and_is_mostly_exact(iterations, exact_share):
    """Four controls (the quadruped) are above ENUMERATION_MAX: projected Newton's unrolled
    iterations do not solve every box QP exactly (measured: 92 % of these random, partly
    ill-conditioned problems at 3 iterations, 99 % at 6), but every answer is feasible
    and no worse than the warm start. The warm start (the previous iteration's step) can
    be worse than 0, so an answer can predict an increase (never seen in the quadruped's
    own problems; see boxqp.py)."""
    rng = np.random.default_rng(2014)
    problems = random_problems(rng, 1000, 4)
    X, _, PD = solve_many(qp_function(4, "projected", iterations), problems)
    exact = 0
    for (H, g, lo, hi, x0), x in zip(problems, X):
        assert np.all(x >= lo) and np.all(x <= hi)
        assert objective(H, g, x) <= objective(H, g, x0) + 1e-12 * max(1.0, abs(objective(H, g, x0)))
        f_ref = objective(H, g, boxqp.solve_by_enumeration(H, g, lo, hi))
        exact += (objective(H, g, x) - f_ref) / max(1.0, abs(f_ref)) < 1e-9
    assert np.all(PD == 1)
    print(f"projected Newton, {iterations} iterations, 1000 4-D QPs: {exact / len(problems):.1%} exact")
    assert exact / len(problems) >= exact_share


def test_free_mask_semantics(qp2):
    """free[i] = 0 exactly when x_i sits on a bound and the gradient pushes outwards."""
    rng = np.random.default_rng(5)
    problems = random_problems(rng, 500, 2)
    X, FREE, _ = solve_many(qp2, problems)
    for (H, g, lo, hi, _), x, free in zip(problems, X, FREE):
        grad = g + H @ x
        clamped = ((x <= lo + boxqp.BOUND_TOLERANCE) & (grad > 0)) | ((x >= hi - boxqp.BOUND_TOLERANCE) & (grad < 0))
        np.testing.assert_array_equal(free, (~clamped).astype(float))
        # KKT: the free gradient vanishes (up to conditioning)
        scale = np.abs(g).max() + np.abs(H).max() * np.abs(x).max()
        assert np.all(np.abs(grad[free == 1]) <= 1e-7 * scale)


def test_feedback_gains_zero_clamped_rows(qp2):
    """K = -H_ff^-1 B_f on the free rows, 0 on the clamped ones (Tassa's rule)."""
    rng = np.random.default_rng(11)
    counts = {0: 0, 1: 0, 2: 0}
    for H, g, lo, hi, x0 in random_problems(rng, 300, 2):
        B = rng.normal(size=(2, 3))
        _, free, _, K = (np.asarray(a) for a in qp2(H, g, lo, hi, x0, B))
        f = free.ravel() == 1
        K_ref = np.zeros((2, 3))
        if f.any():
            K_ref[f] = -np.linalg.solve(H[np.ix_(f, f)], B[f])
        np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-10 * max(1, np.abs(K_ref).max()))
        assert np.all(K[~f] == 0)
        counts[int(f.sum())] += 1
    assert min(counts.values()) > 10


def test_warm_start_does_not_change_the_answer(projected2):
    rng = np.random.default_rng(8)
    for H, g, lo, hi, _ in random_problems(rng, 200, 2):
        answers = [np.asarray(projected2(H, g, lo, hi, lo + t * (hi - lo), np.zeros((2, 3)))[0]).ravel()
                   for t in (0.0, 0.3, 1.0)]
        values = [objective(H, g, a) for a in answers]
        assert max(values) - min(values) <= 1e-9 * max(1, abs(min(values)))
    # an infeasible warm start is projected first
    H, g = np.eye(2), np.array([1.0, -1.0])
    x = np.asarray(projected2(H, g, -np.ones(2) * 0.5, np.ones(2) * 0.5, np.array([5.0, -5.0]),
                              np.zeros((2, 3)))[0]).ravel()
    np.testing.assert_allclose(x, [-0.5, 0.5])


def test_indefinite_hessian_reports_not_positive_definite(projected2):
    qp2 = projected2
    rng = np.random.default_rng(4)
    big = np.full(2, 1e3)
    # a stationary start of an indefinite (and of a negative definite) H
    for H in (np.array([[-1.0, 0.0], [0.0, 1.0]]), np.array([[1.0, 2.0], [2.0, 1.0]]), -np.eye(2)):
        _, free, pd, _ = (np.asarray(a) for a in qp2(H, np.zeros(2), -big, big, np.zeros(2), np.zeros((2, 3))))
        assert pd.item() == 0.0 and free.ravel().tolist() == [1, 1]
    # random indefinite H: pd says whether H on the final free set is positive definite
    seen = {0: 0, 1: 0}
    for _ in range(300):
        Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
        H = Q @ np.diag([-rng.uniform(0.1, 10), rng.uniform(0.1, 10)]) @ Q.T
        g, lo, hi = rng.normal(size=2), -rng.uniform(0.1, 2, 2), rng.uniform(0.1, 2, 2)
        x, free, pd, _ = (np.asarray(a) for a in qp2(H, g, lo, hi, np.zeros(2), np.zeros((2, 3))))
        x, f = x.ravel(), free.ravel() == 1
        assert np.all(x >= lo) and np.all(x <= hi)
        sub_pd = (not f.any()) or np.linalg.eigvalsh(H[np.ix_(f, f)]).min() > boxqp.PD_FLOOR
        assert pd.item() == float(sub_pd)
        seen[int(pd.item())] += 1
    # (from x0 = 0 with a random g the iterates leave the saddle for a face
    # or a vertex, where H on the free set is positive definite: pd = 1)
    print(f"random indefinite H: pd = 0 in {seen[0]}, pd = 1 in {seen[1]} of 300")
    assert seen[1] > 0


@pytest.mark.parametrize("method", METHODS)
def test_1d_problems(method):
    f = qp_function(1, method)
    rng = np.random.default_rng(1)
    for _ in range(2000):
        h = 10.0 ** rng.uniform(-4, 4)
        g = rng.normal() * 10.0 ** rng.uniform(-2, 2)
        lo, hi = -rng.uniform(0, 3), rng.uniform(0, 3)
        x0 = lo + rng.uniform() * (hi - lo)
        x, free, pd, K = (float(np.asarray(a).ravel()[0]) for a in f(h, g, lo, hi, x0, np.ones((1, 3))))
        expected = min(max(-g / h, lo), hi)
        assert lo <= x <= hi
        assert x == pytest.approx(expected, rel=1e-12, abs=1e-14)
        assert objective(np.array([[h]]), np.array([g]), np.array([x])) - \
            objective(np.array([[h]]), np.array([g]), np.array([expected])) <= 1e-12 * max(1, abs(g * expected))
        at_bound = -g / h <= lo or -g / h >= hi
        assert free == (0.0 if at_bound else 1.0)
        assert K == (0.0 if at_bound else pytest.approx(-1 / h))
        assert pd == 1.0
    # a non-convex 1-D problem from its stationary point: projected Newton stays there (free,
    # pd = 0: DDP raises its regularisation); the enumeration finds the minimum on a bound
    x, free, pd, _ = (float(np.asarray(a).ravel()[0]) for a in f(-1.0, 0.1, -1.0, 1.0, 0.1, np.ones((1, 3))))
    if method == "projected":
        assert (x, free, pd) == (0.1, 1.0, 0.0)
    else:
        assert (x, free, pd) == (-1.0, 0.0, 1.0)


def test_enumeration_finds_the_global_minimum_of_an_indefinite_hessian():
    """Indefinite and negative definite H: the enumeration's answer is the global minimum
    (the reference's best KKT point), and pd says whether H on its free set is positive
    definite, as for projected Newton."""
    f = qp_function(2, "enumerated")
    rng = np.random.default_rng(40)
    seen = {0: 0, 1: 0}
    for i in range(600):
        Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
        second = rng.uniform(0.1, 10) * (-1 if i % 3 == 0 else 1)
        H = Q @ np.diag([-rng.uniform(0.1, 10), second]) @ Q.T
        if i % 5 == 0:
            H = np.diag([rng.uniform(0.1, 10), -rng.uniform(0.1, 10)])  # free on one face
        g, lo, hi = rng.normal(size=2), -rng.uniform(0.1, 2, 2), rng.uniform(0.1, 2, 2)
        x, free, pd, _ = (np.asarray(a) for a in f(H, g, lo, hi, np.zeros(2), np.zeros((2, 3))))
        x, f_mask = x.ravel(), free.ravel() == 1
        assert np.all(x >= lo) and np.all(x <= hi)
        x_ref = boxqp.solve_by_enumeration(H, g, lo, hi)
        assert objective(H, g, x) - objective(H, g, x_ref) <= 1e-12 * max(1, abs(objective(H, g, x_ref)))
        sub_pd = (not f_mask.any()) or np.linalg.eigvalsh(H[np.ix_(f_mask, f_mask)]).min() > boxqp.PD_FLOOR
        assert pd.item() == float(sub_pd)
        seen[int(f_mask.sum())] += 1
    print(f"indefinite H, enumeration: free coordinates 0/1 in {seen} of 600")
    assert seen[1] > 50 and seen[0] > 50


def test_enumeration_reference_itself():
    """The reference is right where the answer is known by hand."""
    H, g = np.diag([2.0, 1.0]), np.array([-4.0, 1.0])
    np.testing.assert_allclose(boxqp.solve_by_enumeration(H, g, [-1, -1], [1, 1]), [1.0, -1.0])
    np.testing.assert_allclose(boxqp.solve_by_enumeration(H, g, [-5, -5], [5, 5]), [2.0, -1.0])


def test_12d_projected_newton_is_feasible_descends_and_often_exact():
    """Twelve controls (go2): every answer of the unrolled projected Newton within the box and no
    worse than its warm start, and more than half (measured 56.5 % at 3 iterations; a third of the
    problems are ill-conditioned) within 1e-6 of the optimum of an independent exact solver: the
    QP as the bounded least squares 1/2 |L x + L^-T g|^2 (H = L^T L) by scipy's BVLS, an active-set
    method (3^12 active sets are too many to enumerate)."""
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(25)
    problems = random_problems(rng, 200, 12)
    X, _, PD = solve_many(qp_function(12, "projected"), problems)
    exact = 0
    for (H, g, lo, hi, x0), x in zip(problems, X):
        assert np.all(x >= lo) and np.all(x <= hi)
        assert objective(H, g, x) <= objective(H, g, x0) + 1e-12 * max(1.0, abs(objective(H, g, x0)))
        L = np.linalg.cholesky(H).T
        best = lsq_linear(L, -np.linalg.solve(L.T, g), bounds=(lo, hi), method="bvls", tol=1e-14)
        f_ref = objective(H, g, best.x)
        assert f_ref <= objective(H, g, x) + 1e-9 * max(1.0, abs(f_ref))  # the reference is the optimum
        exact += (objective(H, g, x) - f_ref) / max(1.0, abs(f_ref)) < 1e-6
    assert np.all(PD == 1)
    print(f"projected Newton, {ITERATIONS} iterations, 200 12-D QPs: {exact / len(problems):.1%} within 1e-6")
    assert exact / len(problems) >= 0.5
