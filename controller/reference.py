"""References for the tracking cost: constant, step, waypoints, or an integrated base velocity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ciddp.planner.settings import run_time

KINDS = ("constant", "step", "waypoints", "velocity")


@dataclass(frozen=True)
class Waypoint:
    """From `time` on (s), the reference is `target` (until the next waypoint)."""

    time: float = run_time(rule=">= 0")          # run-time (the reference is an input of the planner)
    target: tuple[float, ...] = run_time(length="nx")  # run-time


@dataclass(frozen=True)
class ReferenceSettings:
    """Scenario table: [reference].

    kind = "constant": x_ref(t) = target.
    kind = "step":     x_ref(t) = initial for t < step_time, target after.
    kind = "waypoints": x_ref(t) = the target of the last waypoint with time <= t,
                       `target` before the first (e.g. pitch up from 0.5 s to 2 s).
    kind = "velocity": x_ref(t) = target with its position entries advanced by
                       velocity * t and its velocity entries set to velocity
                       (the paper's integrated desired coordinate velocity).
    """

    # Every field is run-time: the reference reaches the planner as its X_ref argument.
    kind: str = run_time("constant", choices=KINDS)                  # run-time
    target: tuple[float, ...] = run_time((), length="nx")            # run-time
    initial: tuple[float, ...] | None = run_time(None, length="nx")  # run-time; step only
    step_time: float = run_time(0.0, ">= 0")                         # run-time; step only, s
    velocity: tuple[float, ...] | None = run_time(None, length="nq")  # run-time; velocity only: desired qd
    waypoints: tuple[Waypoint, ...] = run_time(default_factory=tuple)  # run-time; waypoints only, in time order


class Reference:
    """x_ref(t) for one scenario, and its samples over a planning horizon."""

    def __init__(self, settings: ReferenceSettings, nx: int):
        self.settings = settings
        self.nx, self.nq = nx, nx // 2
        self.target = np.asarray(settings.target, dtype=float)
        self.initial = None if settings.initial is None else np.asarray(settings.initial, dtype=float)
        self.velocity = np.zeros(self.nq) if settings.velocity is None else np.asarray(settings.velocity, float)
        self.waypoint_times = np.array([w.time for w in settings.waypoints], dtype=float)
        # Row 0 is the reference before the first waypoint; row i + 1 from waypoint i on.
        self.waypoint_targets = np.vstack([self.target] + [np.asarray(w.target, float) for w in settings.waypoints])

    def at(self, t: float) -> np.ndarray:
        """x_ref at time t, shape (nx,)."""
        s = self.settings
        if s.kind == "step" and self.initial is not None and t < s.step_time:
            return self.initial.copy()
        if s.kind == "waypoints":
            return self.waypoint_targets[np.searchsorted(self.waypoint_times, t, side="right")].copy()
        if s.kind == "velocity":
            x = self.target.copy()
            x[:self.nq] += self.velocity * t
            x[self.nq:] = self.velocity
            return x
        return self.target.copy()

    def horizon(self, t: float, N: int, dt: float, out: np.ndarray, static: bool = False) -> np.ndarray:
        """Fill out[N+1, nx] with x_ref at t, t + dt, ..., t + N dt (static: all at t)."""
        s = self.settings
        out[:] = self.target
        if s.kind == "constant":
            return out
        times = np.full(N + 1, t) if static else t + dt * np.arange(N + 1)
        if s.kind == "step" and self.initial is not None:
            out[times < s.step_time] = self.initial
        elif s.kind == "waypoints":
            out[:] = self.waypoint_targets[np.searchsorted(self.waypoint_times, times, side="right")]
        elif s.kind == "velocity":
            out[:, :self.nq] += times[:, None] * self.velocity
            out[:, self.nq:] = 0.0 if static else self.velocity
        return out
