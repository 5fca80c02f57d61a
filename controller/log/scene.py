"""The 3D scene: what the robot looks like in the viewer (series names, the world's entities, the
planned paths), the blueprint that lays the views out, and the 3D view's first camera."""

from __future__ import annotations

import math

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ciddp.controller.log.columns import (ARROW_ORIGINS, ARROW_VECTORS, BOX_CENTERS, POSITIONS, send_strips,
                                          send_vec3)
from ciddp.controller.log.layout import SOLVER_SERIES
from ciddp.controller.world import FORCE_ARROW_M_PER_N, force_vectors, world_points

_EYE_ELEVATION_DEG = 4.0     # the 3D view's camera looks this much down at the robot (the video's)


class Drawing:
    """Any robot, drawn from its robot file: series names, links through named points, boxes, contacts."""

    def __init__(self, robot):
        self.robot = robot
        self.nq = robot.nq
        self.state_names, self.control_names = robot.state_names, robot.control_names
        self.contact_names = robot.contact_names
        self.force_parts = ("normal", "tangential") if robot.dim == 2 else ("normal", "x", "y")
        spec = robot.drawing
        index = {name: k for k, name in enumerate(robot.point_names)}
        self._link_points = np.array([index[name] for link in spec.links for name in link], dtype=np.int64)
        self._link_lengths = [len(link) for link in spec.links]
        self.boxes = spec.boxes
        self._box_points = [index[point] for point, _ in spec.boxes]
        self._reference_point = index[spec.reference_point]
        self._contact_points = [index[c.point] for c in robot.contacts]
        plan_names = tuple(dict.fromkeys((robot.base_point, spec.reference_point)
                                         + tuple(c.point for c in robot.contacts)))
        self.plan_names = plan_names
        self._plan_points = [index[name] for name in plan_names]

    def _world(self, x: np.ndarray) -> np.ndarray:
        """[T, P, 3] world positions of every named point for states x[T, nx]."""
        return world_points(self.robot.point_array(x[:, :self.nq]))

    def series_names(self) -> dict[str, list[str]]:
        """The viewer's scalar entities and the names of their series."""
        joints, nq = self.state_names[:self.nq], self.nq
        names = {"plant/q": list(joints), "plant/qd": list(self.state_names[nq:]),
                 "plant/ref/q": [f"ref {n}" for n in joints],
                 "plant/ref/qd": [f"ref {n}" for n in self.state_names[nq:]],
                 "plant/u": list(self.control_names),
                 "planner/solver": list(SOLVER_SERIES)}
        if self.contact_names:
            both = [f"{c} {part}" for c in self.contact_names for part in self.force_parts]
            names.update({"plant/force": both, "plant/contact_height": list(self.contact_names),
                          "planner/impulse": both})
        return names

    def panels(self) -> tuple[tuple[str, tuple[str, ...]], ...]:
        panels = [("joints", ("/plant/q", "/plant/ref/q")), ("controls", ("/plant/u",))]
        if self.contact_names:
            panels += [("contact height", ("/plant/contact_height",)),
                       ("contact force", ("/plant/force",)),
                       ("predicted impulse", ("/planner/impulse",))]
        panels.append(("solve time (ms)", ("/planner/solve_ms",)))
        return tuple(panels)

    def log_static(self, rec) -> None:
        rec.log("world/ground", rr.Boxes3D(centers=[[0.0, 0.0, -0.005]], half_sizes=[[5.0, 0.3 if self.robot.dim == 2 else 5.0, 0.005]],
                                           colors=[[120, 120, 120]], fill_mode="solid"), static=True)
        rec.log("world/reference", rr.Points3D.from_fields(colors=[[40, 200, 40]], radii=[0.015]), static=True)
        for entity, names in self.series_names().items():
            # References in grey, so a plot reads "robot in colour, its target in grey".
            colors = [[150, 150, 150]] * len(names) if entity.startswith("plant/ref/") else None
            rec.log(entity, rr.SeriesLines(names=names, colors=colors), static=True)
        if self.boxes:
            rec.log("world/robot/boxes", rr.Boxes3D.from_fields(
                half_sizes=[half for _, half in self.boxes], colors=[[60, 110, 200]] * len(self.boxes),
                fill_mode="solid"), static=True)
        rec.log("world/robot/links", rr.LineStrips3D.from_fields(colors=[[30, 30, 30]], radii=[0.01]),
                static=True)
        if self.contact_names:
            K = len(self.contact_names)
            rec.log("world/robot/contacts", rr.Points3D.from_fields(
                colors=[[200, 60, 40]] * K, radii=[0.02] * K, labels=list(self.contact_names)), static=True)
            rec.log("world/robot/forces", rr.Arrows3D.from_fields(colors=[[230, 160, 0]] * K), static=True)
        plan_colors = [[60, 110, 200] if name == self.robot.base_point else [200, 60, 40]
                       for name in self.plan_names]
        rec.log("world/plan", rr.LineStrips3D.from_fields(colors=plan_colors, radii=[0.004] * len(plan_colors),
                                                          labels=list(self.plan_names)), static=True)

    def blueprint(self) -> rrb.Blueprint:
        plots = [rrb.TimeSeriesView(name=title, origin="/", contents=list(paths))
                 for title, paths in self.panels()]
        return rrb.Blueprint(
            rrb.Horizontal(rrb.Spatial3DView(name="robot", origin="/world", eye_controls=self.eye()),
                           rrb.Vertical(*plots), column_shares=[3, 2]),
            collapse_panels=False)

    def eye(self) -> rrb.EyeControls3D:
        """The 3D view's first camera: the robot file's side view (the video's), at its standing pose.

        Without it the viewer frames the whole scene, whose 10 m ground leaves the robot a few
        pixels tall. Looking along +y from -y, with z up: +x to the right, as in the video."""
        spec = self.robot.drawing
        x = self._world(np.asarray(self.robot.standing, dtype=np.float64)[None])[0, self._reference_point, 0]
        target = [float(x), 0.0, spec.camera_height]
        rise = spec.camera_distance * math.sin(math.radians(_EYE_ELEVATION_DEG))
        return rrb.EyeControls3D(position=[float(x), -spec.camera_distance, spec.camera_height + rise],
                                 look_target=target, eye_up=[0.0, 0.0, 1.0])

    def log_scene(self, rec, t, x, force, x_ref) -> None:
        """The 3D scene at times t[T] (s): x[T, nx], force[T, K, dim] (N), x_ref[T, nx]."""
        times = [rr.TimeColumn("sim_time", duration=t)]
        world = self._world(x)
        if self.boxes:
            send_vec3(rec, "world/robot/boxes", times, centers=(BOX_CENTERS, world[:, self._box_points]))
        send_strips(rec, "world/robot/links", times, world[:, self._link_points], self._link_lengths)
        marker = self._world(x_ref)[:, [self._reference_point]]
        send_vec3(rec, "world/reference", times, positions=(POSITIONS, marker))
        if self.contact_names:
            feet = world[:, self._contact_points]
            arrows = force_vectors(force) * FORCE_ARROW_M_PER_N
            send_vec3(rec, "world/robot/contacts", times, positions=(POSITIONS, feet))
            send_vec3(rec, "world/robot/forces", times, origins=(ARROW_ORIGINS, feet),
                       vectors=(ARROW_VECTORS, arrows))

    def log_plan(self, rec, t, steps, X_plan) -> None:
        """Planned paths of the base, the reference point and the contacts: X_plan[M, N+1, nx] at times t[M] (s)."""
        M, N1, nx = X_plan.shape
        times = [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("mpc_step", sequence=steps)]
        world = self._world(X_plan.reshape(M * N1, nx)).reshape(M, N1, -1, 3)
        paths = world[:, :, self._plan_points].transpose(0, 2, 1, 3)   # [M, paths, N+1, 3]
        send_strips(rec, "world/plan", times, paths.reshape(M, -1, 3), [N1] * len(self._plan_points))
