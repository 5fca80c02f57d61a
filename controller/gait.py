"""Contact events from the plant's normal force, and the gait they make.

The plant's normal force on each contact (``trace.force[:, k, 0]``, N, over plant
step i) says what a foot does; its height does not (a foot can leave the ground
by less than a centimetre, or rest on it while the height reads 1 cm). So:

- a contact is **loaded** in a step when its normal force is >= LOADED_N (1 N);
- a **swing** is a run of unloaded steps lasting >= MIN_UNLOADED_S (20 ms); it
  ends at the **touchdown**, the first later step whose force exceeds
  TOUCHDOWN_N (5 N). The gap between the two thresholds is hysteresis: a force
  that creeps back to 1-5 N (a toe dragging) does not end the swing. A swing
  still open at the end of the run has no touchdown;
- a **flight** is a run of >= MIN_UNLOADED_S in which *every* contact is unloaded.

The gait table (:func:`gait_table`) is built from the touchdowns: the stride
(median time between successive touchdowns of a contact, pooled over the
contacts), per contact the duty factor (loaded fraction over the strides) and
the touchdown phase relative to the first contact (a circular mean, in [0, 1)),
and a pattern name decided from them (:func:`gait_pattern`), and the support
fractions (:func:`support_fractions`): of all plant steps, those with only front
contacts loaded, only hind ones, both ends, none.

Which contacts are front or hind, left or right, comes from the robot's data, never its
name: :func:`contact_layout` places each contact's point at the robot's standing pose;
contacts ahead of the contacts' mean x are the front, and for a 3-D robot those beside
the mean y on its +y side are the left. A planar robot (points are x, z) has no sides, so
trot and pace are never named for it. :func:`contact_groups` names the sets of contacts
the per-group figures are about (front, hind, left, right, the two diagonals, all):
:func:`touchdown_offset` (how far apart in strides the touchdowns of two groups, or of
the members of one, lie), :func:`longest_unloaded` (the longest stretch with a whole
group off the ground) and, per flight, :func:`flight_spreads` (how far apart the
contacts left the ground and landed again).

Time conventions: event indices are plant steps (force[i] acts over step i,
from t[i] to t[i] + dt), so an event at step i happens at t[i].
"""

from __future__ import annotations

import numpy as np

LOADED_N = 1.0          # N: a contact with at least this normal force carries load
TOUCHDOWN_N = 5.0       # N: a swing ends when the force rises above this (hysteresis above LOADED_N)
MIN_UNLOADED_S = 0.02   # s: shorter unloading is contact chatter, not a swing or a flight
PHASE_TOL = 0.1         # strides: in phase within 0.1 (circular); half a stride apart within 0.1 of 0.5
MIN_COHERENCE = 0.5     # a contact's touchdown phases with a mean resultant length below this
                        # are too scattered to name a gait ("other")
MIN_TOUCHDOWNS = 3      # a periodic gait needs this many touchdowns of every contact (two strides);
                        # fewer (a rear's one landing of the front foot) name no pattern
_EPS_S = 1e-9           # k * dt compared with a threshold in seconds

PATTERNS = ("stand", "hop", "pronk", "bound", "trot", "pace", "other")


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as half-open index ranges [start, stop)."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def long_runs(mask: np.ndarray, dt: float) -> list[tuple[int, int]]:
    """The runs of True that last at least MIN_UNLOADED_S (k steps last k * dt)."""
    return [(a, b) for a, b in true_runs(mask) if (b - a) * dt >= MIN_UNLOADED_S - _EPS_S]


def loaded(normal: np.ndarray) -> np.ndarray:
    """normal[T, K] (N) -> bool [T, K]: the contact carries load in the step."""
    return np.asarray(normal) >= LOADED_N


def swings(normal: np.ndarray, dt: float) -> list[tuple[int, int]]:
    """One contact's swings, normal[T] (N) -> [(start, touchdown)], step indices.

    A swing starts an unloaded run of >= MIN_UNLOADED_S and lasts to the first later
    step with force > TOUCHDOWN_N (its touchdown), or to T when none comes.
    """
    normal = np.asarray(normal)
    above = np.flatnonzero(normal > TOUCHDOWN_N)
    found: list[tuple[int, int]] = []
    for a, b in long_runs(normal < LOADED_N, dt):
        if found and a < found[-1][1]:
            continue  # this unloading is inside a swing that has not touched down yet
        later = above[above >= b]
        found.append((a, int(later[0]) if len(later) else len(normal)))
    return found


def flight_runs(normal: np.ndarray, dt: float) -> list[tuple[int, int]]:
    """normal[T, K] (N) -> the flights [(start, stop)]: every contact unloaded for >= MIN_UNLOADED_S."""
    normal = np.asarray(normal)
    if normal.shape[1] == 0:
        return []
    return long_runs(np.all(normal < LOADED_N, axis=1), dt)


def clearance(height: np.ndarray, contact_swings: list[tuple[int, int]]) -> list[float]:
    """The highest point of each swing: height[T] (m, after each step) -> [max per swing] (m)."""
    return [float(np.max(height[a:b])) for a, b in contact_swings if b > a]


# ----------------------------------------------------------------------------- gait
def contact_layout(robot) -> dict:
    """Where the robot's contacts sit at its standing pose: {"x": [K] m, "front": [K] bool, "left": [K] bool | None}.

    front: ahead of the contacts' mean x (a single contact, or contacts level in x, have no
    front). left: on the +y side of the contacts' mean y, for a 3-D robot whose contacts are
    spread in y; None for a planar robot (no lateral coordinate) or contacts level in y.
    """
    q = np.asarray(robot.standing[:robot.nq], dtype=float)[None, :]
    points = robot.points_along(q)
    at = np.array([points[c.point][0] for c in robot.contacts]).reshape(len(robot.contacts), -1)
    x = at[:, 0]
    front = x > np.mean(x) + 1e-9 if len(x) else np.zeros(0, dtype=bool)
    left = None
    if robot.dim == 3 and len(x):
        beside = at[:, 1] > np.mean(at[:, 1]) + 1e-9
        left = beside.tolist() if beside.any() else None
    return {"x": x.tolist(), "front": front.tolist(), "left": left}


# The groups the per-group figures name, and the pairs of opposite groups compared.
GROUPS = ("all", "front", "hind", "left", "right", "front_left_diagonal", "front_right_diagonal")
OPPOSITE_GROUPS = {"front_vs_hind": ("front", "hind"), "left_vs_right": ("left", "right"),
                   "diagonal_vs_diagonal": ("front_left_diagonal", "front_right_diagonal")}


def contact_groups(layout: dict) -> dict[str, list[int]]:
    """The contacts of each of GROUPS, as indices, from contact_layout.

    front and hind are empty when the contacts have no front; left, right and the diagonals
    (front_left_diagonal: the front-left contacts with the hind-right ones; front_right_diagonal:
    front-right with hind-left) are empty without sides.
    """
    K = len(layout["front"])
    front = [bool(f) for f in layout["front"]]
    ends = any(front)
    groups = {"all": list(range(K)),
              "front": [k for k in range(K) if ends and front[k]],
              "hind": [k for k in range(K) if ends and not front[k]]}
    left = layout.get("left")
    sides = left is not None and ends
    groups.update({
        "left": [k for k in range(K) if left is not None and left[k]],
        "right": [k for k in range(K) if left is not None and not left[k]],
        "front_left_diagonal": [k for k in range(K) if sides and front[k] == left[k]],
        "front_right_diagonal": [k for k in range(K) if sides and front[k] != left[k]]})
    return groups


def touchdown_offset(times: list[np.ndarray], group_a: list[int], group_b: list[int],
                     stride: float | None) -> float | None:
    """How far apart the touchdowns of two groups lie, in strides: for every ordered pair of
    distinct contacts, one from each group (both ways), each touchdown of the first against the
    nearest touchdown of the second in time; the median of all those distances over `stride`.

    Called with one group twice, it says how closely its members land together. The distance
    is not wrapped: a contact that skips a stride is a whole stride from its partner there.
    None without a stride, with fewer than two contacts, or when a contact of the pairs never
    touches down (the groups cannot be said to land together or apart).
    """
    one_way = {(i, j) for i in group_a for j in group_b if i != j}
    pairs = sorted(one_way | {(j, i) for i, j in one_way})
    if stride is None or not pairs or any(len(times[k]) == 0 for pair in pairs for k in pair):
        return None
    nearest = [np.min(np.abs(times[i][:, None] - times[j][None, :]), axis=1) for i, j in pairs]
    return float(np.median(np.concatenate(nearest)) / stride)


def touchdown_offsets(times: list[np.ndarray], groups: dict[str, list[int]], stride: float | None) -> dict:
    """touchdown_offset within each group (its members against each other) and between the
    OPPOSITE_GROUPS, in strides; None where a group has fewer than two contacts or is empty."""
    within = {name: touchdown_offset(times, members, members, stride) for name, members in groups.items()}
    between = {name: touchdown_offset(times, groups[a], groups[b], stride) if groups[a] and groups[b] else None
               for name, (a, b) in OPPOSITE_GROUPS.items()}
    return within | between


def longest_unloaded(normal: np.ndarray, dt: float, groups: dict[str, list[int]]) -> dict:
    """Per group, the longest run of steps (s) with every member unloaded (< LOADED_N); 0.0 if
    never, None for an empty group. A single loaded step ends a run: "at a stretch"."""
    unloaded = ~loaded(normal)
    return {name: None if not members else
            float(max(((b - a) * dt for a, b in true_runs(np.all(unloaded[:, members], axis=1))), default=0.0))
            for name, members in groups.items()}


def flight_spreads(normal: np.ndarray, dt: float, flight: tuple[int, int]) -> dict:
    """How together the contacts left the ground and landed for one flight (start, stop), in s.

    liftoff_spread_s: the last contact's lift-off (the flight's start) less the first one's,
    a contact's lift-off being the start of its unloaded run (< LOADED_N) that the flight is in;
    touchdown_spread_s: the last contact's touchdown after the flight (its first step > TOUCHDOWN_N)
    less the first one's, None when some contact has not landed by the end of the run.
    """
    normal = np.asarray(normal)
    a, b = flight
    liftoffs, touchdowns = [], []
    for k in range(normal.shape[1]):
        before = np.flatnonzero(normal[:a, k] >= LOADED_N)
        liftoffs.append(int(before[-1]) + 1 if len(before) else 0)
        after = np.flatnonzero(normal[b:, k] > TOUCHDOWN_N)
        touchdowns.append(b + int(after[0]) if len(after) else None)
    landed = None not in touchdowns
    return {"liftoff_spread_s": float((max(liftoffs) - min(liftoffs)) * dt),
            "touchdown_spread_s": float((max(touchdowns) - min(touchdowns)) * dt) if landed else None}


def _circular_mean(phases: np.ndarray) -> tuple[float, float]:
    """(mean phase in [0, 1), mean resultant length in [0, 1]) of phases in strides."""
    z = np.mean(np.exp(2j * np.pi * np.asarray(phases)))
    return float(np.mod(np.angle(z) / (2 * np.pi), 1.0)), float(np.abs(z))


def _stride(touchdowns: list[np.ndarray]) -> float | None:
    """Median interval (s) between successive touchdowns of a contact, pooled over the contacts."""
    gaps = np.concatenate([np.diff(t) for t in touchdowns] + [np.zeros(0)])
    return float(np.median(gaps)) if len(gaps) else None


def _phase(times: np.ndarray, reference: np.ndarray, stride: float) -> tuple[float | None, float | None]:
    """Touchdown phase of one contact after the reference contact's nearest touchdown, in strides."""
    if stride is None or len(times) == 0 or len(reference) == 0:
        return None, None
    nearest = reference[np.argmin(np.abs(times[:, None] - reference[None, :]), axis=1)]
    return _circular_mean(np.mod((times - nearest) / stride, 1.0))


def _duty_factor(is_loaded: np.ndarray, span: tuple[int, int]) -> float | None:
    a, b = span
    return float(np.mean(is_loaded[a:b])) if b > a else None


def _apart(p: float, q: float) -> float:
    """Circular distance of two phases (strides), in [0, 0.5]."""
    d = abs(p - q) % 1.0
    return min(d, 1.0 - d)


def _in_phase(phases, group) -> bool:
    return all(_apart(phases[i], phases[j]) <= PHASE_TOL for i in group for j in group)


def _half_apart(phases, group_a, group_b) -> bool:
    return bool(group_a) and bool(group_b) and all(
        abs(_apart(phases[i], phases[j]) - 0.5) <= PHASE_TOL for i in group_a for j in group_b)


def _pairs_alternate(phases, group_a, group_b) -> bool:
    """Each group in phase within itself, the two groups half a stride apart."""
    return _in_phase(phases, group_a) and _in_phase(phases, group_b) and _half_apart(phases, group_a, group_b)


# Two groups each in phase within itself, the two half a stride apart, in the order tried.
ALTERNATING_PATTERNS = {"bound": ("front", "hind"), "trot": ("front_left_diagonal", "front_right_diagonal"),
                        "pace": ("left", "right")}


def gait_pattern(phases: list, coherence: list, n_swings: list[int], n_flights: int, layout: dict,
                 n_touchdowns: list[int] | None = None) -> str:
    """Name the gait, one of PATTERNS.

    phases, coherence: per contact (None without touchdowns); n_swings, n_touchdowns per
    contact (default: as many touchdowns as swings); n_flights: flights of the run; layout:
    contact_layout's front [K] and left ([K] or None).
    One contact: hop if it has flights, stand if it never swings, else other. Several:
    stand if none swings; other if a contact touches down fewer than MIN_TOUCHDOWNS times
    or its phases scatter (MIN_COHERENCE); pronk if all touch down in phase (within PHASE_TOL); bound if
    the front contacts are in phase, the hind ones too, the two half a stride apart;
    with sides, trot (diagonal pairs) and pace (left and right pairs) likewise; else other.
    """
    K = len(phases)
    if K == 1:
        return "hop" if n_flights else ("stand" if n_swings[0] == 0 else "other")
    if not any(n_swings):
        return "stand"
    n_touchdowns = n_swings if n_touchdowns is None else n_touchdowns
    if min(n_touchdowns) < MIN_TOUCHDOWNS or any(p is None for p in phases) or min(coherence) < MIN_COHERENCE:
        return "other"
    groups = contact_groups(layout)
    if _in_phase(phases, groups["all"]):
        return "pronk"
    for pattern, (a, b) in ALTERNATING_PATTERNS.items():
        if _pairs_alternate(phases, groups[a], groups[b]):
            return pattern
    return "other"


def support_fractions(normal: np.ndarray, layout: dict) -> dict | None:
    """Which end carries the robot: normal[T, K] (N) -> {front_only, hind_only, both, none}, fractions
    of the T steps (they add up to 1) with, in that order, some front contact loaded (>= LOADED_N) and
    no hind one, some hind and no front, some of each, no contact loaded. None for a robot without
    both front and hind contacts (a single foot) or an empty run."""
    normal = np.asarray(normal)
    front = np.asarray(layout["front"], dtype=bool)
    if normal.shape[0] == 0 or not front.any() or front.all():
        return None
    is_loaded = loaded(normal)
    f, h = is_loaded[:, front].any(axis=1), is_loaded[:, ~front].any(axis=1)
    return {"front_only": float(np.mean(f & ~h)), "hind_only": float(np.mean(h & ~f)),
            "both": float(np.mean(f & h)), "none": float(np.mean(~f & ~h))}


def gait_table(normal: np.ndarray, dt: float, layout: dict, names: list[str]) -> dict:
    """The gait of a run: normal[T, K] (N) -> {stride_s, pattern, contacts: {name: {duty_factor, phase,
    phase_coherence}}, support: support_fractions, touchdown_offset_strides, longest_unloaded_s}.

    stride_s: median touchdown interval (s, None with no contact touching down twice);
    duty_factor: loaded fraction of the steps from the run's first touchdown to its last
    (the whole run with fewer than two touchdowns); phase: the contact's touchdowns after
    the first contact's nearest one, in strides, circular mean in [0, 1) (None without
    touchdowns); phase_coherence: that mean's resultant length (1: every stride alike);
    touchdown_offset_strides: touchdown_offsets of the contact_groups (keys GROUPS and
    OPPOSITE_GROUPS); longest_unloaded_s: longest_unloaded of the groups (keys GROUPS).
    """
    normal = np.asarray(normal)
    T, K = normal.shape
    contact_swings = [swings(normal[:, k], dt) for k in range(K)]
    steps = [np.array([b for _, b in s if b < T], dtype=int) for s in contact_swings]
    times = [s * dt for s in steps]
    stride = _stride(times)
    every = np.concatenate(steps + [np.zeros(0, dtype=int)])
    span = (int(every.min()), int(every.max())) if len(every) >= 2 and every.max() > every.min() else (0, T)
    is_loaded = loaded(normal)
    phases, coherence = zip(*[_phase(times[k], times[0], stride) for k in range(K)]) if K else ((), ())
    pattern = gait_pattern(list(phases), list(coherence), [len(s) for s in contact_swings],
                           len(flight_runs(normal, dt)), layout, [len(s) for s in steps])
    groups = contact_groups(layout)
    return {"stride_s": stride, "pattern": pattern, "support": support_fractions(normal, layout),
            "contacts": {names[k]: {"duty_factor": _duty_factor(is_loaded[:, k], span), "phase": phases[k],
                                    "phase_coherence": coherence[k]} for k in range(K)},
            "touchdown_offset_strides": touchdown_offsets(times, groups, stride),
            "longest_unloaded_s": longest_unloaded(normal, dt, groups)}


RECENT_KEYS = ("pattern", "stride_s", "support", "touchdown_offset_strides")


def recent_gait(normal: np.ndarray, dt: float, layout: dict, names: list[str], window_s: float) -> dict:
    """RECENT_KEYS of the gait_table of the run's last window_s only (what the gait settled into,
    or whether it still holds at the end); of the whole run when it is shorter, as the summary's
    mean velocities are."""
    normal = np.asarray(normal)
    steps = min(int(round(window_s / dt)), normal.shape[0])
    table = gait_table(normal[normal.shape[0] - steps:], dt, layout, names)
    return {key: table[key] for key in RECENT_KEYS}


# ----------------------------------------------------------------------------- periodicity
APEX_TOL_M = 0.005      # m: two flights' apexes within 5 mm are "the same hop"
INTERVAL_TOL_S = 0.005  # s: two touchdown intervals within 5 ms (5 plant steps at 1 kHz) are the same


def last_half(values, times, t_end: float) -> np.ndarray:
    """The values whose event time is in the run's second half (t >= t_end / 2): the transient
    from the start-up is over there, so a period found says what the gait settles into."""
    values, times = np.asarray(values, dtype=float), np.asarray(times, dtype=float)
    return values[times >= t_end / 2 - _EPS_S]


def repeat_period(values, tol: float) -> int | None:
    """The smallest k for which the sequence repeats every k events: for each phase r, the values
    v[r], v[r + k], v[r + 2k], ... lie within tol of each other (max - min <= tol; a slow drift,
    each step below tol, is no orbit). None if no k does with at least two whole periods in the
    sequence (k <= len / 2): one repetition of a pattern is not evidence of an orbit."""
    v = np.asarray(values, dtype=float)
    for k in range(1, len(v) // 2 + 1):
        if all(np.ptp(v[r::k]) <= tol for r in range(k)):
            return k
    return None


def coefficient_of_variation(values) -> float | None:
    """std / mean of the values (population std); None for fewer than two values."""
    v = np.asarray(values, dtype=float)
    return float(np.std(v) / np.mean(v)) if len(v) >= 2 and np.mean(v) > 0 else None


def periodicity(apexes, apex_times, touchdown_times: list, t_end: float) -> dict:
    """Whether the gait settled into an orbit, over the second half of the run.

    apexes, apex_times: each flight's apex height (m) and start (s); touchdown_times: per
    contact, its touchdown times (s); t_end: the run's duration (s).
    period_strides: repeat_period of the apexes (APEX_TOL_M) when the run has flights, else
    of the first contact's touchdown intervals (INTERVAL_TOL_S); period_source says which.
    stride_cv: the coefficient of variation of the touchdown intervals, pooled over the contacts.
    """
    intervals = [last_half(np.diff(t), np.asarray(t)[1:], t_end) for t in touchdown_times if len(t) >= 2]
    pooled = np.concatenate(intervals + [np.zeros(0)])
    if len(apexes):
        source, period = "apex", repeat_period(last_half(apexes, apex_times, t_end), APEX_TOL_M)
    elif intervals:
        source, period = "touchdown_interval", repeat_period(intervals[0], INTERVAL_TOL_S)
    else:
        source, period = None, None
    return {"period_strides": period, "period_source": source, "stride_cv": coefficient_of_variation(pooled)}
