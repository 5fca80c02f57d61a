"""The log's layout, what the writer and the reader agree on: the entity paths below, the format
marker, the ciddp application id, LogError.

A run's `.rrd` file holds two things on the same timelines:

* what a person looks at in the viewer: `Scalars` series (plant/..., planner/...),
  a 3D scene (world/...) and a blueprint that lays them out;
* what a program reads back: the Trace's raw arrays at full float64 precision
  (raw/plant, raw/mpc) and JSON metadata (meta/...), from which `read_run`
  rebuilds the Trace bit for bit. The replay uses only these.

Entity paths (static = logged once, without a timeline):

    meta/ciddp          static  TextDocument, JSON header: format marker and version,
                                robot, trace shapes, plant_dt / mpc_dt, names
    meta/scenario       static  TextDocument, JSON: the fully resolved scenario
    meta/versions       static  TextDocument, JSON: ciddp, mujoco, casadi, rerun-sdk, numpy, python, git,
                                robot_file and mjcf (path and content hash), planner_build (what
                                the planned numbers' last bits depend on)
    meta/status         static  TextDocument, JSON: written by close(): n_plant, n_mpc, interrupted,
                                diverged (how the plant diverged, when that ended the run; else null)
    meta/summary        static  TextDocument, JSON: write_summary()
    raw/plant           sim_time        raw:row (int64), raw:<field> for every Trace.PLANT_FIELDS
    raw/mpc             sim_time, mpc_step  raw:<field> for every Trace.MPC_FIELDS
    plant/q, plant/qd, plant/ref/q, plant/ref/qd    one series per joint        plant rate
    plant/u                                         one series per actuator     plant rate
    plant/force, plant/contact_height               per contact (force: normal, tangential)
    planner/cost, planner/solve_ms                  MPC rate
    planner/solver                                  iterations, alpha, regularization,
                                                    failed_total, wall_s (s), MPC rate
    planner/impulse                                 per contact: normal, tangential, MPC rate
    world/ground (static), world/robot/{boxes,links,contacts,forces},
    world/reference                                 3D scene, every SCENE_EVERY_S
    world/plan                                      the planned paths, every PLAN_EVERY_S

Each viewer entity is one `send_columns` per flush with all its series as
one multi-valued column, so logging costs a few dozen sends per flush
whatever the robot; the planned paths are drawn at a reduced rate while the
raw columns keep every plan.

Raw arrays are one component per Trace field, one list of float64 (int64 for
iterations, bool for failed) per row: a row of x[T, nx] is a list of nx values,
a row of X_plan[M, N+1, nx] the (N+1)*nx values in C order.

A recording can stream to a live viewer as well as to the file
(controller.log.live.LiveViewer: connect to a running viewer, spawn one, or
serve one); the file is written the same either way.
"""

from __future__ import annotations

APPLICATION_ID = "ciddp"
FORMAT = "ciddp-log"
FORMAT_VERSION = 2
SOLVER_SERIES = ("iterations", "alpha", "regularization", "failed_total", "wall_s")  # planner/solver
ROW = "row"   # raw/plant's component of row indices (raw:row)


class LogError(Exception):
    """A log that cannot be written or read: the message is one line for the user."""
