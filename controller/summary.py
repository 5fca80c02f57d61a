"""The run summary: a few numbers that say how a closed-loop run went.

:func:`summarize` is a pure function of a :class:`~controller.trace.Trace`
and its :class:`~controller.scenario.Scenario` (whose robot file gives the
named points, contacts, pitch joint and goals), so ``ciddp run`` and
``ciddp replay`` (which rebuilds both from the log) report identical numbers.
The dict holds full-precision Python floats; only :func:`format_summary`
rounds.

What the feet do comes from the plant's normal force on each contact, not from
its height (:mod:`ciddp.controller.gait` states the thresholds): a contact is loaded
at >= 1 N; a swing is >= 20 ms below 1 N and ends at its touchdown, the next
rise above 5 N; a flight (a hop) is >= 20 ms with *every* contact below 1 N.
The heights give only the clearance of each swing.

Time conventions (see the Trace docstring): ``x[i]`` is the state at ``t[i]``,
before plant step i; ``force[i]`` acts over step i (an event at step i is at
``t[i]``); ``contact_height[i]`` is measured after step i, at
``t[i] + plant_dt``. Every duration counts plant steps: ``k`` steps last
``k * plant_dt``.
"""

from __future__ import annotations

import math

import numpy as np

from ciddp.controller import gait
from ciddp.controller.gait import true_runs
from ciddp.controller.scenario import Scenario
from ciddp.controller.trace import Trace
from ciddp.planner.robot import Goal, Robot

SATURATION_TOL = 1e-9         # a control this close to its limit is saturated
LAST_WINDOW_S = 2.0           # the mean x velocity is taken over the run's last 2 s
FIRST_WINDOW_S = 1.0          # tracking_rms_first_1s: over the run's first 1 s
_EPS_S = 1e-9                 # k * dt compared with a threshold in seconds


def base_height(trace: Trace, robot: Robot) -> np.ndarray:
    """Height z [T] of the robot's base point along the trace."""
    return robot.points_along(trace.x[:, :robot.nq])[robot.base_point][:, -1]


def normal_force(trace: Trace) -> np.ndarray:
    """The plant's normal force on each contact over each plant step, [T, K] (N)."""
    return trace.force[:, :, 0]


def flights(trace: Trace, robot: Robot, height: np.ndarray | None = None) -> list[dict]:
    """Each flight: a maximal run of plant steps with every contact unloaded (< 1 N), lasting >= 0.02 s.

    start_s: t of the flight's first step (the force acts over the step); duration_s;
    apex_m: the highest base height among the states bracketing the flight's steps;
    liftoff_spread_s, touchdown_spread_s: how far apart the contacts left the ground before it
    and landed after it (controller.gait.flight_spreads; the latter None if one never landed).
    `height`: the base height [T] (m) if the caller has it already (default: base_height).
    """
    if trace.n_contacts == 0 or trace.n_plant == 0:
        return []
    dt, n = trace.plant_dt, trace.n_plant
    height = base_height(trace, robot) if height is None else height
    normal = normal_force(trace)
    return [{"start_s": float(trace.t[a]), "duration_s": float((b - a) * dt),
             "apex_m": float(np.max(height[a:min(b + 1, n)])), **gait.flight_spreads(normal, dt, (a, b))}
            for a, b in gait.flight_runs(normal, dt)]


def _median_mean(values) -> dict | None:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return {"median": float(np.median(values)), "mean": float(np.mean(values))} if len(values) else None


def _median_max(values: list[float]) -> dict | None:
    return {"median": float(np.median(values)), "max": float(np.max(values))} if values else None


def contact_figures(trace: Trace, robot: Robot) -> dict[str, dict]:
    """Per contact, from the plant's normal force (controller.gait): touchdowns, stance_fraction
    (loaded steps, >= 1 N, of all), longest_swing_s (s), swings, clearance_m {median, max}
    (the highest contact height of each swing, m; None without swings)."""
    dt, n = trace.plant_dt, trace.n_plant
    normal = normal_force(trace)
    figures = {}
    for k, contact in enumerate(robot.contacts):
        found = gait.swings(normal[:, k], dt)
        figures[contact.name] = {
            "touchdowns": sum(1 for _, b in found if b < n),   # a swing still going at the end has not landed
            "stance_fraction": float(np.mean(gait.loaded(normal[:, k]))) if n else None,
            "longest_swing_s": float(max(((b - a) * dt for a, b in found), default=0.0)),
            "swings": len(found),
            "clearance_m": _median_max(gait.clearance(trace.contact_height[:, k], found)),
        }
    return figures


def gait_figures(trace: Trace, robot: Robot) -> dict:
    """The gait table (controller.gait.gait_table) of the run's contact forces, with last_2s: the
    same pattern, stride, support and touchdown offsets over the run's last 2 s alone
    (controller.gait.recent_gait; the whole run when it is shorter)."""
    normal, layout, names = normal_force(trace), gait.contact_layout(robot), [c.name for c in robot.contacts]
    return {**gait.gait_table(normal, trace.plant_dt, layout, names),
            "last_2s": gait.recent_gait(normal, trace.plant_dt, layout, names, LAST_WINDOW_S)}


def _orbit(trace: Trace, found: list[dict]) -> dict:
    """period_strides, period_source, stride_cv (controller.gait.periodicity) of the run's flights
    (found: flights()) and touchdowns, over its second half."""
    dt, n = trace.plant_dt, trace.n_plant
    normal = normal_force(trace)
    touchdowns = [np.array([b for _, b in gait.swings(normal[:, k], dt) if b < n]) * dt
                  for k in range(trace.n_contacts)]
    return gait.periodicity([f["apex_m"] for f in found], [f["start_s"] for f in found], touchdowns, n * dt)


def _wrapped(error: np.ndarray) -> np.ndarray:
    # An angle that went round the other way (theta = -pi for pi) is at its target too.
    return np.abs(np.mod(error + math.pi, 2 * math.pi) - math.pi)


def goal_reached(trace: Trace, robot: Robot, goal: Goal) -> tuple[float | None, float]:
    """(at_s, held_s) for a robot's goal region.

    at_s: start of the first stay in the region that lasts >= hold_s or reaches
    the end of the run (None if none); held_s: the longest stay (0 if none).
    """
    n, dt = trace.n_plant, trace.plant_dt
    inside = np.ones(n, dtype=bool)
    for joint_name, value, tolerance in goal.targets:
        k = robot.joint_index(joint_name)
        error = trace.x[:, k] - value
        error = _wrapped(error) if robot.joints[k].angle else np.abs(error)
        inside &= error < tolerance
    at, held = None, 0.0
    for a, b in true_runs(inside):
        duration = (b - a) * dt
        held = max(held, duration)
        if at is None and (duration >= goal.hold_s - _EPS_S or b == n):
            at = float(trace.t[a])
    return at, float(held)


def _min_max(values: np.ndarray) -> dict | None:
    return {"min": float(np.min(values)), "max": float(np.max(values))} if len(values) else None


def _solve_ms(trace: Trace) -> dict | None:
    if trace.n_mpc == 0:
        return None
    ms = trace.solve_ms
    return {"p50": float(np.percentile(ms, 50)), "p95": float(np.percentile(ms, 95)),
            "max": float(np.max(ms))}


def _prediction_error_rms(trace: Trace) -> float | None:
    """RMS over the updates of |x(t_predicted) - x_predicted| (the state's 2-norm, SI units as the
    state mixes them), over the updates whose predicted time the run reached; None without any
    (mpc.latency_compensation = "none")."""
    error = trace.prediction_error()
    reached = np.all(np.isfinite(error), axis=1)
    if not np.any(reached):
        return None
    return float(np.sqrt(np.mean(np.sum(error[reached] ** 2, axis=1))))


def _tracking_rms(trace: Trace, nq: int, window_s: float = math.inf) -> float | None:
    """RMS of |q - q_ref| over the plant steps with t < window_s (default: all)."""
    n = int(np.searchsorted(trace.t, window_s - _EPS_S)) if math.isfinite(window_s) else trace.n_plant
    if n == 0:
        return None
    error = trace.x[:n, :nq] - trace.x_ref[:n, :nq]
    return float(np.sqrt(np.mean(np.sum(error ** 2, axis=1))))


def _saturation_fraction(trace: Trace, u_min, u_max) -> float | None:
    if trace.n_plant == 0:
        return None
    saturated = (trace.u <= np.asarray(u_min) + SATURATION_TOL) | (trace.u >= np.asarray(u_max) - SATURATION_TOL)
    return float(np.mean(np.any(saturated, axis=1)))


def _real_time_factor(trace: Trace) -> float | None:
    if trace.n_mpc == 0 or not trace.wall_s[-1] > 0:
        return None
    return float(trace.mpc_t[-1] / trace.wall_s[-1])


def _mean_velocity(t: np.ndarray, x: np.ndarray, window_s: float) -> float | None:
    """Mean velocity of one coordinate x[T] over the last window_s of the run: displacement / time."""
    if len(t) < 2:
        return None
    first = int(np.searchsorted(t, t[-1] - window_s - _EPS_S))
    if t[-1] <= t[first]:
        return None
    return float((x[-1] - x[first]) / (t[-1] - t[first]))


def _velocity_window(s: dict) -> str:
    """What the mean x velocity was taken over, as the summary's text says it."""
    duration = s.get("duration_s")
    if duration is not None and duration < LAST_WINDOW_S:
        return f"the whole run ({duration:.2f} s)"
    return f"the last {LAST_WINDOW_S:g} s"


def _joint(trace: Trace, robot: Robot, name: str | None) -> np.ndarray | None:
    return trace.x[:, robot.joint_index(name)] if name is not None else None


def _attitude(angles: dict[str, np.ndarray | None]) -> dict | None:
    """{roll: {min, max}, pitch: ..., yaw: ...} (rad) of the base's attitude joints (None for one the
    robot does not name); None without any."""
    if all(a is None for a in angles.values()):
        return None
    return {name: None if a is None else _min_max(a) for name, a in angles.items()}


def _legged_part(trace: Trace, robot: Robot, duration: float, height: np.ndarray,
                 pitch: np.ndarray | None, roll: np.ndarray | None = None) -> dict:
    found = flights(trace, robot, height)
    flight_time = float(sum(f["duration_s"] for f in found))
    penetration = float(max(0.0, -np.min(trace.contact_height))) if trace.n_plant else None
    fell = None
    if trace.n_plant:
        # The base's angles are joint coordinates (a six-joint base: yaw, pitch, roll Euler angles);
        # beyond fall_pitch (1 rad) in pitch or roll the robot has fallen, long before the Euler
        # angles' singularity at pitch +-90 deg (docs/design.md, "A 3-D robot from its MJCF").
        fell = bool(np.min(height) < robot.fall_height
                    or (pitch is not None and np.max(np.abs(pitch)) > robot.fall_pitch)
                    or (roll is not None and np.max(np.abs(roll)) > robot.fall_pitch))
    return {"hops": len(found), "flights": found, "flight_time_s": flight_time,
            "stance_time_s": duration - flight_time, "max_penetration_m": penetration,
            "contacts": contact_figures(trace, robot), "gait": {**gait_figures(trace, robot), **_orbit(trace, found)},
            "fell": fell}


def summarize(trace: Trace, scenario: Scenario, *, interrupted: bool = False) -> dict:
    """The numbers of one run, from its Trace alone: a JSON-able dict (keys a robot has no use for are None).

    Among them: duration_s (simulated s), interrupted, mpc_rate_hz, horizon (knots) and planner_dt_s
    (what the planner ran at), base_height_m {min, max} (m), x_drift_m,
    tracking_rms (RMS of |q - q_ref|), saturation_fraction (of plant steps, 0..1), solve_ms
    {p50, p95, max} (wall ms per MPC update), real_time_factor, failed_updates of updates,
    prediction_error_rms (latency compensation's: RMS of |x(t_predicted) - x_predicted|, None
    without it), plan_cost {median, mean} (J of the updates' plans), startup_failed,
    startup_iterations and startup_cost (update 0), tracking_rms_first_1s (the first 1 s); with
    contacts: hops (the number of flights), flights [{start_s, duration_s, apex_m,
    liftoff_spread_s, touchdown_spread_s}] (every contact unloaded), max_penetration_m (from the
    heights), contacts {name: {touchdowns, stance_fraction, longest_swing_s, swings, clearance_m
    {median, max}}} and gait {stride_s, pattern, contacts {name: {duty_factor, phase,
    phase_coherence}}, support {front_only, hind_only, both, none} (fractions of the plant steps
    by which end is loaded; None without front and hind contacts), touchdown_offset_strides and
    longest_unloaded_s per contact group, last_2s (the same over the last 2 s), period_strides,
    period_source, stride_cv (the period and the stride's coefficient of variation over the run's
    second half, None where there is none)}, the events from the plant's contact forces
    (controller.gait); attitude_rad {roll, pitch, yaw} and yaw_rate_last_2s_rad_s for the joints
    the robot names;
    per goal of the robot, <goal>_at_s
    and <goal>_held_s (s). `interrupted` marks a run stopped early (trace.interrupted does too).
    """
    robot = scenario.robot_spec
    duration = trace.n_plant * trace.plant_dt
    base = robot.points_along(trace.x[:, :robot.nq])[robot.base_point]
    pitch, roll = _joint(trace, robot, robot.pitch), _joint(trace, robot, robot.roll)
    yaw = _joint(trace, robot, robot.yaw)
    n = trace.n_plant
    height = base[:, -1]
    lateral = base[:, 1] if robot.dim == 3 else None  # a planar robot has no y
    # The planar keys (x_drift_m, x_velocity_last_2s_mps, pitch_rad) are the x and pitch parts of
    # the 3-D ones, computed once.
    drift = {"x": float(base[-1, 0] - base[0, 0]),
             "y": None if lateral is None else float(lateral[-1] - lateral[0])} if n else None
    velocity = {"x": _mean_velocity(trace.t, base[:, 0], LAST_WINDOW_S),
                "y": None if lateral is None else _mean_velocity(trace.t, lateral, LAST_WINDOW_S)}
    summary = {
        "scenario": scenario.name, "robot": robot.name, "plant": scenario.plant.kind,
        "seed": scenario.seed, "duration_s": duration,
        "mpc_rate_hz": float(scenario.mpc.rate_hz), "horizon": int(scenario.mpc.horizon),
        "planner_dt_s": float(scenario.model.dt),
        "interrupted": bool(interrupted or trace.interrupted),
        "hops": None, "flights": None, "stance_time_s": None, "flight_time_s": None,
        "max_penetration_m": None, "contacts": None, "gait": None, "fell": None,
        "base_height_m": _min_max(height),
        "pitch_rad": None if pitch is None else _min_max(pitch),
        "attitude_rad": _attitude({"roll": roll, "pitch": pitch, "yaw": yaw}) if n else None,
        # a joint coordinate, never wrapped: a turn of more than pi reads as such
        "yaw_rate_last_2s_rad_s": None if yaw is None else _mean_velocity(trace.t, yaw, LAST_WINDOW_S),
        "tracking_rms": _tracking_rms(trace, robot.nq),
        "x_drift_m": drift["x"] if n else None,
        "x_final_m": float(base[-1, 0]) if n else None,
        "x_velocity_last_2s_mps": velocity["x"],
        "drift_m": drift,
        "velocity_last_2s_mps": velocity,
        "saturation_fraction": _saturation_fraction(trace, robot.u_min, robot.u_max),
        "solve_ms": _solve_ms(trace),
        "real_time_factor": _real_time_factor(trace),
        "failed_updates": int(np.sum(trace.failed)),
        # The cost J of each update's plan after the start-up (the hard rollout's: comparable
        # across relaxations), its median and mean
        "plan_cost": _median_mean(trace.cost[1:]),
        "startup_failed": bool(trace.failed[0]) if trace.n_mpc else None,
        "startup_iterations": int(trace.iterations[0]) if trace.n_mpc else None,
        "startup_cost": float(trace.cost[0]) if trace.n_mpc else None,
        "tracking_rms_first_1s": _tracking_rms(trace, robot.nq, FIRST_WINDOW_S),
        "updates": int(trace.n_mpc),
        "prediction_error_rms": _prediction_error_rms(trace),
    }
    if robot.contacts:
        summary.update(_legged_part(trace, robot, duration, height, pitch, roll))
    for goal in robot.goals:
        at, held = goal_reached(trace, robot, goal) if n else (None, None)
        summary[f"{goal.name}_at_s"], summary[f"{goal.name}_held_s"] = at, held
    if trace.diverged is not None:  # only then: the summaries of other runs keep their keys
        summary["diverged"] = trace.diverged
    return summary


# ----------------------------------------------------------------------------- text
MAX_APEXES_SHOWN = 8


def _maybe(value, fmt: str, missing: str = "-") -> str:
    return missing if value is None else format(value, fmt)


def _hop_lines(s: dict) -> list[str]:
    apexes = [f["apex_m"] for f in s["flights"]]
    shown = " ".join(f"{a:.3f}" for a in apexes[:MAX_APEXES_SHOWN])
    if len(apexes) > MAX_APEXES_SHOWN:
        shown += f" ... (max {max(apexes):.3f})"
    lines = [f"  hops              {s['hops']}" + (f"   apex m: {shown}" if apexes else "")]
    spreads = [f["liftoff_spread_s"] for f in s["flights"]]
    if spreads and len(s.get("contacts") or {}) > 1:
        lines.append(f"  lift-off spread   {1000 * np.median(spreads):.0f} ms median, {1000 * max(spreads):.0f} max "
                     f"(first to last contact leaving, per flight)")
    lines.append(f"  flight / stance   {s['flight_time_s']:.3f} s / {s['stance_time_s']:.3f} s")
    penetration = None if s["max_penetration_m"] is None else 1000 * s["max_penetration_m"]
    lines.append(f"  penetration       {_maybe(penetration, '.1f')} mm (max)")
    return lines


def _contact_lines(s: dict) -> list[str]:
    lines = []
    for name, c in (s.get("contacts") or {}).items():
        stance = _maybe(None if c["stance_fraction"] is None else 100 * c["stance_fraction"], ".0f")
        clear = c.get("clearance_m")
        clear_text = "" if not clear else (f", clearance {1000 * clear['median']:.0f} mm median, "
                                           f"{1000 * clear['max']:.0f} max")
        lines.append(f"  contact {name:<9} {c['touchdowns']} touchdowns, stance {stance} %, "
                     f"longest swing {c['longest_swing_s']:.3f} s" + clear_text)
    return lines


def _gait_lines(s: dict) -> list[str]:
    g = s.get("gait")
    if not g:
        return []
    stride = "-" if g["stride_s"] is None else f"{g['stride_s']:.3f} s"
    parts = [f"{name} duty {_maybe(c['duty_factor'], '.2f')} phase {_maybe(c['phase'], '.2f')}"
             for name, c in g["contacts"].items()]
    lines = [f"  gait              {g['pattern']}, stride {stride}" + ("; " + ", ".join(parts) if len(parts) > 1 else "")]
    support = g.get("support")
    if support:
        lines.append("  support           " + ", ".join(
            f"{label} {100 * support[key]:.0f} %" for key, label in
            (("front_only", "front only"), ("hind_only", "hind only"), ("both", "both"), ("none", "none"))))
    offsets = {name: value for name, value in (g.get("touchdown_offset_strides") or {}).items() if value is not None}
    if offsets:
        lines.append("  touchdown offset  " + ", ".join(f"{name.replace('_', ' ')} {value:.2f}"
                                                        for name, value in offsets.items()) + " (strides, median)")
    if g.get("period_source") is not None:
        what, tol = {"apex": ("apex", f"{1000 * gait.APEX_TOL_M:g} mm"),
                     "touchdown_interval": ("stride", f"{1000 * gait.INTERVAL_TOL_S:g} ms")}[g["period_source"]]
        k = g["period_strides"]
        period = "none" if k is None else f"{k} stride" + ("s" if k > 1 else "")
        cv = _maybe(None if g["stride_cv"] is None else 100 * g["stride_cv"], ".1f")
        lines.append(f"  orbit             period {period} ({what} repeats within {tol}, second half), "
                     f"stride CV {cv} %")
    return lines


def _body_lines(s: dict) -> list[str]:
    lines = []
    if s.get("base_height_m") and s.get("fell") is not None:
        h = s["base_height_m"]
        lines.append(f"  base height       {h['min']:.3f} .. {h['max']:.3f} m" + ("   FELL" if s["fell"] else ""))
    if s.get("pitch_rad"):
        lines.append(f"  pitch             {s['pitch_rad']['min']:+.3f} .. {s['pitch_rad']['max']:+.3f} rad")
    roll = (s.get("attitude_rad") or {}).get("roll")
    if roll:
        lines.append(f"  roll              {roll['min']:+.3f} .. {roll['max']:+.3f} rad")
    yaw = (s.get("attitude_rad") or {}).get("yaw")
    if yaw:
        lines.append(f"  yaw               {yaw['min']:+.3f} .. {yaw['max']:+.3f} rad   (mean rate "
                     f"{_maybe(s.get('yaw_rate_last_2s_rad_s'), '+.3f')} rad/s over {_velocity_window(s)})")
    return lines


def _goal_lines(s: dict) -> list[str]:
    lines = []
    for key in s:
        if not key.endswith("_at_s") or key[:-5] + "_held_s" not in s:
            continue
        name, at, held = key[:-5], s[key], s[key[:-5] + "_held_s"]
        if at is None:
            lines.append(f"  {name:<17} never (longest {_maybe(held, '.3f')} s)")
        else:
            lines.append(f"  {name + ' at':<17} {at:.3f} s (held {held:.3f} s)")
    return lines


def format_summary(summary: dict) -> str:
    """The summary as a block a person reads at a glance."""
    s = summary
    title = (f"{s['scenario']}: {s['robot']} on the {s['plant']} plant, seed {s['seed']}, "
             f"{s['duration_s']:.3f} s simulated" + ("  [INTERRUPTED]" if s["interrupted"] else "")
             + ("  [DIVERGED]" if s.get("diverged") else ""))
    lines = [title]
    lines += _hop_lines(s) if s.get("hops") is not None else []
    lines += _contact_lines(s) if (s.get("contacts") or {}) and len(s["contacts"]) > 1 else []
    lines += _gait_lines(s)
    lines += _body_lines(s)
    lines += _goal_lines(s)
    drift = _maybe(s["x_drift_m"], "+.4f")
    saturation = None if s["saturation_fraction"] is None else 100 * s["saturation_fraction"]
    solve = s["solve_ms"]
    solve_text = ("-" if solve is None else
                  f"p50 {solve['p50']:.2f}   p95 {solve['p95']:.2f}   max {solve['max']:.2f}")
    lines += [
        f"  tracking rms      {_maybe(s['tracking_rms'], '.4f')} (||q - q_ref||)",
        f"  x drift           {drift} m   (final x {_maybe(s['x_final_m'], '+.3f')} m, "
        f"mean x velocity {_maybe(s['x_velocity_last_2s_mps'], '+.3f')} m/s over {_velocity_window(s)})",
    ]
    if (s.get("drift_m") or {}).get("y") is not None:
        lines.append(f"  y drift           {s['drift_m']['y']:+.4f} m   (mean y velocity "
                     f"{_maybe(s['velocity_last_2s_mps']['y'], '+.3f')} m/s over {_velocity_window(s)})")
    lines += [
        f"  saturation        {_maybe(saturation, '.1f')} % of plant steps",
        f"  solve ms          {solve_text}",
        f"  real-time factor  {_maybe(s['real_time_factor'], '.1f')}x",
        f"  failed updates    {s['failed_updates']} of {s['updates']}",
    ]
    if s.get("prediction_error_rms") is not None:
        lines.append(f"  prediction error  {s['prediction_error_rms']:.3g} rms (|x - x_predicted| when the plan acts)")
    return "\n".join(lines)
