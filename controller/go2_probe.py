"""Issue 25's first probe: how large and how slow the Go2's free-flight linearisation is, with planner.tree.

    python -m ciddp.controller.go2_probe [--evaluations 200] [--no-time] [--models go2 hopper3d]

For each MJCF (default: mjcf/go2.xml, nq 18, nu 12, and mjcf/hopper3d.xml beside it,
nq 9, nu 3) it builds with :class:`ciddp.planner.tree.RigidBodyTree`, as SX of
q, qd, u (CSE on, as the planner's functions):

- ``M`` (q), ``c`` (q, qd), ``J``: the rolling contact point's Jacobian of every
  sphere foot (3 rows each: ``material_point_jacobian`` at the sphere's lowest
  point), and the three together (``M, c, J``);
- the free-flight velocity update ``qd' = qd + dt M^-1 (B u - c)`` (dt 5 ms,
  M^-1 as the planner's LDL solve, ``ciddp.planner.model.symmetric_solve``), with the
  LDL in MuJoCo's coordinate order (``step``) and in the reverse order,
  leaves first (``step, LDL leaves first``): a tree's M then factors without
  fill-in (Featherstone's LTL), the branch-induced sparsity of M;
- its Jacobian with respect to (x, u) = (q, qd, u), six ways:
  ``G naive`` = ``ca.jacobian`` of the update (what the planner's
  gradient differentiates today, nq rows: the position rows follow from
  Fx = E + T Gx; CasADi picks reverse mode, nq adjoints, since the update
  is shorter than (x, u)); ``G naive, forward`` = the same in forward mode
  (2 nq + nu directions, ``ca.jtimes``); ``F naive`` = ``ca.jacobian`` of the
  whole state update x' = (q + dt qd', qd') (2 nq rows, no integrator
  structure; CasADi picks forward mode); ``G, LDL leaves first`` in each
  mode; and ``G, RNEA partials``: with f(q, qd, a) = M a + c (RNEA at the
  acceleration a, plus armature and dampers; its partials in reverse mode)
  and a = M^-1 (B u - c),
  da/dq = -M^-1 df/dq, da/dqd = -M^-1 df/dqd, da/du = M^-1 B at that a, so
  that G = [dt da/dq, I + dt da/dqd, dt da/du] needs the partials of one RNEA
  and one LDL (leaves first) with 2 nq + nu right-hand sides instead of the
  derivative of the solve itself;

and prints the instruction counts (``Function.n_instructions()``) and the
compiled time of one evaluation (``ciddp.planner.compiled``: ``cc -O3
-march=native``; a serial map over ``--evaluations`` states, best of 21 calls,
divided), with a 20-knot horizon's linearisation (20 evaluations of G) in ms.
The G variants are checked against ``G naive`` at random states (relative
1e-9) before they are timed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from ciddp.controller.mjcf_tree import read_tree
from ciddp.controller.tree_bench import evaluation_ns, random_state
from ciddp.planner.model import symmetric_solve
from ciddp.planner.tree import RigidBodyTree

REPO = Path(__file__).resolve().parents[1]
DT = 0.005         # the planner's default step (planner.model.ModelSettings.dt)
KNOTS = 20         # the horizon the probe prices
CSE = {"cse": True}
ROWS = ("M", "c", "J", "M, c, J", "step", "step, LDL leaves first",
        "G naive", "G naive, forward", "F naive", "G, LDL leaves first", "G, LDL leaves first, forward",
        "G, RNEA partials")
G_ROWS = ROWS[6:]


def forward_jacobian(e: ca.SX, x: ca.SX) -> ca.SX:
    """d e / d x by forward mode, one direction per entry of x (ca.jacobian picks reverse mode when e is
    shorter than x, which is 1.6x the instructions here)."""
    return ca.jtimes(e, x, ca.SX.eye(x.numel()))


def reverse_jacobian(e: ca.SX, x: ca.SX) -> ca.SX:
    """d e / d x by reverse mode, one adjoint per entry of e."""
    return ca.jtimes(e, x, ca.SX.eye(e.numel()), True).T


def leaves_first_solve(M: ca.SX, rhs: ca.SX) -> ca.SX:
    """M^-1 rhs by planner.model's LDL on M in the reverse coordinate order.

    MuJoCo orders a tree's coordinates parents before children, so the reverse
    eliminates each joint before its ancestors: the fill of eliminating a joint
    falls among its ancestors, which M couples already, and the zeros between
    branches (one leg's joints and another's) stay zeros that SX folds away.
    """
    order = list(reversed(range(M.shape[0])))
    return symmetric_solve(M[order, order], rhs[order, :])[order, :]


def functions(path: Path) -> dict[str, ca.Function]:
    """The probe's SX functions of one MJCF, by row name (module docstring)."""
    tree = read_tree(path)
    rb = RigidBodyTree(tree)
    q, qd = rb.q, rb.qd
    nq, B = rb.nq, rb.actuation()
    u = ca.SX.sym("u", B.shape[1])
    x, xu = ca.vertcat(q, qd), ca.vertcat(q, qd, u)
    M, c = rb.mass_matrix(), rb.bias()
    feet = [g for g in tree.geoms if g.kind == "sphere" and g.body >= 0]
    J = ca.vertcat(*[rb.material_point_jacobian(g.body, g.pos, (0, 0, -g.size[0])) for g in feet])
    force = ca.mtimes(ca.SX(B), u) - c
    qd_next = qd + DT * symmetric_solve(M, force)
    qd_next_leaves = qd + DT * leaves_first_solve(M, force)

    # G from the RNEA's partials at the update's acceleration a (module docstring).
    a_sym = ca.SX.sym("a", nq)
    armature = ca.vertcat(*[j.armature for j in tree.joints])
    f = rb.inverse_dynamics(a_sym) + armature * a_sym - rb.passive_force()   # = M a + c
    a = leaves_first_solve(M, force)
    partials = ca.substitute(reverse_jacobian(f, x), a_sym, a)
    da = leaves_first_solve(M, ca.horzcat(-partials, ca.SX(B)))
    G_rnea = DT * da + ca.horzcat(ca.SX.zeros(nq, nq), ca.SX.eye(nq), ca.SX.zeros(nq, B.shape[1]))

    x_next = ca.vertcat(q + DT * qd_next, qd_next)
    expressions = {
        "M": ([q], [M]), "c": ([q, qd], [c]), "J": ([q], [J]), "M, c, J": ([q, qd], [M, c, J]),
        "step": ([q, qd, u], [qd_next]), "step, LDL leaves first": ([q, qd, u], [qd_next_leaves]),
        "G naive": ([q, qd, u], [ca.jacobian(qd_next, xu)]),
        "G naive, forward": ([q, qd, u], [forward_jacobian(qd_next, xu)]),
        "F naive": ([q, qd, u], [ca.jacobian(x_next, ca.vertcat(x, u))]),
        "G, LDL leaves first": ([q, qd, u], [ca.jacobian(qd_next_leaves, xu)]),
        "G, LDL leaves first, forward": ([q, qd, u], [forward_jacobian(qd_next_leaves, xu)]),
        "G, RNEA partials": ([q, qd, u], [G_rnea]),
    }
    tag = path.stem
    return {row: ca.Function(f"{tag}_{i}", args, [ca.densify(e) for e in outs], CSE)
            for i, (row, (args, outs)) in enumerate(expressions.items())}


def check_variants(path: Path, fns: dict[str, ca.Function], states: int = 20, seed: int = 25) -> float:
    """The worst relative difference of the other G variants (and F's velocity rows) from G naive."""
    tree = read_tree(path)
    nu = fns["G naive"].size1_in(2)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(states):
        q, qd = random_state(tree, rng)
        u = rng.uniform(-10, 10, nu)
        G = np.asarray(fns["G naive"](q, qd, u))
        others = [np.asarray(fns[k](q, qd, u)) for k in G_ROWS if k not in ("G naive", "F naive")]
        others.append(np.asarray(fns["F naive"](q, qd, u))[tree.nq:])
        step = [np.asarray(fns[k](q, qd, u)) for k in ("step", "step, LDL leaves first")]
        worst = max([worst, float(np.abs(step[0] - step[1]).max() / np.abs(step[0]).max())]
                    + [float(np.abs(o - G).max() / np.abs(G).max()) for o in others])
    return worst


def measure(path: Path, evaluations: int, time_them: bool) -> dict:
    fns = functions(path)
    result = {"model": path.stem, "nq": fns["M"].size1_out(0), "nu": fns["G naive"].size1_in(2),
              "feet": fns["J"].size1_out(0) // 3, "err": check_variants(path, fns),
              "n": {row: f.n_instructions() for row, f in fns.items()}, "ns": {}}
    if time_them:
        for row in ROWS:   # one library per function: the large ones compile on their own
            tag = f"go2_probe_{path.stem}_{ROWS.index(row)}"
            result["ns"][row] = evaluation_ns({row: fns[row]}, tag, evaluations)[row]
    return result


def table(results: list[dict]) -> str:
    head = "| quantity | " + " | ".join(
        f"{r['model']} (nq {r['nq']}, nu {r['nu']}, {r['feet']} feet): instr. | ns" for r in results) + " |"
    lines = [head, "|---|" + "---|---|" * len(results)]
    for row in ROWS:
        cells = []
        for r in results:
            ns = r["ns"].get(row)
            cells += [f"{r['n'][row]}", "" if ns is None else f"{ns:.0f}"]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    for row in G_ROWS:
        cells = []
        for r in results:
            ns = r["ns"].get(row)
            cells += ["", "" if ns is None else f"{KNOTS * ns / 1e6:.2f} ms"]
        lines.append(f"| {KNOTS} knots of {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=200, help="states per timed call")
    parser.add_argument("--no-time", action="store_true", help="instruction counts only (no compiling)")
    parser.add_argument("--models", nargs="*", default=["go2.xml", "hopper3d.xml"],
                        help="MJCF files: a path, or a file name in the shipped mjcf/")
    args = parser.parse_args(argv)
    from ciddp.planner.compiled import build_description, find_compiler, CFLAGS
    cc = find_compiler()
    print(f"machine: {build_description(cc, CFLAGS) if cc else 'no compiler'}; {os.cpu_count()} cores", flush=True)
    with tempfile.TemporaryDirectory(prefix="go2-probe-") as cache:   # the probe's libraries: removed at the end
        os.environ.setdefault("CIDDP_CACHE_DIR", cache)
        results = []
        for name in args.models:
            path = Path(name) if Path(name).is_file() else REPO / "mjcf" / name
            result = measure(path, args.evaluations, not args.no_time)
            print(f"{path.stem}: the G variants agree with G naive to {result['err']:.1e}", flush=True)
            results.append(result)
    print(table(results))


if __name__ == "__main__":
    main()
