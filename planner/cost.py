"""Quadratic tracking cost with soft state ranges, and optional gait-shaping terms.

Stage cost  l(x, u) = 1/2 (x - x_ref)^T P (x - x_ref) + 1/2 u^T R u + pen(x) [+ rock(x)]
terminal    l_N(x)  = 1/2 (x - x_ref)^T P_N (x - x_ref) + pen(x)
with diagonal P, R, P_N and the soft range penalty
pen(x) = w/2 * sum_i (max(0, x_i - hi_i)^2 + max(0, lo_i - x_i)^2),
which keeps states (a joint angle, a leg length) inside a range
without a hard constraint. The weights are runtime inputs of the compiled
functions: changing them never recompiles.

The pitch-rate term (optional; docs/design.md, "The pitch-rate term", (S1)-(S3)):
a Gauss-Newton residual that asks the base's pitch rate w = x_j (j: the
velocity state of the robot's pitch joint) to be +-W, either way round,

    r(x)    = (w^2 - W^2) / (2 W)                                          (S1)
    rock(x) = w_p/2 r^2

target W > 0 (rad/s), weight w_p >= 0. It is a function of the state alone:
no time, clock, phase or contact sequence. Near |w| = W, r ~ |w| - W; a trunk
that does not rock (w = 0) pays w_p W^2 / 8. Only x_j enters, so its
derivatives are one entry each:

    rock_x  = w_p r w / W                      (at x_j; zero elsewhere)     (S2)
    rock_xx ~ w_p (w / W)^2                    (Gauss-Newton)               (S3)

The exact second derivative, w_p (3 w^2 - W^2) / (2 W^2), is negative for
|w| < W / sqrt(3): there the term is a concave reward for rocking, a
maximum of the cost at w = 0. (S3) drops the r r'' part, which clips that
negative curvature: the GN value is >= 0 everywhere (0 at w = 0, where the
exact one is -w_p / 2) and never below the exact one where that is
positive. So l_xx stays diagonal and positive semi-definite, and the
backward pass needs neither a dense Hessian nor more regularisation.

The term exists in the generated code only when a planner is built for it
(``rocking``: the index j, for a scenario whose pitch_rate_weight > 0): its
two parameters (w_p, W) then follow the others in the parameter vector.
Without it the functions, the parameter vector and the generated C are
exactly those of the cost without the term.

The height-pair term (optional; docs/design.md, "The height-pair term", (H1)-(H3)):
for chosen pairs (a, b) of contacts, the difference of their heights above the
ground, phi_a(q) - phi_b(q), is asked to be zero:

    r_k(q)  = phi_a(q) - phi_b(q)             (pair k = (a, b))              (H1)
    pair(x) = w_h/2 sum_k r_k^2

a time-free cost that shapes a gait without naming one: the diagonal pairs of a
quadruped (FL-RR, FR-RL) held level with each other make feet move as a trot's do,
the left-right pairs a bound's, all four a pronk's. Its derivatives are Gauss-Newton,

    pair_x  = w_h sum_k r_k j_k,   j_k = d r_k / dx (zero on the velocities)  (H2)
    pair_xx ~ sum_k (sqrt(w_h) j_k)(sqrt(w_h) j_k)^T                        (H3)

with w_h one weight per pair; a dense but low-rank Hessian (rank <= the number of pairs): the stage functions
give its factor, the rows sqrt(w_h) j_k^T ("lxr", rows x nx), and the backward
pass adds lxr^T lxr to Q_xx.

The clearance term (optional; (H4)-(H5)) asks each of chosen contacts to be at
least H above the ground:

    c_i(q)  = min(phi_i(q) - H, 0)                                              (H4)
    clear(x) = w_c/2 sum_i c_i^2,  clear_x = w_c sum_i c_i dphi_i/dx,
    factor rows sqrt(w_c) [phi_i < H] dphi_i/dx                                 (H5)

a pull on every foot that is down, strongest on the ground, that the weight the
feet must carry resists: it prices stance, so that the planner keeps stances short
and lifts its feet in swing. It has a gradient with every foot down, where a
symmetric term in the feet's height differences has none. With the diagonal pairs
held level (H1) the feet lift in diagonal pairs.

The support term (optional; (H6)) asks that of two groups of contacts A and B
(a trot's two diagonal pairs) one is always down: the mean height of the lower
group,

    s(q) = min(mean_A phi, mean_B phi),   support(x) = w_s/2 s^2               (H6)

prices a flight of both. With (H4) pricing each stance, the cheapest way to move
is then one group down at a time, the groups taking turns as the legs' reach ends
each stance.
The foot-placement term (optional; (H7)-(H8)) asks each of chosen contacts to stay
where the reference's posture puts it horizontally relative to the base: with
p_i(q) the contact point's and p_b(q) the base point's horizontal world position
(x, y; x for a planar robot) and R(psi) the rotation by the base's yaw psi = q_yaw
(the heading frame; the world's for a robot without a yaw joint),

    d_i(q) = R(psi)^T (p_i(q) - p_b(q)),   r_i(x) = d_i(q) - d_i(q_ref)        (H7)
    place(x) = w_f/2 sum_i |r_i|^2

with q_ref the configuration of the stage's reference x_ref (a constant of the
stage: only x is differentiated). It is a function of the state and the reference
alone, no time or phase: a foot in stance at trunk speed v falls behind its place
by v per second, so a stance of length T costs ~ (v T)^2 per knot, growing with T,
and a foot that swings ahead pays. Its derivatives are Gauss-Newton, as (H2)-(H3),

    place_x = w_f sum_i J_i^T r_i,   J_i = dr_i/dx (zero on the velocities),
    factor rows sqrt(w_f) J_i (one per horizontal axis and contact)             (H8)

The slip term (optional; (H9)-(H10)) prices a foot's horizontal velocity near the
ground: with v_i(x) = T_i(q) qd the tangential velocity of the point friction acts
on (the contact Jacobian's tangential rows) and a gate that is 1 on the ground and
0 from a height h0 up,

    g_i(q) = max(0, 1 - phi_i(q) / h0),   e_i(x) = g_i(q) v_i(x)                (H9)
    slip(x) = w_v/2 sum_i |e_i|^2,  slip_x = w_v sum_i E_i^T e_i,
    factor rows sqrt(w_v) E_i,  E_i = de_i/dx (one per horizontal axis and contact)  (H10)

A foot may then move only by lifting it: without it the plan can shuffle a foot in
stance forward a few centimetres a knot at a millimetre's height, under the
friction box's slip, which no plant follows and which voids (H7)'s price of a long
stance. A function of the state alone, no time or phase.

The terms are in the stage cost only (not the terminal), and in the code only when
their contacts are named (compile-time: HeightShaping); their weights are run-time
parameters after the others, so one build serves every weighting, zeros included.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ciddp.planner.settings import check as check_settings
from ciddp.planner.settings import compile_time, length_of, run_time

# Bounds beyond this are "no bound"; kept finite so 0 * bound is never NaN.
NO_BOUND = 1e9


def _ranged(weights: "CostWeights") -> tuple[int, ...]:
    """The compiled part of the soft bounds: the states that have one (bounded_states)."""
    return bounded_states(weights, len(weights.state))


def _rocking(weights: "CostWeights") -> bool:
    """The compiled part of the pitch-rate term: whether it is in the code at all."""
    return weights.pitch_rate_weight > 0


@dataclass(frozen=True)
class HeightShaping:
    """The compiled part of the height terms: the contacts (indices) they compare.

    pairs: (a, b) per term (H1); clearance: the contacts of (H4); support: the two groups (A, B)
    of (H6); placement: the contacts of (H7); slip: the contacts of (H9); () for none. heading: the index in q of the base's
    yaw, whose frame (H7) measures in (None: the world's); horizontal_axes: 2 in space, 1 planar."""

    pairs: tuple[tuple[int, int], ...] = ()
    clearance: tuple[int, ...] = ()
    support: tuple[tuple[int, ...], ...] = ()
    placement: tuple[int, ...] = ()
    heading: int | None = None
    horizontal_axes: int = 2
    slip: tuple[int, ...] = ()

    @property
    def rows(self) -> int:
        """Rows of the Gauss-Newton factor lxr: one per pair, one per cleared contact, one for support,
        one per horizontal axis of each placed and each slip contact."""
        return (len(self.pairs) + len(self.clearance) + (1 if self.support else 0)
                + self.horizontal_axes * (len(self.placement) + len(self.slip)))

    @property
    def parameters(self) -> int:
        """Entries of the parameter vector: w_h per pair, (w_c, H) with the clearance, w_s with support,
        w_f with placement, (w_v, h0) with slip."""
        return (PAIR_PARAMETERS * len(self.pairs) + (CLEARANCE_PARAMETERS if self.clearance else 0)
                + (SUPPORT_PARAMETERS if self.support else 0) + (PLACEMENT_PARAMETERS if self.placement else 0)
                + (SLIP_PARAMETERS if self.slip else 0))

    def __bool__(self) -> bool:
        return self.rows > 0

    def check(self, n_contacts: int) -> None:
        """ValueError naming a pair or group that is not made of distinct contacts among n_contacts."""
        for pair in self.pairs:
            if len(pair) != 2 or pair[0] == pair[1] or not all(0 <= c < n_contacts for c in pair):
                raise ValueError(f"height pair {pair}: not two different contacts of {n_contacts}")
        for kind, contacts in (("clearance", self.clearance), ("placement", self.placement), ("slip", self.slip)):
            if len(set(contacts)) != len(contacts) or not all(0 <= c < n_contacts for c in contacts):
                raise ValueError(f"{kind} contacts {contacts}: not distinct contacts of {n_contacts}")
        if self.horizontal_axes not in (1, 2):
            raise ValueError(f"horizontal_axes {self.horizontal_axes}: 1 (planar) or 2 (in space)")
        if self.support:
            members = [c for group in self.support for c in group]
            if (len(self.support) != 2 or not all(self.support) or len(set(members)) != len(members)
                    or not all(0 <= c < n_contacts for c in members)):
                raise ValueError(f"support groups {self.support}: not two disjoint, non-empty groups of the "
                                 f"{n_contacts} contacts")


NO_SHAPING = HeightShaping()


@dataclass(frozen=True)
class CostWeights:
    """Diagonal weights and soft state ranges. Scenario table: [cost].

    Every value is run-time (the "w" argument of the compiled functions); which states have a
    soft bound, and whether the pitch-rate term is on, are compiled (the code covers those only)."""

    # run-time: diag(P)
    state: tuple[float, ...] = run_time(rule=">= 0", length="nx")
    # run-time: diag(R): positive definite
    control: tuple[float, ...] = run_time(rule="> 0", length="nu")
    # run-time: diag(P_N); None: as state
    terminal: tuple[float, ...] | None = run_time(None, ">= 0", length="nx")
    # run-time values, soft bounds (None: none); compiled part: which states are bounded
    state_lower: tuple[float, ...] | None = run_time(None, finite=False, length="nx", compiled=_ranged)
    # run-time values; compiled part: which states are bounded
    state_upper: tuple[float, ...] | None = run_time(None, finite=False, length="nx", compiled=_ranged)
    # run-time: w of the soft range penalty
    range_weight: float = run_time(1000.0, ">= 0")
    # run-time: w_p of the pitch-rate term (S1); compiled part: whether it is on (absent at 0)
    pitch_rate_weight: float = run_time(0.0, ">= 0", compiled=_rocking)
    # run-time: W (rad/s), the pitch rate either way round that the term asks for
    pitch_rate_target: float = run_time(4.0, "> 0")
    # run-time: w_h of the height-pair term (H1), one per pair of height_pairs
    height_pair_weights: tuple[float, ...] = run_time((), ">= 0")
    # compile-time: the pairs of contacts (by name) whose heights (H1) asks equal, e.g. [["FL", "RR"]];
    # the term is in the code when any is named
    height_pairs: tuple[tuple[str, str], ...] = compile_time(())

    # run-time: w_c of the clearance term (H4)
    clearance_weight: float = run_time(0.0, ">= 0")
    # run-time: H (m), the height above the ground that (H4) asks of each of its contacts
    clearance_target: float = run_time(0.05, "> 0")
    # compile-time: the contacts (by name) of (H4), e.g. ["FL", "FR", "RL", "RR"]; in the code when named
    clearance_contacts: tuple[str, ...] = compile_time(())

    # run-time: w_s of the support term (H6)
    support_weight: float = run_time(0.0, ">= 0")
    # compile-time: the two groups of contacts (by name) of (H6), e.g. [["FL", "RR"], ["FR", "RL"]]; in the
    # code when named
    support_groups: tuple[tuple[str, ...], ...] = compile_time(())

    # run-time: w_f of the foot-placement term (H7)
    placement_weight: float = run_time(0.0, ">= 0")
    # compile-time: the contacts (by name) of (H7), e.g. ["FL", "FR", "RL", "RR"]; in the code when named
    placement_contacts: tuple[str, ...] = compile_time(())

    # run-time: w_v of the slip term (H9)
    slip_weight: float = run_time(0.0, ">= 0")
    # run-time: h0 (m), the height from which (H9) leaves a foot's horizontal velocity free
    slip_height: float = run_time(0.01, "> 0")
    # compile-time: the contacts (by name) of (H9), e.g. ["FL", "FR", "RL", "RR"]; in the code when named
    slip_contacts: tuple[str, ...] = compile_time(())

    @property
    def shaped(self) -> bool:
        """Whether any height, placement or slip term is named (its planner is built with them:
        controller.experiment.height_shaping)."""
        return bool(self.height_pairs or self.clearance_contacts or self.support_groups or self.placement_contacts
                    or self.slip_contacts)

    @property
    def rocking(self) -> bool:
        """Whether the pitch-rate term is on (its planner must be built with it)."""
        return self.pitch_rate_weight > 0

    def check(self, nx: int, nu: int) -> None:
        """Raise ValueError naming the field when a length or a rule is broken."""
        if len(self.height_pair_weights) != len(self.height_pairs):
            raise ValueError(f"cost.height_pair_weights: one per pair of cost.height_pairs "
                             f"({len(self.height_pairs)}), got {len(self.height_pair_weights)}")
        lengths = {"nx": nx, "nu": nu}
        for f in dataclasses.fields(self):
            value, n = getattr(self, f.name), lengths.get(length_of(f))
            if value is not None and n is not None and len(value) != n:
                raise ValueError(f"cost.{f.name}: must have {n} entries, got {len(value)}")
        check_settings(self, "cost")

    def vector(self, nx: int, nu: int, rocking: bool = False, shaping: HeightShaping = NO_SHAPING) -> np.ndarray:
        """The flat parameter vector the compiled functions take: [P, R, P_N, lo, hi, w]
        (rocking: for a planner built with the pitch-rate term, [..., w_p, W]; shaping: with the
        height terms, [..., w_h] with pairs, then [..., w_c, H] with the clearance, then [..., w_s]
        with the support term, then [..., w_f] with the placement term, then [..., w_v, h0] with the slip
        term)."""
        self.check(nx, nu)
        if self.rocking and not rocking:
            raise ValueError("cost.pitch_rate_weight > 0 needs a planner built with the pitch-rate term")
        built = (len(shaping.pairs), len(shaping.clearance), len(shaping.support), len(shaping.placement),
                 len(shaping.slip))
        named = (len(self.height_pairs), len(self.clearance_contacts), len(self.support_groups),
                 len(self.placement_contacts), len(self.slip_contacts))
        if built != named:
            raise ValueError(f"cost: height terms on {named[0]} pairs, {named[1]} clearance contacts, "
                             f"{named[2]} support groups, {named[3]} placed and {named[4]} slip contacts need a "
                             f"planner built with them (built: {built})")
        lo = np.full(nx, -NO_BOUND) if self.state_lower is None else np.clip(self.state_lower, -NO_BOUND, NO_BOUND)
        hi = np.full(nx, NO_BOUND) if self.state_upper is None else np.clip(self.state_upper, -NO_BOUND, NO_BOUND)
        terminal = self.state if self.terminal is None else self.terminal
        rock = [self.pitch_rate_weight, self.pitch_rate_target] if rocking else []
        pair = list(self.height_pair_weights) if shaping.pairs else []
        clear = [self.clearance_weight, self.clearance_target] if shaping.clearance else []
        support = [self.support_weight] if shaping.support else []
        place = [self.placement_weight] if shaping.placement else []
        slip = [self.slip_weight, self.slip_height] if shaping.slip else []
        return np.concatenate([self.state, self.control, terminal, lo, hi, [self.range_weight], rock,
                               pair, clear, support, place, slip]).astype(float)


ROCK_PARAMETERS = 2         # w_p, W
PAIR_PARAMETERS = 1         # w_h, per pair
CLEARANCE_PARAMETERS = 2    # w_c, H
SUPPORT_PARAMETERS = 1      # w_s
PLACEMENT_PARAMETERS = 1    # w_f
SLIP_PARAMETERS = 2         # w_v, h0


def parameter_count(nx: int, nu: int, rocking: bool = False, shaping: HeightShaping = NO_SHAPING) -> int:
    return 4 * nx + nu + 1 + (ROCK_PARAMETERS if rocking else 0) + shaping.parameters


def split(w, nx: int, nu: int):
    """Symbolic (P, R, P_N, lo, hi, weight) from the flat parameter vector."""
    P, R = w[0:nx], w[nx:nx + nu]
    PN = w[nx + nu:2 * nx + nu]
    lo, hi = w[2 * nx + nu:3 * nx + nu], w[3 * nx + nu:4 * nx + nu]
    return P, R, PN, lo, hi, w[4 * nx + nu]


def bounded_states(weights: CostWeights, nx: int) -> tuple[int, ...]:
    """Indices of the states that have a finite soft bound in these weights."""
    lo = weights.state_lower or (-np.inf,) * nx
    hi = weights.state_upper or (np.inf,) * nx
    return tuple(i for i in range(nx) if -NO_BOUND < lo[i] or hi[i] < NO_BOUND)


def _range_penalty(x, lo, hi, weight, ranged):
    """Value, gradient and (diagonal) Hessian of the soft range penalty.

    Only the states in `ranged` are penalised: fixing that set when the
    functions are built keeps unbounded states out of the generated code.
    """
    nx = x.numel()
    grad, hess = ca.SX.zeros(nx), ca.SX.zeros(nx)
    value = 0
    for i in ranged:
        over, under = ca.fmax(x[i] - hi[i], 0), ca.fmax(lo[i] - x[i], 0)
        value += 0.5 * weight * (over * over + under * under)
        grad[i] = weight * (over - under)
        hess[i] = weight * ((x[i] > hi[i]) + (x[i] < lo[i]))
    return value, grad, hess


def pitch_rate_term(x, w, nx: int, nu: int, state: int):
    """Value, gradient and Gauss-Newton (diagonal) Hessian of the pitch-rate term (S1)-(S3), as SX.

    state: the index j of the pitch rate in x; w: a parameter vector with the term's (w_p, W)."""
    base = parameter_count(nx, nu)
    weight, target = w[base], w[base + 1]
    rate = x[state]
    r = (rate * rate - target * target) / (2 * target)      # (S1)
    g = rate / target                                        # dr/dx_j
    grad, hess = ca.SX.zeros(nx), ca.SX.zeros(nx)
    grad[state] = weight * r * g                             # (S2)
    hess[state] = weight * g * g                             # (S3)
    return 0.5 * weight * r * r, grad, hess


def heading_offsets(horizontal, base, q, heading: int | None):
    """d(q) of (H7), (K, axes) as SX: each contact's horizontal position relative to the base point, in the
    frame turned by q[heading] (the yaw; None: the world's). horizontal (K, axes), base (axes,): SX of q."""
    relative = horizontal - ca.repmat(ca.reshape(base, 1, -1), horizontal.size1(), 1)
    if heading is None or horizontal.size2() == 1:
        return relative
    c, s = ca.cos(q[heading]), ca.sin(q[heading])
    dx, dy = relative[:, 0], relative[:, 1]
    return ca.horzcat(c * dx + s * dy, c * dy - s * dx)      # R(psi)^T (p_i - p_b)


def height_terms(x, w, nx: int, nu: int, heights, shaping: HeightShaping, rocking: bool = False,
                 offsets=None, offsets_ref=None, slips=None):
    """Value, gradient and Gauss-Newton factor (rows, shaping.rows x nx) of the height terms (H1)-(H6),
    the placement term (H7)-(H8) and the slip term (H9)-(H10), as SX.

    heights: the contacts' heights phi (K,) as SX of x; offsets: d(q) of (H7) (K, axes) as SX of x, and
    offsets_ref: d(q_ref), as SX free of x (both needed with shaping.placement); slips: v(x) of (H9),
    (K, axes) as SX of x (needed with shaping.slip); w: a parameter vector with the terms' parameters
    last (after the pitch-rate term's, when rocking)."""
    at = parameter_count(nx, nu, rocking)
    value, grad, rows = 0, ca.SX.zeros(nx), []
    for a, b in shaping.pairs:
        weight, at = w[at], at + PAIR_PARAMETERS
        r = heights[a] - heights[b]                                  # (H1)
        j = ca.jacobian(r, x).T
        value += 0.5 * weight * r * r
        grad += weight * r * j                                       # (H2)
        rows.append(ca.sqrt(weight) * j.T)                           # (H3)
    if shaping.clearance:
        weight, target = w[at], w[at + 1]
        for i in shaping.clearance:
            below = heights[i] < target
            c = ca.fmin(heights[i] - target, 0)                      # (H4)
            j = ca.jacobian(heights[i], x).T
            value += 0.5 * weight * c * c
            grad += weight * c * j                                   # (H5)
            rows.append(ca.sqrt(weight) * below * j.T)
        at += CLEARANCE_PARAMETERS
    if shaping.support:
        weight = w[at]
        group_a, group_b = shaping.support
        mean_a = sum(heights[c] for c in group_a) / len(group_a)
        mean_b = sum(heights[c] for c in group_b) / len(group_b)
        s = ca.fmin(mean_a, mean_b)                                  # (H6)
        j = ca.if_else(mean_a < mean_b, ca.jacobian(mean_a, x), ca.jacobian(mean_b, x)).T
        value += 0.5 * weight * s * s
        grad += weight * s * j
        rows.append(ca.sqrt(weight) * j.T)
        at += SUPPORT_PARAMETERS
    if shaping.placement:
        if offsets is None or offsets_ref is None:
            raise ValueError("the placement term needs the contacts' offsets d(q) and d(q_ref) (H7)")
        weight = w[at]
        for i in shaping.placement:
            for axis in range(shaping.horizontal_axes):
                r = offsets[i, axis] - offsets_ref[i, axis]          # (H7)
                j = ca.jacobian(r, x).T
                value += 0.5 * weight * r * r
                grad += weight * r * j                               # (H8)
                rows.append(ca.sqrt(weight) * j.T)
        at += PLACEMENT_PARAMETERS
    if shaping.slip:
        if slips is None:
            raise ValueError("the slip term needs the contacts' tangential velocities v(x) (H9)")
        weight, floor = w[at], w[at + 1]
        for i in shaping.slip:
            gate = ca.fmax(0, 1 - heights[i] / floor)
            for axis in range(shaping.horizontal_axes):
                e = gate * slips[i, axis]                            # (H9)
                j = ca.jacobian(e, x).T
                value += 0.5 * weight * e * e
                grad += weight * e * j                               # (H10)
                rows.append(ca.sqrt(weight) * j.T)
    return value, grad, ca.vertcat(*rows)


def stage(x, u, x_ref, w, nx: int, nu: int, ranged=None, rocking=None):
    """(l, l_x, l_u, diag l_xx, diag l_uu) of the stage cost, as SX.

    ranged: the state indices the soft range penalty may act on (None: all).
    rocking: None (no pitch-rate term), or the index of the pitch rate in x, the term then on
    (w has its parameters, parameter_count(nx, nu, True)).
    """
    P, R, _, lo, hi, weight = split(w, nx, nu)
    e = x - x_ref
    pen, pen_x, pen_xx = _range_penalty(x, lo, hi, weight, range(nx) if ranged is None else ranged)
    value = 0.5 * ca.dot(P * e, e) + 0.5 * ca.dot(R * u, u) + pen
    if rocking is None:
        return value, P * e + pen_x, R * u, P + pen_xx, R
    rock, rock_x, rock_xx = pitch_rate_term(x, w, nx, nu, rocking)
    return value + rock, P * e + pen_x + rock_x, R * u, P + pen_xx + rock_xx, R


def terminal(x, x_ref, w, nx: int, nu: int, ranged=None):
    """(l_N, l_N x, diag l_N xx) of the terminal cost, as SX."""
    _, _, PN, lo, hi, weight = split(w, nx, nu)
    e = x - x_ref
    pen, pen_x, pen_xx = _range_penalty(x, lo, hi, weight, range(nx) if ranged is None else ranged)
    return 0.5 * ca.dot(PN * e, e) + pen, PN * e + pen_x, PN + pen_xx
