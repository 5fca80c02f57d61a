"""What a closed-loop run produced, as arrays: the one record that the MPC
loop fills, the logger writes to .rrd, the replay reads back and the summary
is computed from (so `ciddp run` and `ciddp replay` report the same numbers).

Plant rate (one row per plant step i, at time t[i], state *before* the step):
    t[T], x[T, nx], u[T, nu] (applied, after clipping / noise / latency),
    force[T, K, dim] (ground force on each of the K contacts over the step: normal, tangential x[, y], N;
        dim 2 for a planar robot, 3 for a 3-D one),
    contact_height[T, K] (m, each contact point's height after the step),
    x_ref[T, nx] (reference at t[i])
MPC rate (one row per update j, at time mpc_t[j]):
    mpc_t[M], cost[M], iterations[M], alpha[M], regularization[M],
    solve_ms[M], failed[M] (bool), wall_s[M] (wall clock since the loop began),
    X_plan[M, N+1, nx], U_plan[M, N, nu], impulse_plan[M, N, K, dim] (N s),
    x_predicted[M, nx], t_predicted[M] (s): with mpc.latency_compensation = "predict", the state
        the update planned from, predicted for t_predicted (the plan's t0); NaN without it
Derived: prediction_error() [M, nx], the plant's state at t_predicted minus x_predicted.
"""

from __future__ import annotations

import numpy as np

PLANT_FIELDS = ("t", "x", "u", "force", "contact_height", "x_ref")
MPC_FIELDS = ("mpc_t", "cost", "iterations", "alpha", "regularization", "solve_ms",
              "failed", "wall_s", "X_plan", "U_plan", "impulse_plan", "x_predicted", "t_predicted")
# Fields a log written before them lacks: read back as NaN (no prediction).
NEWER_MPC_FIELDS = ("x_predicted", "t_predicted")


class Trace:
    """The arrays of one run, growing as rows are appended (storage doubles when full).

    Read the fields as attributes, e.g. ``trace.x`` (float64 [T, nx]) or
    ``trace.X_plan`` ([M, N+1, nx]); each is a view of the filled rows only
    (shapes and units in this module's docstring). ``n_plant`` (T) and
    ``n_mpc`` (M) count the rows, ``plant_dt`` / ``mpc_dt`` (s) are the
    rates, ``interrupted`` is True when Ctrl-C ended the run early,
    ``planner_build`` names the planner's build (compiled.build_description,
    None if unknown): the last bits of every planned number depend on it;
    ``diverged`` says how the plant diverged when that ended the run early.
    """

    def __init__(self, nx: int, nu: int, horizon: int, plant_dt: float, mpc_dt: float, *,
                 n_contacts: int = 0, capacity_plant: int = 1024, capacity_mpc: int = 256, dim: int = 2):
        self.nx, self.nu, self.horizon, self.n_contacts = nx, nu, horizon, n_contacts
        self.dim = dim  # rows of a contact force or impulse: (normal, x) planar, (normal, x, y) in 3-D
        self.plant_dt, self.mpc_dt = plant_dt, mpc_dt
        self.n_plant = 0
        self.n_mpc = 0
        self.interrupted = False  # set when Ctrl-C ended the run early
        self.planner_build: str | None = None
        self.diverged: str | None = None  # the plant's divergence that ended the run early, if one did
        self._plant = self._allocate_plant(capacity_plant)
        self._mpc = self._allocate_mpc(capacity_mpc)

    @classmethod
    def for_run(cls, scenario, *, capacity_plant: int = 1024, capacity_mpc: int = 256) -> "Trace":
        """The Trace of a scenario's run, the one place its shape comes from: the robot's nx, nu and
        contacts, the horizon (scenario.mpc.horizon, which the planner's N is built from), the
        plant step and the MPC period."""
        robot = scenario.robot_spec
        return cls(robot.nx, robot.nu, scenario.mpc.horizon, scenario.plant.dt, 1.0 / scenario.mpc.rate_hz,
                   n_contacts=len(robot.contacts), capacity_plant=capacity_plant, capacity_mpc=capacity_mpc,
                   dim=robot.dim)

    def _allocate_plant(self, n):
        nx, nu, K = self.nx, self.nu, self.n_contacts
        return {"t": np.zeros(n), "x": np.zeros((n, nx)), "u": np.zeros((n, nu)),
                "force": np.zeros((n, K, self.dim)), "contact_height": np.zeros((n, K)), "x_ref": np.zeros((n, nx))}

    def _allocate_mpc(self, n):
        nx, nu, N, K = self.nx, self.nu, self.horizon, self.n_contacts
        return {"mpc_t": np.zeros(n), "cost": np.zeros(n), "iterations": np.zeros(n, dtype=np.int64),
                "alpha": np.zeros(n), "regularization": np.zeros(n), "solve_ms": np.zeros(n),
                "failed": np.zeros(n, dtype=bool), "wall_s": np.zeros(n),
                "X_plan": np.zeros((n, N + 1, nx)), "U_plan": np.zeros((n, N, nu)),
                "impulse_plan": np.zeros((n, N, K, self.dim)),
                "x_predicted": np.full((n, nx), np.nan), "t_predicted": np.full(n, np.nan)}

    def bytes_for(self, n_plant: int, n_mpc: int) -> int:
        """Bytes the arrays of n_plant plant rows and n_mpc MPC rows take."""
        per_plant = sum(a.nbytes for a in self._allocate_plant(1).values())
        per_mpc = sum(a.nbytes for a in self._allocate_mpc(1).values())
        return n_plant * per_plant + n_mpc * per_mpc

    @staticmethod
    def _grow(store, n_used, make):
        bigger = make(2 * len(next(iter(store.values()))))
        for key, arr in store.items():
            bigger[key][:n_used] = arr[:n_used]
        return bigger

    def append_plant(self, t, x, u, force, contact_height, x_ref) -> None:
        row, p = self.n_plant, self._plant
        if row == len(p["t"]):
            p = self._plant = self._grow(p, row, self._allocate_plant)
        # One statement per field (no loop over a dict of them): this runs at every plant step.
        p["t"][row] = t
        p["x"][row] = x
        p["u"][row] = u
        p["force"][row] = force
        p["contact_height"][row] = contact_height
        p["x_ref"][row] = x_ref
        self.n_plant = row + 1

    def append_mpc(self, t, cost, iterations, alpha, regularization, solve_ms, failed, wall_s,
                   X_plan, U_plan, impulse_plan, x_predicted=np.nan, t_predicted=np.nan) -> None:
        if self.n_mpc == len(self._mpc["mpc_t"]):
            self._mpc = self._grow(self._mpc, self.n_mpc, self._allocate_mpc)
        values = (t, cost, iterations, alpha, regularization, solve_ms, failed, wall_s, X_plan, U_plan, impulse_plan,
                  x_predicted, t_predicted)
        for key, value in zip(MPC_FIELDS, values):
            self._mpc[key][self.n_mpc] = value
        self.n_mpc += 1

    def prediction_error(self) -> np.ndarray:
        """[M, nx]: per update, the plant's state at t_predicted (the row of that plant step) minus the
        state predicted for it; NaN without a prediction or where the run ended before t_predicted."""
        error = np.full((self.n_mpc, self.nx), np.nan)
        t_predicted = self.t_predicted
        known = np.isfinite(t_predicted)
        rows = np.zeros(self.n_mpc, dtype=np.int64)
        rows[known] = np.rint(t_predicted[known] / self.plant_dt).astype(np.int64)
        reached = known & (rows < self.n_plant)
        error[reached] = self.x[rows[reached]] - self.x_predicted[reached]
        return error

    def __getattr__(self, name):
        # Only called for names not found normally: the array fields.
        if name in PLANT_FIELDS:
            return self.__dict__["_plant"][name][: self.__dict__["n_plant"]]
        if name in MPC_FIELDS:
            return self.__dict__["_mpc"][name][: self.__dict__["n_mpc"]]
        raise AttributeError(name)

    @classmethod
    def from_arrays(cls, plant_dt: float, mpc_dt: float, **arrays) -> "Trace":
        """A Trace holding the given arrays (every field of PLANT_FIELDS and MPC_FIELDS; those of
        NEWER_MPC_FIELDS may be left out: NaN)."""
        x, U_plan = np.asarray(arrays["x"]), np.asarray(arrays["U_plan"])
        K = np.asarray(arrays["contact_height"]).shape[1]
        force = np.asarray(arrays["force"])
        trace = cls(x.shape[1], U_plan.shape[2], U_plan.shape[1], plant_dt, mpc_dt, n_contacts=K,
                    capacity_plant=1, capacity_mpc=1, dim=force.shape[2] if force.ndim == 3 else 2)
        trace._plant = {k: np.asarray(arrays[k]).copy() for k in PLANT_FIELDS}
        M = len(np.asarray(arrays["mpc_t"]))
        absent = {"x_predicted": np.full((M, x.shape[1]), np.nan), "t_predicted": np.full(M, np.nan)}
        trace._mpc = {k: np.asarray(arrays[k] if k in arrays else absent[k]).copy() for k in MPC_FIELDS}
        trace.n_plant, trace.n_mpc = len(trace._plant["t"]), len(trace._mpc["mpc_t"])
        return trace
