"""The run summary: a few numbers that say how a closed-loop run went.

:func:`summarize` is a pure function of a :class:`~controller.trace.Trace`
and its :class:`~controller.scenario.Scenario`, so ``ciddp run`` and
``ciddp replay`` (which rebuilds both from the log) report identical numbers.
The dict holds full-precision Python floats; only :func:`format_summary`
rounds.

Time conventions (see the Trace docstring): ``x[i]`` is the state at ``t[i]``,
before plant step i; ``foot_height[i]`` is measured after step i, at
``t[i] + plant_dt``. Every duration counts plant steps: ``k`` steps last
``k * plant_dt``.
"""

from __future__ import annotations

import math

import numpy as np

from controller.scenario import Scenario, robot_spec
from controller.trace import Trace

FLIGHT_CLEARANCE_M = 0.01     # the foot is in the air above this height
MIN_FLIGHT_S = 0.02           # shorter lifts are contact chatter, not hops
SATURATION_TOL = 1e-9         # a control this close to its limit is saturated
UPRIGHT_ANGLE_RAD = 0.1       # cart-pole: |theta - pi| below this ...
UPRIGHT_X_M = 0.1             # ... and |x| below this is upright
UPRIGHT_HOLD_S = 1.0          # an upright interval this long counts as "up"
LAST_WINDOW_S = 2.0           # the mean x velocity is taken over the run's last 2 s
_EPS_S = 1e-9                 # k * dt compared with a threshold in seconds


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as half-open index ranges [start, stop)."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def flights(trace: Trace) -> list[dict]:
    """Each flight: a maximal run of plant steps with the foot above 1 cm, lasting >= 0.02 s.

    start_s: when the foot is first seen above 1 cm; apex_m: the highest base
    height z among the states bracketing the flight's steps.
    """
    dt, n = trace.plant_dt, trace.n_plant
    result = []
    for a, b in _runs(trace.foot_height > FLIGHT_CLEARANCE_M):
        duration = (b - a) * dt
        if duration < MIN_FLIGHT_S - _EPS_S:
            continue
        apex = np.max(trace.x[a:min(b + 1, n), 1])
        result.append({"start_s": float(trace.t[a] + dt), "duration_s": float(duration),
                       "apex_m": float(apex)})
    return result


def _angle_from_upright(theta: np.ndarray) -> np.ndarray:
    # Wrapped: a pole that swung up the other way (theta = -pi) is upright too.
    return np.abs(np.mod(theta - math.pi + math.pi, 2 * math.pi) - math.pi)


def upright(trace: Trace) -> tuple[float | None, float]:
    """Cart-pole: (upright_at_s, upright_held_s).

    upright_at_s: start of the first interval with |theta - pi| < 0.1 and
    |x| < 0.1 that lasts >= 1 s or reaches the end of the run (None if none);
    upright_held_s: the longest such interval (0 if none).
    """
    x, n, dt = trace.x, trace.n_plant, trace.plant_dt
    mask = (_angle_from_upright(x[:, 1]) < UPRIGHT_ANGLE_RAD) & (np.abs(x[:, 0]) < UPRIGHT_X_M)
    at, held = None, 0.0
    for a, b in _runs(mask):
        duration = (b - a) * dt
        held = max(held, duration)
        if at is None and (duration >= UPRIGHT_HOLD_S - _EPS_S or b == n):
            at = float(trace.t[a])
    return at, float(held)


def _solve_ms(trace: Trace) -> dict | None:
    if trace.n_mpc == 0:
        return None
    ms = trace.solve_ms
    return {"p50": float(np.percentile(ms, 50)), "p95": float(np.percentile(ms, 95)),
            "max": float(np.max(ms))}


def _tracking_rms(trace: Trace, nq: int) -> float | None:
    if trace.n_plant == 0:
        return None
    error = trace.x[:, :nq] - trace.x_ref[:, :nq]
    return float(np.sqrt(np.mean(np.sum(error ** 2, axis=1))))


def _saturation_fraction(trace: Trace, u_max) -> float | None:
    if trace.n_plant == 0:
        return None
    saturated = np.abs(trace.u) >= np.asarray(u_max) - SATURATION_TOL
    return float(np.mean(np.any(saturated, axis=1)))


def _real_time_factor(trace: Trace) -> float | None:
    if trace.n_mpc == 0 or not trace.wall_s[-1] > 0:
        return None
    return float(trace.mpc_t[-1] / trace.wall_s[-1])


def _mean_x_velocity(trace: Trace, window_s: float) -> float | None:
    """Mean base (cart) x velocity over the last window_s of the run: displacement / time."""
    if trace.n_plant < 2:
        return None
    t, x = trace.t, trace.x[:, 0]
    first = int(np.searchsorted(t, t[-1] - window_s - _EPS_S))
    if t[-1] <= t[first]:
        return None
    return float((x[-1] - x[first]) / (t[-1] - t[first]))


def _hopper_part(trace: Trace, duration: float) -> dict:
    found = flights(trace)
    flight_time = float(sum(f["duration_s"] for f in found))
    penetration = float(max(0.0, -np.min(trace.foot_height))) if trace.n_plant else None
    return {"hops": len(found), "flights": found, "flight_time_s": flight_time,
            "stance_time_s": duration - flight_time, "max_penetration_m": penetration}


def summarize(trace: Trace, scenario: Scenario, *, interrupted: bool = False) -> dict:
    """The summary dict of one run (JSON-able; hopper- or cart-pole-only keys are None for the other)."""
    spec = robot_spec(scenario.robot)
    duration = trace.n_plant * trace.plant_dt
    summary = {
        "scenario": scenario.name, "robot": scenario.robot, "plant": scenario.plant.kind,
        "seed": scenario.seed, "duration_s": duration,
        "interrupted": bool(interrupted or trace.interrupted),
        "hops": None, "flights": None, "stance_time_s": None, "flight_time_s": None,
        "max_penetration_m": None, "upright_at_s": None, "upright_held_s": None,
        "tracking_rms": _tracking_rms(trace, spec.nq),
        "x_drift_m": float(trace.x[-1, 0] - trace.x[0, 0]) if trace.n_plant else None,
        "x_final_m": float(trace.x[-1, 0]) if trace.n_plant else None,
        "x_velocity_last_2s_mps": _mean_x_velocity(trace, LAST_WINDOW_S),
        "saturation_fraction": _saturation_fraction(trace, spec.u_max),
        "solve_ms": _solve_ms(trace),
        "real_time_factor": _real_time_factor(trace),
        "failed_updates": int(np.sum(trace.failed)),
        "updates": int(trace.n_mpc),
    }
    if scenario.robot == "hopper":
        summary.update(_hopper_part(trace, duration))
    elif trace.n_plant:
        summary["upright_at_s"], summary["upright_held_s"] = upright(trace)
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
    lines.append(f"  flight / stance   {s['flight_time_s']:.3f} s / {s['stance_time_s']:.3f} s")
    penetration = None if s["max_penetration_m"] is None else 1000 * s["max_penetration_m"]
    lines.append(f"  penetration       {_maybe(penetration, '.1f')} mm (max)")
    return lines


def _upright_lines(s: dict) -> list[str]:
    held = s["upright_held_s"]
    if s["upright_at_s"] is None:
        return [f"  upright           never (longest {_maybe(held, '.3f')} s)"]
    return [f"  upright at        {s['upright_at_s']:.3f} s (held {held:.3f} s)"]


def format_summary(summary: dict) -> str:
    """The summary as a block a person reads at a glance."""
    s = summary
    title = (f"{s['scenario']}: {s['robot']} on the {s['plant']} plant, seed {s['seed']}, "
             f"{s['duration_s']:.3f} s simulated" + ("  [INTERRUPTED]" if s["interrupted"] else ""))
    lines = [title]
    lines += _hop_lines(s) if s.get("hops") is not None else []
    lines += _upright_lines(s) if s.get("upright_held_s") is not None else []
    drift = _maybe(s["x_drift_m"], "+.4f")
    saturation = None if s["saturation_fraction"] is None else 100 * s["saturation_fraction"]
    solve = s["solve_ms"]
    solve_text = ("-" if solve is None else
                  f"p50 {solve['p50']:.2f}   p95 {solve['p95']:.2f}   max {solve['max']:.2f}")
    lines += [
        f"  tracking rms      {_maybe(s['tracking_rms'], '.4f')} (||q - q_ref||)",
        f"  x drift           {drift} m   (final x {_maybe(s['x_final_m'], '+.3f')} m, "
        f"mean x velocity {_maybe(s['x_velocity_last_2s_mps'], '+.3f')} m/s over the last 2 s)",
        f"  saturation        {_maybe(saturation, '.1f')} % of plant steps",
        f"  solve ms          {solve_text}",
        f"  real-time factor  {_maybe(s['real_time_factor'], '.1f')}x",
        f"  failed updates    {s['failed_updates']} of {s['updates']}",
    ]
    return "\n".join(lines)
