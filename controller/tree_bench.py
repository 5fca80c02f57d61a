"""The model from the MJCF, measured: planner.tree against adam-robotics.

    python -m ciddp.controller.tree_bench [--states 100] [--evaluations 2000]

For each MJCF it builds, as SX of the same q, qd (MuJoCo's qpos, qvel):

- ``tree``: :class:`ciddp.planner.tree.RigidBodyTree` (CRBA, RNEA);
- ``adam-mj``: adam's ``KinDynComputations.from_mujoco_model(mj_model)``, and
  ``adam-urdf``: adam on a URDF written from :mod:`ciddp.controller.mjcf_tree`'s plain
  data (:func:`urdf_of_tree`), the route that keeps MuJoCo out of the planner.
  adam makes the root body a floating base with the mixed velocity
  nu = (world velocity of the base origin, world angular velocity, joint rates);
  here nu = S(q) qd with S the root body's point and angular Jacobians (from
  planner.tree's kinematics: the bookkeeping of the base coordinates) over the
  identity on the other joints, so that
  ``M = S^T M_adam S + armature`` and ``c = S^T (h_adam + M_adam dS/dt qd) - passive``.

and reports, per model and variant, the worst relative error against MuJoCo
(max |x - x_mj| / max |x_mj| over random states, of M against ``mj_fullM`` and
c against ``qfrc_bias - qfrc_passive``), the instruction counts (CSE on) of M,
c, the free-flight step ``qd' = qd + dt M^-1 (B u - c)`` (the planner's LDL
solve) and its Jacobian G = d qd' / d(q, qd, u) (what the planner's gradient
differentiates), and the compiled evaluation time of each (``ciddp.planner.compiled``:
``cc -O3 -march=native``; a map over many states, one call, divided).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from ciddp.controller.mjcf_tree import Tree, read_tree
from ciddp.planner.model import symmetric_solve
from ciddp.planner.tree import RigidBodyTree, quat_to_matrix

REPO = Path(__file__).resolve().parents[1]
DT = 0.005       # the planner's default step (planner.model.ModelSettings.dt)
CSE = {"cse": True}


@dataclasses.dataclass(frozen=True)
class System:
    """M (nq x nq) and c (nq) as SX of q, qd (nq each): one variant's equations of motion M qdd + c = B u."""

    q: ca.SX
    qd: ca.SX
    M: ca.SX
    c: ca.SX


# ---------------------------------------------------------------- the variants
def tree_system(tree: Tree) -> System:
    rb = RigidBodyTree(tree)
    return System(rb.q, rb.qd, rb.mass_matrix(), rb.bias())


def adam_system(tree: Tree, kd) -> System:
    """adam's floating-base M and h mapped onto the tree's coordinates (module docstring)."""
    rb = RigidBodyTree(tree)
    q, qd = rb.q, rb.qd
    roots = [b for b, body in enumerate(tree.bodies) if body.parent < 0]
    if len(roots) != 1:
        raise ValueError("adam needs one root body")
    root = roots[0]
    base = [tree.joints[j].index for j in tree.bodies[root].joints]
    joints = [j.index for j in tree.joints if j.index not in base]
    R, p = rb.body_pose(root)
    H = ca.vertcat(ca.horzcat(R, p), ca.DM([[0, 0, 0, 1]]))
    select = ca.SX.zeros(len(joints), tree.nq)
    for row, k in enumerate(joints):
        select[row, k] = 1
    S = ca.vertcat(ca.jacobian(p, q), rb.angular_jacobian(root), select)   # nu = S qd, (6 + n) x nq
    nu = ca.mtimes(S, qd)
    s, sd = q[joints], qd[joints]
    M_adam = kd.mass_matrix(H, s)
    h = kd.bias_force(H, s, nu[:6], sd)
    S_dot_qd = ca.mtimes(ca.jacobian(nu, q), qd)
    armature = ca.diag(ca.vertcat(*[j.armature for j in tree.joints]))
    M = ca.mtimes([S.T, M_adam, S]) + armature
    c = ca.mtimes(S.T, h + ca.mtimes(M_adam, S_dot_qd)) - rb.passive_force()
    return System(q, qd, M, c)


def patch_adam_prismatic() -> None:
    """adam-robotics 0.5.0's CasADi backend builds a prismatic joint's motion subspace as 12 x 1 (three
    scalars then three zero 3-vectors), so every model with a slide fails in its CRBA; upstream's main has
    the 6 x 1 (axis, 0) since. This applies that fix, once; call it before building a model (adam computes
    the motion subspaces when it builds one)."""
    from adam.model.std_factories.std_joint import StdJoint
    if getattr(StdJoint, "_ciddp_patched", False):
        return
    released = StdJoint.motion_subspace

    def motion_subspace(self):
        if self.type != "prismatic":
            return released(self)
        z = self.math.zeros(1)
        return self.math.vertcat(self.axis[0], self.axis[1], self.axis[2], z, z, z)

    StdJoint.motion_subspace = motion_subspace
    StdJoint._ciddp_patched = True


def adam_from_mujoco(path: Path, tree: Tree):
    import mujoco
    from adam.casadi import KinDynComputations
    return KinDynComputations.from_mujoco_model(mujoco.MjModel.from_xml_path(str(path)),
                                                gravity=np.array([*tree.gravity, 0.0, 0.0, 0.0]))


def adam_from_urdf(tree: Tree):
    from adam.casadi import KinDynComputations
    names = [j.name for j in tree.joints if tree.bodies[j.body].parent >= 0]
    return KinDynComputations.from_urdf(urdf_of_tree(tree), names,
                                        gravity=np.array([*tree.gravity, 0.0, 0.0, 0.0]))


# ---------------------------------------------------------------- URDF from the plain data
def urdf_of_tree(tree: Tree) -> str:
    """A URDF of the same tree: the root body's joints dropped (adam's floating base: its pose is given, from
    planner.tree's kinematics, see adam_system), one link per joint.

    URDF joints turn about their own frame's origin, MuJoCo's hinges about an
    anchor a in the body frame: joint k's frame is the body frame so far moved
    to a_k, and what the body carries (inertia, child bodies) is placed at -a_n
    from the last joint's frame. Joint references (qpos0) must be 0.
    """
    links, joints = [], []
    last_link, last_anchor = {}, {}
    for b, body in enumerate(tree.bodies):
        name = body.name
        chain = [tree.joints[j] for j in body.joints] if body.parent >= 0 else []
        if any(j.ref != 0 for j in chain):
            raise ValueError(f"body {name!r}: URDF has no joint reference (qpos0)")
        parent_link = last_link.get(body.parent)
        offset = -last_anchor.get(body.parent, np.zeros(3))
        xyz, R = np.asarray(body.pos) + offset, quat_to_matrix(body.quat)
        anchor = np.zeros(3)
        for k, joint in enumerate(chain):
            a = np.asarray(joint.pos) if joint.kind == "hinge" else anchor
            child = name if k == len(chain) - 1 else f"{name}__{joint.name}"
            joints.append(_urdf_joint(joint.name, "revolute" if joint.kind == "hinge" else "prismatic",
                                      parent_link, child, xyz + R @ (a - anchor) if k == 0 else a - anchor,
                                      R if k == 0 else np.eye(3), joint.axis))
            if child != name:
                links.append(f'<link name="{child}"/>')
            parent_link, anchor = child, a
        if body.parent >= 0 and not chain:
            joints.append(_urdf_joint(f"{name}__fixed", "fixed", parent_link, name, xyz, R, None))
        links.append(_urdf_link(name, body, anchor))
        last_link[b], last_anchor[b] = name, anchor
    return f'<robot name="{tree.name or "tree"}">\n' + "\n".join(links + joints) + "\n</robot>\n"


def _rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF's fixed-axis roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return (math.atan2(R[2, 1], R[2, 2]), math.asin(max(-1.0, min(1.0, -R[2, 0]))), math.atan2(R[1, 0], R[0, 0]))


def _numbers(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _urdf_joint(name, kind, parent, child, xyz, R, axis) -> str:
    axis_element = f'<axis xyz="{_numbers(axis)}"/>' if axis is not None else ""
    limit = '<limit lower="-1e9" upper="1e9" effort="1" velocity="1"/>' if kind != "fixed" else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{_numbers(xyz)}" rpy="{_numbers(_rpy(R))}"/>{axis_element}{limit}</joint>')


def _urdf_link(name: str, body, anchor: np.ndarray) -> str:
    I = np.asarray(body.inertia)
    com = np.asarray(body.com) - anchor
    return (f'<link name="{name}"><inertial><origin xyz="{_numbers(com)}" rpy="0 0 0"/>'
            f'<mass value="{float(body.mass)!r}"/><inertia ixx="{float(I[0, 0])!r}" ixy="{float(I[0, 1])!r}" ixz="{float(I[0, 2])!r}" '
            f'iyy="{float(I[1, 1])!r}" iyz="{float(I[1, 2])!r}" izz="{float(I[2, 2])!r}"/></inertial></link>')


# ---------------------------------------------------------------- measuring
def step_expression(system: System, B: np.ndarray) -> tuple[ca.SX, ca.SX]:
    """(u, qd') with qd' = qd + dt M^-1 (B u - c): the free-flight velocity update."""
    u = ca.SX.sym("u", B.shape[1])
    return u, system.qd + DT * symmetric_solve(system.M, ca.mtimes(ca.SX(B), u) - system.c)


def functions(system: System, B: np.ndarray, tag: str) -> dict[str, ca.Function]:
    u, qd_next = step_expression(system, B)
    arguments = [system.q, system.qd, u]
    G = ca.jacobian(qd_next, ca.vertcat(*arguments))   # d qd' / d(q, qd, u): what the planner's gradient needs
    return {"M": ca.Function(f"{tag}_M", [system.q], [ca.densify(system.M)], CSE),
            "c": ca.Function(f"{tag}_c", [system.q, system.qd], [ca.densify(system.c)], CSE),
            "step": ca.Function(f"{tag}_step", arguments, [ca.densify(qd_next)], CSE),
            "G": ca.Function(f"{tag}_G", arguments, [ca.densify(G)], CSE)}


def errors_against_mujoco(path: Path, fns: dict[str, ca.Function], states: int, seed: int = 24) -> dict:
    import mujoco
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    tree = read_tree(path)
    rng = np.random.default_rng(seed)
    worst = {"M": 0.0, "c": 0.0}
    for _ in range(states):
        q, qd = random_state(tree, rng)
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)   # MuJoCo >= 3.3's signature (the bench needs adam, which needs a recent one)
        c = d.qfrc_bias - d.qfrc_passive
        for key, ours, theirs in (("M", fns["M"](q), M), ("c", fns["c"](q, qd), c)):
            ours = np.asarray(ours).reshape(theirs.shape)
            worst[key] = max(worst[key], float(np.abs(ours - theirs).max() / np.abs(theirs).max()))
    return worst


def random_state(tree: Tree, rng) -> tuple[np.ndarray, np.ndarray]:
    """q within each joint's range (unlimited: +-pi rad, +-1 m), qd in +-3 (as tests/test_tree.py)."""
    q = np.empty(tree.nq)
    for j in tree.joints:
        lo, hi = (j.lower, j.upper) if np.isfinite(j.lower) else ((-np.pi, np.pi) if j.kind == "hinge" else (-1, 1))
        q[j.index] = rng.uniform(lo, hi)
    return q, rng.uniform(-3, 3, tree.nq)


def evaluation_ns(fns: dict[str, ca.Function], tag: str, evaluations: int, repeats: int = 21) -> dict[str, float]:
    """Compiled time of one evaluation of each function (ns): a serial map over `evaluations` states, best of
    `repeats` calls."""
    from ciddp.planner.compiled import FastCall, compile_functions
    mapped = {k: f.map(f"{f.name()}_map", "serial", evaluations, [], []) for k, f in fns.items()}
    compiled, info = compile_functions(list(mapped.values()), tag)
    if not info.get("compiled"):
        raise RuntimeError(f"{tag}: no compiler, no timings")
    rng = np.random.default_rng(0)
    times = {}
    for key, f in mapped.items():
        g = compiled[f.name()]
        # numpy C-order (columns, rows) is CasADi's column-major (rows, columns)
        inputs = [rng.uniform(-1, 1, (g.size2_in(i), g.size1_in(i))) for i in range(g.n_in())]
        outputs = [np.zeros((g.size2_out(i), g.size1_out(i))) for i in range(g.n_out())]
        call = FastCall(g, inputs, outputs)
        best = math.inf
        for _ in range(repeats):
            start = time.perf_counter()
            call()
            best = min(best, time.perf_counter() - start)
        times[key] = best / evaluations * 1e9
    return times


def measure(name: str, path: Path, variants: dict, states: int, evaluations: int) -> list[dict]:
    tree = read_tree(path)
    B = RigidBodyTree(tree).actuation()
    rows = []
    for variant, build in variants.items():
        row = {"model": name, "nq": tree.nq, "variant": variant}
        try:
            system = build()
        except Exception as error:  # a library that cannot read the model: say why, in the table
            rows.append({**row, "note": f"{type(error).__name__}: {str(error).splitlines()[0]}"})
            continue
        tag = f"tree_bench_{name}_{variant.replace('-', '_')}"
        fns = functions(system, B, tag)
        row.update({f"err_{k}": v for k, v in errors_against_mujoco(path, fns, states).items()})
        row.update({f"n_{k}": f.n_instructions() for k, f in fns.items()})
        row.update({f"ns_{k}": v for k, v in evaluation_ns(fns, tag, evaluations).items()})
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    head = ("| model (nq) | variant | err M | err c | instr. M | instr. c | instr. step | instr. G "
            "| ns M | ns c | ns step | ns G |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        if "note" in r:
            lines.append(f"| {r['model']} ({r['nq']}) | {r['variant']} | {r['note']} |||||||||")
            continue
        lines.append(f"| {r['model']} ({r['nq']}) | {r['variant']} | {r['err_M']:.1e} | {r['err_c']:.1e} | "
                     f"{r['n_M']} | {r['n_c']} | {r['n_step']} | {r['n_G']} | {r['ns_M']:.0f} | {r['ns_c']:.0f} | "
                     f"{r['ns_step']:.0f} | {r['ns_G']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=100, help="random states for the errors")
    parser.add_argument("--evaluations", type=int, default=500, help="states per timed call")
    parser.add_argument("--models", nargs="*", type=Path,
                        default=sorted((REPO / "mjcf").glob("*.xml")) + [REPO / "tests" / "mjcf" / "skew.xml"],
                        help="MJCF files (default: the shipped ones and the tests' skew model)")
    parser.add_argument("--patch-adam", action="store_true",
                        help="apply upstream's fix of adam 0.5.0's prismatic joints (patch_adam_prismatic)")
    args = parser.parse_args(argv)
    if args.patch_adam:
        patch_adam_prismatic()
    # The bench's libraries are of no use to the planner: a private cache, removed at the end.
    with tempfile.TemporaryDirectory(prefix="tree-bench-") as cache:
        os.environ.setdefault("CIDDP_CACHE_DIR", cache)
        rows = []
        for path in args.models:
            rows += measure(path.stem, path, variants_of(path), args.states, args.evaluations)
            print(table([r for r in rows if r["model"] == path.stem]).split("\n", 2)[-1], flush=True)
    print(table(rows))


def variants_of(path: Path) -> dict:
    """The ways to build one MJCF's model, each a function that builds it (called by measure)."""
    tree = read_tree(path)
    return {"tree": lambda: tree_system(tree),
            "adam-mj": lambda: adam_system(tree, adam_from_mujoco(path, tree)),
            "adam-urdf": lambda: adam_system(tree, adam_from_urdf(tree))}


if __name__ == "__main__":
    main()
