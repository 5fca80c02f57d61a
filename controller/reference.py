"""References for the tracking cost: constant, step, waypoints, an integrated base velocity, or a turn."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ciddp.planner.settings import run_time

KINDS = ("constant", "step", "waypoints", "velocity", "turn")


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
    kind = "turn":     a floating base driving an arc: target with its heading joints
                       (turn_joints: x, y, yaw) moved at `speed` along the heading,
                       which turns at `yaw_rate`:
                       yaw = yaw0 + w t, x = x0 + v/w (sin yaw - sin yaw0),
                       y = y0 - v/w (cos yaw - cos yaw0), their rates v cos yaw,
                       v sin yaw, w (a straight line at w = 0).
    """

    # Every field is run-time: the reference reaches the planner as its X_ref argument.
    kind: str = run_time("constant", choices=KINDS)                  # run-time
    target: tuple[float, ...] = run_time((), length="nx")            # run-time
    initial: tuple[float, ...] | None = run_time(None, length="nx")  # run-time; step only
    step_time: float = run_time(0.0, ">= 0")                         # run-time; step only, s
    velocity: tuple[float, ...] | None = run_time(None, length="nq")  # run-time; velocity only: desired qd
    waypoints: tuple[Waypoint, ...] = run_time(default_factory=tuple)  # run-time; waypoints only, in time order
    speed: float = run_time(0.0)                                     # run-time; turn only, m/s along the heading
    yaw_rate: float = run_time(0.0)                                  # run-time; turn only, rad/s
    turn_joints: tuple[str, str, str] = run_time(("x", "y", "yaw"))  # run-time; turn only: the base's x, y, yaw


class Reference:
    """x_ref(t) for one scenario, and its samples over a planning horizon."""

    def __init__(self, settings: ReferenceSettings, nx: int, joint_names: tuple[str, ...] = ()):
        """joint_names: the robot's, in q's order (a turn finds its heading joints among them)."""
        self.settings = settings
        self.nx, self.nq = nx, nx // 2
        self.heading = None
        if settings.kind == "turn":
            missing = [n for n in settings.turn_joints if n not in joint_names]
            if missing:
                raise ValueError(f"reference.turn_joints: no joint {missing[0]!r} (joints: {', '.join(joint_names)})")
            self.heading = [list(joint_names).index(n) for n in settings.turn_joints]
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
        if s.kind == "turn":
            out = np.tile(self.target, (1, 1))
            self._turn(np.array([t]), out, static=False)
            return out[0]
        return self.target.copy()

    def _turn(self, times: np.ndarray, out: np.ndarray, static: bool) -> None:
        """The turn's heading joints at `times` into out's rows (the other entries: target's)."""
        s, (ix, iy, iyaw) = self.settings, self.heading
        v, w = s.speed, s.yaw_rate
        yaw0 = self.target[iyaw]
        yaw = yaw0 + w * times
        if abs(w) > 1e-12:
            dx, dy = v / w * (np.sin(yaw) - np.sin(yaw0)), -v / w * (np.cos(yaw) - np.cos(yaw0))
        else:
            dx, dy = v * times * np.cos(yaw0), v * times * np.sin(yaw0)
        out[:, ix] = self.target[ix] + dx
        out[:, iy] = self.target[iy] + dy
        out[:, iyaw] = yaw
        rates = (0.0, 0.0, 0.0) if static else (v * np.cos(yaw), v * np.sin(yaw), w)
        for index, rate in zip((ix, iy, iyaw), rates):
            out[:, self.nq + index] = rate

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
        elif s.kind == "turn":
            self._turn(times, out, static)
        return out
