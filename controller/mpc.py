"""Receding-horizon loop (the paper's section II-C) around any Plant.

Start-up (once): DDP to convergence with the static reference (desired
velocity zero), then to convergence with the task's reference from that plan.
Every update afterwards: the previous plan shifted to the current time as the
warm start, at most ``max_iter_per_update`` DDP iterations. With single
shooting the shifted controls are rolled out from the measured state; with
``[ddp] shooting = "multiple"`` the shifted states are kept too and the
mismatch with the measured state is the first defect, fbar_0 = x - X_0
(docs/design.md, (M1)), closed over the iterations. Between updates,
at every plant step, the policy

    u = ubar_k + K_k (x - xbar(t))

with k the plan step containing t and xbar interpolated linearly between
plan states (the plant runs model.dt / plant.dt steps per planner step,
as the scenario sets the two). A new plan takes
effect at once (latency "none", as in the paper), after a fixed delay, or
after its measured solve time (in simulated time: the plant keeps the old
policy meanwhile, as a real robot would). With a delay longer than the MPC
period several plans are in flight; each takes effect at its own time, and
a plan due before an older one supersedes it.

Latency compensation (``latency_compensation = "predict"``, the default): a plan made
from the state as measured at t is late twice, by the MPC's delay (the plan
takes effect at t + d) and by the plant's actuation delay (a command given
at t acts at t + k plant steps, ``plant.latency_steps``). With "predict"
each update first rolls the planner's model, stepped at the plant's rate,
forward from the measured state over those m + k plant steps (m: the plant
steps until the plan takes effect), under the controls the robot will get
meanwhile: the k commands already given, then those the plans in force will
give (each with its feedback on the predicted state). It plans from that
predicted state, with its time base t0 at the predicted time, so its knot 0
is the state when its first command acts. Between updates the command given
at t acts at t + k dt_plant, so the policy is read there, at the state
predicted for that time from the measured one (k model steps under the
commands still queued: a Smith predictor). With k = 0 the policy reads the
measured state as before. Every update records its prediction
(``UpdateInfo.x_predicted`` at ``t_predicted``), which the trace compares
with the state the plant reached then. Without any latency (plant and MPC)
nothing is predicted and the loop is the uncompensated one, bit for bit.

An update that fails is counted. With no step accepted (no descent) the new
plan is the warm start itself (single shooting: the shifted controls rolled
out from the measured state; multiple: the shifted plan, defects and all);
with no finite trajectory at all the previous plan stays in force.
The plant never receives NaN.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ciddp.controller.reference import Reference
from ciddp.planner.ddp import DDP, horizon_setting
from ciddp.planner.settings import check_rule, run_time

LATENCIES = ("none", "fixed", "measured")
COMPENSATIONS = ("none", "predict")
WARM_STARTS = ("reference", "static_first")


@dataclass(frozen=True)
class MPCSettings:
    """Scenario table: [mpc]. Compile-time: decides the planner's generated C. Run-time: the loop's."""

    # compile-time: N planner steps, unrolled in the backward pass (the generated C grows with N);
    # its rule is planner.ddp.HORIZON_RULE, which DDP checks too
    horizon: int = horizon_setting(50)
    # run-time: MPC updates per second
    rate_hz: float = run_time(200.0, "> 0")
    # run-time: DDP iterations per update after start-up
    max_iter_per_update: int = run_time(2, ">= 1")
    # run-time: iterations of each start-up solve
    startup_max_iter: int = run_time(200, ">= 1")
    # run-time: "none" | "fixed" | "measured"
    latency: str = run_time("none", choices=LATENCIES)
    # run-time: the fixed compute delay, s (latency = "fixed")
    latency_s: float = run_time(0.0, ">= 0")
    # run-time: "predict" (plan from the state predicted for when the plan acts, over the MPC's delay and
    # the plant's latency_steps) | "none" (plan from the state as measured, applied late: the paper's)
    latency_compensation: str = run_time("predict", choices=COMPENSATIONS)
    # run-time (Python): contact-explicit near the present: at every update after start-up, the
    # first k knots take the hard gradient (rho = 0) of the mode the warm start (the previous
    # plan) has there; beyond them the relaxed one (DDP.set_explicit_knots). 0: off
    explicit_knots: int = run_time(0, ">= 0")
    # run-time (Python): the start-up's first guess. "reference": the scenario's reference held
    # at its start time (velocities zero), then moving; "static_first": a solve that holds the
    # robot where it starts (its velocities zero) before those two
    warm_start: str = run_time("reference", choices=WARM_STARTS)


def predicts(settings: MPCSettings, actuation_delay: int) -> bool:
    """Whether the loop predicts: "predict" and some latency, the MPC's or the plant's (actuation_delay,
    plant steps). Without any there is nothing to predict and the loop is the uncompensated one."""
    return settings.latency_compensation == "predict" and (actuation_delay > 0 or settings.latency != "none")


@dataclass
class Plan:
    """A solved horizon, valid from t0: X[N+1, nx], U[N, nu], K[N, nu, nx]."""

    t0: float
    X: np.ndarray
    U: np.ndarray
    K: np.ndarray
    impulses: np.ndarray

    def __post_init__(self):
        # The policy is affine in x on each plan step, u = a_k - frac b_k + K_k x
        # with a_k = U_k - K_k X_k and b_k = K_k (X_k+1 - X_k): precomputed once
        # per plan, so that the 1 kHz policy is three small numpy operations.
        self.offset = self.U - np.einsum("kij,kj->ki", self.K, self.X[:-1])
        self.slope = np.einsum("kij,kj->ki", self.K, self.X[1:] - self.X[:-1])


@dataclass
class UpdateInfo:
    """What one update did, for the trace."""

    cost: float
    iterations: int
    alpha: float
    regularization: float
    solve_ms: float
    failed: bool
    plan: Plan
    # The state the plan starts from, predicted for t_predicted (s); None and NaN when nothing is predicted.
    x_predicted: np.ndarray | None = None
    t_predicted: float = float("nan")


class MPC:
    """The receding-horizon controller: ``start`` once, then ``update`` and ``control``."""

    def __init__(self, ddp: DDP, weights, settings: MPCSettings, reference: Reference,
                 clock=time.perf_counter, *, plant_dt: float | None = None, actuation_delay: int = 0,
                 predictor=None):
        """plant_dt (s), actuation_delay (plant steps: the plant's latency_steps) and predictor (the
        planner's model at the plant's step, ``model.with_settings(dt=plant_dt)``) are what
        ``latency_compensation = "predict"`` needs where there is a latency; otherwise not used."""
        self.ddp, self.settings, self.reference = ddp, settings, reference
        self.weights = weights.vector(ddp.nx, ddp.nu, ddp.rocking, ddp.shaping)
        self.dt, self.N = ddp.model.dt, ddp.N
        self.period = 1.0 / settings.rate_hz
        self.clock = clock
        self.failed_updates = 0
        check_rule("mpc.explicit_knots", settings.explicit_knots, f"in [0, {self.N}]")  # at most the horizon
        self._X_ref = np.zeros((self.N + 1, ddp.nx))
        self._U0 = np.zeros((self.N, ddp.nu))
        self._X0 = np.zeros((self.N + 1, ddp.nx)) if ddp.settings.shooting == "multiple" else None
        self.active: Plan | None = None
        # Plans computed but not yet in force, oldest first, each with the time it takes effect:
        # with a delay longer than the MPC period several are in flight at once.
        self._pending: list[tuple[float, Plan]] = []
        self.predict = predicts(settings, actuation_delay)
        if self.predict and (plant_dt is None or predictor is None):
            raise ValueError('latency_compensation = "predict" with a latency needs plant_dt and a predictor '
                             '(ciddp.controller.experiment.build passes them), or latency_compensation = "none"')
        self.plant_dt, self.delay_steps, self.predictor = plant_dt, int(actuation_delay), predictor
        # The last delay_steps commands given, oldest first, as the plant's latency queue holds them
        # (clipped to the limits): the controls the plant applies over the next delay_steps steps.
        self._given: deque = deque()
        self._last_solve_s = 0.0   # "measured" latency: the delay predicted for the next plan

    # ---------------------------------------------------------------- planning
    def start(self, t: float, x: np.ndarray) -> UpdateInfo:
        """The two start-up solves, from controls that hold the robot where it is.

        With "predict" the start-up plan starts where the robot will be when its first command acts,
        after the plant's actuation delay (the plant's queue starts with zeros)."""
        began = self.clock()
        self._given = deque(np.zeros(self.ddp.nu) for _ in range(self.delay_steps if self.predict else 0))
        x_plan, t_plan = self._predicted(t, x, 0) if self.predict else (x, t)
        self._U0[:] = self.ddp.model.nominal_control()
        self.ddp.set_explicit_knots(0)  # no previous plan has modes to keep yet
        iterations = 0
        for standing, static in ([(True, True)] if self.settings.warm_start == "static_first" else []) + [
                (False, True), (False, False)]:
            self.reference.horizon(t_plan, self.N, self.dt, self._X_ref, static=static)
            if standing:  # the start state held: the nominal control's neighbourhood, an easy problem
                nq = self.ddp.model.nq
                self._X_ref[:] = np.concatenate([x_plan[:nq], np.zeros(self.ddp.nx - nq)])
            result = self.ddp.solve(x_plan, self._U0, self._X_ref, self.weights, self.settings.startup_max_iter)
            iterations += result.iterations
            self._U0[:] = result.U
        info = self._accept(t_plan, result, iterations, self.clock() - began, x_plan)
        self.active, self._pending = info.plan, []
        return info

    def update(self, t: float, x: np.ndarray) -> UpdateInfo:
        """One receding-horizon update from state x at time t.

        With "predict" it plans from the state predicted for when the plan's first command acts, and
        the plan's time base starts there (see the module docstring)."""
        began = self.clock()
        self.ddp.set_explicit_knots(self.settings.explicit_knots)
        x_plan, t_plan = self._predicted(t, x, self._mpc_delay_steps()) if self.predict else (x, t)
        self._shifted_controls(t_plan, self._U0)
        if self._X0 is not None:
            self._shifted_states(t_plan, self._X0)
        self.reference.horizon(t_plan, self.N, self.dt, self._X_ref)
        result = self.ddp.solve(x_plan, self._U0, self._X_ref, self.weights, self.settings.max_iter_per_update,
                                self._X0)
        seconds = self.clock() - began
        info = self._accept(t_plan, result, result.iterations, seconds, x_plan)
        self._last_solve_s = seconds
        if result.ok:
            # Also after "no descent": then the plan is the previous one shifted,
            # rolled out from the measured state, with gains about that rollout.
            self._schedule(t, info)
        return info

    # ---------------------------------------------------------------- prediction
    def _mpc_delay_steps(self) -> int:
        """Plant steps from an update until its plan is in force: the fixed delay, or for "measured"
        the last update's solve time (this one's is not known before it is solved), rounded up."""
        s = self.settings
        delay = {"none": 0.0, "fixed": s.latency_s, "measured": self._last_solve_s}[s.latency]
        return int(math.ceil(delay / self.plant_dt - 1e-9)) if delay > 0 else 0

    def _predicted(self, t: float, x: np.ndarray, m: int) -> tuple[np.ndarray, float]:
        """(x_hat (nx,), t_hat): the state the plant will be in at t_hat = t + (m + k) plant steps,
        when the first command of a plan in force m steps after t acts (k = delay_steps).

        The predictor is stepped from the measured x under the controls the plant will apply: first
        the k commands already given (the plant's queue), then those given at t, t + dt, ... by the
        plans in force then, each read at the time it acts and at the state predicted for it, as
        control() will give them."""
        k, dt = self.delay_steps, self.plant_dt
        x_hat = np.array(x, dtype=float)
        for n in range(m + k):
            if n < k:
                u = self._given[n]
            else:   # given at t + (n - k) dt, acting now, at t + n dt
                u = self._clip(self._policy(self._plan_at(t + (n - k) * dt), t + n * dt, x_hat))
            x_hat = self.predictor.step(x_hat, u)
        return x_hat, t + (m + k) * dt

    def _plan_at(self, t: float) -> Plan:
        """The plan that will be in force at t (as _take_effect will choose it)."""
        plan = self.active
        for when, pending in self._pending:
            if t >= when - 1e-12:
                plan = pending
        return plan

    def _clip(self, u: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(u, self.ddp.model.u_min), self.ddp.model.u_max)

    def _shifted_controls(self, t: float, out: np.ndarray) -> None:
        """The previous plan's controls from time t on, the last one held."""
        plan = self._latest_plan()
        _shifted(plan.U, self._shift(t, plan), out)

    def _shifted_states(self, t: float, out: np.ndarray) -> None:
        """The previous plan's states from time t on, the last one held."""
        plan = self._latest_plan()
        _shifted(plan.X, self._shift(t, plan), out)

    def _shift(self, t: float, plan: Plan) -> int:
        """The previous plan's knot nearest to t, a tie to the later one. Half up with a margin, not
        round(): at an MPC period of 1.5 knots (t - t0) / dt lands on either side of 1.5 by round-off,
        and round() would then shift by 1 or 2 knots as the bits fall."""
        return min(max(math.floor((t - plan.t0) / self.dt + 0.5 + 1e-9), 0), self.N - 1)

    def _latest_plan(self) -> Plan:
        return self._pending[-1][1] if self._pending else self.active

    def _accept(self, t: float, result, iterations: int, seconds: float, x_plan: np.ndarray) -> UpdateInfo:
        accepted = [a for a in result.alphas if a > 0]
        # Failed: no finite trajectory, or not one step accepted (no descent) short of convergence.
        failed = not result.ok or (not accepted and result.stop_reason != "converged")
        if failed:
            self.failed_updates += 1
        plan = Plan(t, result.X, result.U, result.K, result.impulses)
        predicted = (np.array(x_plan, dtype=float), t) if self.predict else (None, float("nan"))
        return UpdateInfo(result.cost, iterations, accepted[-1] if accepted else 0.0,
                          self.ddp.mu, 1e3 * seconds, failed, plan, *predicted)

    def _schedule(self, t: float, info: UpdateInfo) -> None:
        s = self.settings
        delay = {"none": 0.0, "fixed": s.latency_s, "measured": info.solve_ms * 1e-3}[s.latency]
        if delay <= 0.0:
            self.active, self._pending = info.plan, []
        else:
            self._pending.append((t + delay, info.plan))

    # ---------------------------------------------------------------- acting
    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        """The command at plant time t: u = ubar_k + K_k (x - xbar(t)).

        With "predict" and an actuation delay of k plant steps the command acts at t + k dt_plant:
        the policy is read there, at the state predicted for then from x under the k commands still
        queued. Called once per plant step (it records the command given)."""
        if self._pending:
            self._take_effect(t)
        if not (self.predict and self.delay_steps):
            return self._policy(self.active, t, x)
        x_hat = x
        for queued in self._given:
            x_hat = self.predictor.step(x_hat, queued)
        u = self._policy(self.active, t + self.delay_steps * self.plant_dt, x_hat)
        self._given.popleft()
        self._given.append(self._clip(u))
        return u

    def _policy(self, plan: Plan, t: float, x: np.ndarray) -> np.ndarray:
        """The plan's policy at time t and state x (before t0: its first knot)."""
        s = (t - plan.t0) / self.dt
        # s < 0 (read before t0) only under "predict" with a measured delay shorter than the last one
        k = min(max(int(s + 1e-9), 0), self.N - 1)
        frac = min(max(s - k, 0.0), 1.0)
        # Not clipped here: the plant clips to its actuator limits and counts saturation.
        return plan.offset[k] - frac * plan.slope[k] + plan.K[k] @ x

    def _take_effect(self, t: float) -> None:
        """The newest pending plan whose time has come is in force; it supersedes the older ones
        (with a measured delay a later plan can be due before an earlier one)."""
        due = [i for i, (when, _) in enumerate(self._pending) if t >= when - 1e-12]
        if due:
            self.active = self._pending[due[-1]][1]
            del self._pending[:due[-1] + 1]


def _shifted(rows: np.ndarray, start: int, out: np.ndarray) -> None:
    """out[i] = rows[start + i], the last row held once rows run out (out has as many rows as rows)."""
    kept = len(out) - start
    out[:kept] = rows[start:]
    out[kept:] = rows[-1]
