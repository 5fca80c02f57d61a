r"""Rigid-body dynamics of a kinematic tree as CasADi SX expressions (numpy and casadi only).

The input is plain data shaped like :class:`ciddp.controller.mjcf_tree.Tree` (bodies,
1-DoF joints, sites, actuators, gravity; read from a compiled MJCF, but any
object with those fields will do: this module never imports MuJoCo). The
output is, as SX of the symbols q (nq) and qd (nq):

- forward kinematics: each body's world rotation R (3 x 3) and origin p (3);
- world positions of sites and body points and their translational
  Jacobians (3 x nq), a body's angular-velocity Jacobian (3 x nq), and the
  Jacobian of the material point at a world offset from a body point (a
  sphere foot's contact point, which rolls with its body);
- the joint-space inertia M(q) (nq x nq), composite-rigid-body algorithm,
  plus armature on the diagonal;
- the bias c(q, qd) (nq), recursive Newton-Euler, with the joints' springs
  and dampers, so that the equations of motion are

      M(q) qdd + c(q, qd) = B u + J^T f_contact,    B = gear on each motor's joint,

  c = (Coriolis, centrifugal, gravity) + damping qd + stiffness (q - springref).
  MuJoCo writes the same equation as M qacc + qfrc_bias = qfrc_passive +
  qfrc_actuator + ..., with qfrc_bias the first bracket and qfrc_passive =
  -damping qd - stiffness (q - springref): so c = qfrc_bias - qfrc_passive.

Maths (Featherstone, *Rigid Body Dynamics Algorithms*, 2008, chapters 2-6).
Spatial motion vectors m = (w, v) (angular first; v is the velocity of the
body-fixed point at the frame's origin), spatial forces f = (n, f) (moment
about the origin first). Every joint is its own node: node i has a parent
lambda(i), a pose in the parent's frame ``T_i(q_i) = P_i J_i(q_i)`` with P_i
the fixed placement (the body's pos and quat for the first joint of a body,
the identity for the joints after it: MuJoCo applies a body's joints in order,
each in the frame the ones before it left) and the joint's motion

    hinge about the unit axis e through the point a, angle t = q - ref:
        J = (Rot(e, t), a - Rot(e, t) a),   S = (e, a x e)
    slide along e, s = q - ref:
        J = (1, e s),                        S = (0, e)

(S is the motion subspace in the node's own frame; it does not depend on q.)
A body without joints is a node without a coordinate. A body's inertia sits on
its last node. With T_i = (R_i, p_i) (x_parent = R_i x_i + p_i) the Plücker
transforms from parent to node coordinates are, with E = R_i^T, r = p_i,

    X_i m     = (E w, E (v - r x w))                 motions
    X_i^T f   = (E^T n + r x E^T f, E^T f)           forces, node -> parent

A rigid-body inertia about the frame origin is (m, h = m c, I_o) with
I_o = I_c + m (|c|^2 1 - c c^T), acting as I (w, v) = (I_o w + h x v, m v - h x w).
The cross products are v x_m m' = (w x w', w x v' + v x w') and
v x_f f = (w x n + v x f, w x f).

RNEA (Table 5.1), gravity as a base acceleration a_0 = (0, -g):

    v_i = X_i v_lambda + S_i qd_i,   a_i = X_i a_lambda + S_i qdd_i + v_i x_m S_i qd_i
    f_i = I_i a_i + v_i x_f I_i v_i,   tau_i = S_i . f_i,   f_lambda += X_i^T f_i

CRBA (Table 6.2): composite inertias Ic_lambda += X_i^T Ic_i X_i leafwards to
root, then H_ii = S_i . Ic_i S_i, and H_ij = H_ji = S_j . F with F = Ic_i S_i
carried up the tree by X^T to each ancestor j. The composite transform is done
on (m, h, I_o): with (R, p) the node's pose in its parent and h' = R h,

    m -> m,   h -> h' + m p,   I_o -> R I_o R^T + m (|p|^2 1 - p p^T) + 2 (h'.p) 1 - h' p^T - p h'^T.

World frame: z up when gravity is (0, 0, -9.81), as MuJoCo's.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


# ---------------------------------------------------------------- small algebra
def quat_to_matrix(quat) -> np.ndarray:
    """Rotation (3 x 3) of a unit quaternion (w, x, y, z), numpy."""
    w, x, y, z = (float(c) for c in quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def axis_rotation(axis, angle: ca.SX) -> ca.SX:
    """Rot(e, t) = 1 + sin t [e]x + (1 - cos t) [e]x^2 (Rodrigues), 3 x 3; axis: unit 3-vector (numpy)."""
    K = ca.SX(_skew(np.asarray(axis, dtype=float)))
    return ca.SX.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * ca.mtimes(K, K)


def _skew(a):
    """[a]x (3 x 3) with [a]x b = a x b; a: numpy (3,) or SX (3)."""
    rows = [[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]
    return np.array(rows, dtype=float) if isinstance(a, np.ndarray) else ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _is_identity(R: np.ndarray) -> bool:
    return bool(np.array_equal(R, np.eye(3)))


@dataclass(frozen=True)
class _Inertia:
    """A rigid-body (or composite) inertia about a frame's origin: mass, h = m c (3), I_o (3 x 3)."""

    m: ca.SX
    h: ca.SX
    I: ca.SX

    def times(self, w: ca.SX, v: ca.SX) -> tuple[ca.SX, ca.SX]:
        """The spatial momentum (n, f) of the motion (w, v): (I_o w + h x v, m v - h x w)."""
        return ca.mtimes(self.I, w) + ca.cross(self.h, v), self.m * v - ca.cross(self.h, w)

    def __add__(self, other: "_Inertia") -> "_Inertia":
        return _Inertia(self.m + other.m, self.h + other.h, self.I + other.I)

    def to_parent(self, R: ca.SX, p: ca.SX) -> "_Inertia":
        """This inertia in the parent's coordinates, the frame's pose there being (R, p) (module docstring)."""
        h = ca.mtimes(R, self.h)
        I = (ca.mtimes([R, self.I, R.T]) + self.m * (ca.dot(p, p) * ca.SX.eye(3) - ca.mtimes(p, p.T))
             + 2 * ca.dot(h, p) * ca.SX.eye(3) - ca.mtimes(h, p.T) - ca.mtimes(p, h.T))
        return _Inertia(self.m, h + self.m * p, I)


def _body_inertia(body) -> _Inertia:
    """A body's inertia about its frame's origin from its mass, COM (body frame) and I_c (3 x 3, body frame)."""
    c, Ic = np.asarray(body.com, dtype=float), np.asarray(body.inertia, dtype=float)
    m = float(body.mass)
    return _Inertia(ca.SX(m), ca.SX(m * c), ca.SX(Ic + m * (c @ c * np.eye(3) - np.outer(c, c))))


@dataclass(frozen=True)
class _Node:
    """One joint (or a joint-less body) of the tree; the frames are described in the module docstring."""

    parent: int            # node index, -1: the world
    joint: object | None   # the Joint, None for a welded body's node
    R: ca.SX               # pose in the parent node's frame: x_parent = R x + p (3 x 3, 3)
    p: ca.SX
    S: tuple[ca.SX, ca.SX] | None  # motion subspace (angular, linear) in this frame, constant
    inertia: _Inertia | None       # the body's inertia on its last node, else None


# ---------------------------------------------------------------- the model
class RigidBodyTree:
    """Kinematics and dynamics of a tree of rigid bodies as SX functions of q, qd (nq each).

    tree: plain data shaped like :class:`ciddp.controller.mjcf_tree.Tree`. q[k] is the
    coordinate of ``tree.joints[k]`` (its MuJoCo qpos), qd = dq/dt.
    """

    def __init__(self, tree, q: ca.SX | None = None, qd: ca.SX | None = None):
        self.tree = tree
        self.nq = len(tree.joints)
        self.q = ca.SX.sym("q", self.nq) if q is None else q
        self.qd = ca.SX.sym("qd", self.nq) if qd is None else qd
        self.gravity = np.asarray(tree.gravity, dtype=float)
        self.nodes: list[_Node] = []
        self.body_node: list[int] = []   # each body's last node: its frame
        for body in tree.bodies:
            self._add_body(body)
        self._world_poses = self._forward_kinematics()

    # ------------------------------------------------------------ building the nodes
    def _add_body(self, body) -> None:
        parent = -1 if body.parent < 0 else self.body_node[body.parent]
        R_P, p_P = quat_to_matrix(body.quat), np.asarray(body.pos, dtype=float)
        joints = [self.tree.joints[j] for j in body.joints] or [None]
        for k, joint in enumerate(joints):
            placement = (R_P, p_P) if k == 0 else (np.eye(3), np.zeros(3))
            last = k == len(joints) - 1
            self.nodes.append(self._node(parent, joint, placement, _body_inertia(body) if last else None))
            parent = len(self.nodes) - 1
        self.body_node.append(parent)

    def _node(self, parent: int, joint, placement, inertia) -> _Node:
        R_P, p_P = placement
        if joint is None:
            R, p, S = ca.SX(R_P), ca.SX(p_P), None
        else:
            e = np.asarray(joint.axis, dtype=float)
            t = self.q[joint.index] - joint.ref
            if joint.kind == "hinge":
                a = np.asarray(joint.pos, dtype=float)
                rot = axis_rotation(e, t)
                R_J, p_J = rot, ca.SX(a) - ca.mtimes(rot, ca.SX(a))
                S = (ca.SX(e), ca.SX(np.cross(a, e)))
            elif joint.kind == "slide":
                R_J, p_J = ca.SX.eye(3), ca.SX(e) * t
                S = (ca.SX.zeros(3), ca.SX(e))
            else:
                raise ValueError(f"joint {joint.name!r}: kind {joint.kind!r} is neither hinge nor slide")
            # T = P J: skip multiplying by an identity placement (fewer SX nodes to fold).
            R = R_J if _is_identity(R_P) else ca.mtimes(ca.SX(R_P), R_J)
            p = (p_J if _is_identity(R_P) else ca.mtimes(ca.SX(R_P), p_J)) + ca.SX(p_P)
        return _Node(parent, joint, R, p, S, inertia)

    def _forward_kinematics(self) -> list[tuple[ca.SX, ca.SX]]:
        """(R, p) of every node in the world: R_w,i = R_w,parent R_i, p_w,i = p_w,parent + R_w,parent p_i."""
        poses = []
        for node in self.nodes:
            if node.parent < 0:
                poses.append((node.R, node.p))
            else:
                R0, p0 = poses[node.parent]
                poses.append((ca.mtimes(R0, node.R), p0 + ca.mtimes(R0, node.p)))
        return poses

    # ------------------------------------------------------------ kinematics
    def body_pose(self, body: int | str) -> tuple[ca.SX, ca.SX]:
        """(R (3 x 3), p (3)): the body frame's rotation to the world and its origin in the world."""
        return self._world_poses[self.body_node[self._body(body)]]

    def point(self, body: int | str, local) -> ca.SX:
        """World position (3) of the point fixed at ``local`` (3, m) in a body's frame."""
        R, p = self.body_pose(body)
        return p + ca.mtimes(R, ca.SX(np.asarray(local, dtype=float)))

    def point_jacobian(self, body: int | str, local) -> ca.SX:
        """d(world position of a body point)/dq (3 x nq): its velocity is this times qd."""
        return ca.jacobian(self.point(body, local), self.q)

    def site_position(self, name: str) -> ca.SX:
        """World position (3) of a site."""
        site = self.tree.site(name)
        return self.point(site.body, site.pos)

    def site_jacobian(self, name: str) -> ca.SX:
        """Translational Jacobian (3 x nq) of a site (MuJoCo's mj_jacSite jacp)."""
        return ca.jacobian(self.site_position(name), self.q)

    def angular_jacobian(self, body: int | str) -> ca.SX:
        """d(world angular velocity of a body)/d qd (3 x nq): each ancestor hinge's world axis in its column.

        A hinge's axis is fixed by its own rotation, so its world direction is R_w,i e of its own node.
        """
        J = ca.SX.zeros(3, self.nq)
        i = self.body_node[self._body(body)]
        while i >= 0:
            node = self.nodes[i]
            if node.joint is not None and node.joint.kind == "hinge":
                J[:, node.joint.index] = ca.mtimes(self._world_poses[i][0], node.S[0])
            i = node.parent
        return J

    def material_point_jacobian(self, body: int | str, local, offset) -> ca.SX:
        """Translational Jacobian (3 x nq) of the body's material point at ``offset`` (3, world axes, m; may be
        SX) from the body point ``local``: v = v_local + w x offset = (J_local - [offset]x J_w) qd.

        A sphere foot touches the ground at offset (0, 0, -radius) from its centre; friction acts on the
        material point there, which rolls with the body (docs/design.md, (C0), in 3-D).
        """
        d = ca.SX(np.asarray(offset, dtype=float)) if not isinstance(offset, ca.SX) else offset
        return self.point_jacobian(body, local) - ca.mtimes(_skew(d), self.angular_jacobian(body))

    def _body(self, body: int | str) -> int:
        return self.tree.body_index(body) if isinstance(body, str) else int(body)

    # ------------------------------------------------------------ dynamics
    def mass_matrix(self) -> ca.SX:
        """M(q) (nq x nq) by the composite-rigid-body algorithm, plus each joint's armature on the diagonal."""
        composite = [node.inertia for node in self.nodes]
        for i in reversed(range(len(self.nodes))):  # parents come before children: leaves first
            node = self.nodes[i]
            if node.parent >= 0 and composite[i] is not None:
                moved = composite[i].to_parent(node.R, node.p)
                parent = composite[node.parent]
                composite[node.parent] = moved if parent is None else parent + moved
        M = ca.SX.zeros(self.nq, self.nq)
        for i, node in enumerate(self.nodes):
            if node.joint is None or composite[i] is None:
                continue  # no coordinate, or nothing with mass beyond it (its column is zero)
            n, f = composite[i].times(*node.S)
            col = node.joint.index
            M[col, col] = ca.dot(node.S[0], n) + ca.dot(node.S[1], f)
            j = i
            while self.nodes[j].parent >= 0:
                n, f = self._force_to_parent(self.nodes[j], n, f)
                j = self.nodes[j].parent
                if self.nodes[j].joint is not None:
                    row = self.nodes[j].joint.index
                    M[row, col] = M[col, row] = ca.dot(self.nodes[j].S[0], n) + ca.dot(self.nodes[j].S[1], f)
        for joint in self.tree.joints:  # a geared motor's rotor adds inertia on its own joint alone
            M[joint.index, joint.index] += joint.armature
        return M

    def inverse_dynamics(self, qdd: ca.SX | None = None) -> ca.SX:
        """tau (nq) = M_rb(q) qdd + Coriolis/centrifugal + gravity, by RNEA; qdd (nq) None: zero (the rigid-body
        bias, MuJoCo's qfrc_bias).

        M_rb is the bodies' inertia alone: armature, springs and dampers are not in it (see
        :meth:`mass_matrix`, :meth:`bias`).
        """
        zero = ca.SX.zeros(3)
        v = [None] * len(self.nodes)
        a = [None] * len(self.nodes)
        f = [None] * len(self.nodes)
        for i, node in enumerate(self.nodes):
            if node.parent < 0:  # the world: at rest, accelerating upwards at -g (gravity as a base acceleration)
                v_par, a_par = (zero, zero), (zero, ca.SX(-self.gravity))
            else:
                v_par, a_par = v[node.parent], a[node.parent]
            vi, ai = self._motion_to_child(node, *v_par), self._motion_to_child(node, *a_par)
            if node.joint is not None:
                k = node.joint.index
                vJ = (node.S[0] * self.qd[k], node.S[1] * self.qd[k])
                vi = (vi[0] + vJ[0], vi[1] + vJ[1])
                cross = (ca.cross(vi[0], vJ[0]), ca.cross(vi[0], vJ[1]) + ca.cross(vi[1], vJ[0]))
                ai = (ai[0] + cross[0], ai[1] + cross[1])
                if qdd is not None:
                    ai = (ai[0] + node.S[0] * qdd[k], ai[1] + node.S[1] * qdd[k])
            v[i], a[i] = vi, ai
            f[i] = self._body_force(node.inertia, vi, ai)
        tau = ca.SX.zeros(self.nq)
        for i in reversed(range(len(self.nodes))):
            node = self.nodes[i]
            if node.joint is not None:
                tau[node.joint.index] = ca.dot(node.S[0], f[i][0]) + ca.dot(node.S[1], f[i][1])
            if node.parent >= 0:
                moved = self._force_to_parent(node, *f[i])
                f[node.parent] = (f[node.parent][0] + moved[0], f[node.parent][1] + moved[1])
        return tau

    def passive_force(self) -> ca.SX:
        """MuJoCo's qfrc_passive of the joints (nq): -damping qd - stiffness (q - springref)."""
        return ca.vertcat(*[-j.damping * self.qd[j.index] - j.stiffness * (self.q[j.index] - j.springref)
                            for j in self.tree.joints])

    def bias(self) -> ca.SX:
        """c(q, qd) (nq) = RNEA at qdd = 0 (Coriolis, centrifugal, gravity) - passive force.

        Equal to MuJoCo's qfrc_bias - qfrc_passive: M qdd + c = B u (+ J^T f).
        """
        return self.inverse_dynamics() - self.passive_force()

    def actuation(self) -> np.ndarray:
        """B (nq x nu): actuator k pushes its joint's coordinate with its gear."""
        B = np.zeros((self.nq, len(self.tree.actuators)))
        for k, act in enumerate(self.tree.actuators):
            B[self.tree.joints[act.joint].index, k] = act.gear
        return B

    # ------------------------------------------------------------ spatial transforms
    @staticmethod
    def _motion_to_child(node: _Node, w: ca.SX, v: ca.SX) -> tuple[ca.SX, ca.SX]:
        """X_i (w, v) = (E w, E (v - p x w)), E = R^T: a parent-frame motion in the node's coordinates."""
        E = node.R.T
        return ca.mtimes(E, w), ca.mtimes(E, v - ca.cross(node.p, w))

    @staticmethod
    def _force_to_parent(node: _Node, n: ca.SX, f: ca.SX) -> tuple[ca.SX, ca.SX]:
        """X_i^T (n, f) = (R n + p x R f, R f): a node-frame force in the parent's coordinates."""
        f_par = ca.mtimes(node.R, f)
        return ca.mtimes(node.R, n) + ca.cross(node.p, f_par), f_par

    @staticmethod
    def _body_force(inertia: _Inertia | None, v, a) -> tuple[ca.SX, ca.SX]:
        """f = I a + v x_f I v (the net force that gives the body its acceleration a at velocity v)."""
        if inertia is None:
            return ca.SX.zeros(3), ca.SX.zeros(3)
        n_a, f_a = inertia.times(*a)
        n_v, f_v = inertia.times(*v)
        w, lin = v
        return (n_a + ca.cross(w, n_v) + ca.cross(lin, f_v), f_a + ca.cross(w, f_v))
