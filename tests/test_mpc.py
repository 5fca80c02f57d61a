"""The receding-horizon loop's mechanics: start-up, shifting, policy, latency, failures, references."""

import dataclasses
import time

import numpy as np
import pytest

from ciddp.controller.experiment import build, run_experiment
from ciddp.controller.mpc import MPC, MPCSettings
from ciddp.controller.reference import Reference, ReferenceSettings
from ciddp.controller.scenario import load_scenario
from ciddp.controller.summary import summarize
from ciddp.planner.ddp import DDPResult


@pytest.fixture(scope="module")
def experiment():
    return build(load_scenario("hop_in_place", plant="model"))


@pytest.fixture()
def mpc(experiment):
    e = experiment
    return MPC(e.ddp, e.scenario.cost, e.scenario.mpc, Reference(e.scenario.reference, 8))


def test_startup_plan_is_converged_and_feasible(mpc, experiment):
    info = mpc.start(0.0, experiment.x0)
    plan = mpc.active
    assert info.iterations > 2 and not info.failed
    assert np.all(np.abs(plan.U) <= mpc.ddp.model.u_max + 1e-12)
    assert np.array_equal(plan.X[0], experiment.x0)
    # the plan is a rollout of its own controls through the planner's model
    assert np.allclose(mpc.ddp.model.rollout(experiment.x0, plan.U), plan.X, atol=1e-12)


def test_policy_is_feedforward_plus_feedback_about_interpolated_plan(mpc, experiment):
    mpc.start(0.0, experiment.x0)
    p, dt = mpc.active, mpc.dt
    x = p.X[1] + 0.01
    assert np.allclose(mpc.control(dt, x), p.U[1] + p.K[1] @ (x - p.X[1]))
    halfway = 0.5 * (p.X[1] + p.X[2])
    assert np.allclose(mpc.control(1.5 * dt, x), p.U[1] + p.K[1] @ (x - halfway))


def test_warm_start_is_the_previous_plan_shifted(mpc, experiment):
    mpc.start(0.0, experiment.x0)
    previous = mpc.active.U.copy()
    U0 = np.zeros_like(previous)
    mpc._shifted_controls(2 * mpc.dt, U0)
    assert np.array_equal(U0[:-2], previous[2:])
    assert np.array_equal(U0[-2:], [previous[-1], previous[-1]])


def test_the_warm_start_shifts_to_the_nearest_knot_and_a_tie_to_the_later_one(mpc, experiment):
    """At 1.5 knots per update the elapsed time lands on either side of 1.5 by round-off (here 15
    plant steps of 0.5 ms against 5 ms knots, as the loop's times are made); the shift must be 2
    every time, as below the tie it is 1 and above it 2."""
    mpc.start(0.0, experiment.x0)
    assert mpc.dt == 0.005
    elapsed = [(15 * (k + 1) * 0.0005, 15 * k * 0.0005) for k in range(200)]
    assert {round((t - t0) / mpc.dt) for t, t0 in elapsed} == {1, 2}   # what round() would do
    shifts = {mpc._shift(t, dataclasses.replace(mpc.active, t0=t0)) for t, t0 in elapsed}
    assert shifts == {2}
    assert mpc._shift(1.4 * mpc.dt, mpc.active) == 1 and mpc._shift(1.6 * mpc.dt, mpc.active) == 2


def started_with_latency(e, latency_s: float) -> MPC:
    """An MPC of the experiment's scenario with a fixed latency, uncompensated, after its start-up."""
    settings = dataclasses.replace(e.scenario.mpc, latency="fixed", latency_s=latency_s, latency_compensation="none")
    mpc = MPC(e.ddp, e.scenario.cost, settings, Reference(e.scenario.reference, 8))
    mpc.start(0.0, e.x0)
    return mpc


def test_fixed_latency_delays_the_new_plan(experiment):
    mpc = started_with_latency(experiment, 0.003)
    old = mpc.active
    x = old.X[1]
    mpc.update(0.005, x)
    assert mpc.active is old  # computed, not yet in force
    mpc.control(0.007, x)
    assert mpc.active is old
    mpc.control(0.008, x)
    assert mpc.active is not old and mpc.active.t0 == 0.005


def test_a_latency_longer_than_the_mpc_period_applies_every_plan_in_turn(experiment):
    """12 ms at 5 ms per update: three plans in flight, each in force 12 ms after its update
    (the pending plan was overwritten by the next update, so none was ever applied)."""
    mpc = started_with_latency(experiment, 0.012)
    start_plan = mpc.active
    x = start_plan.X[1]
    in_force = []
    for i in range(1, 9):
        t = 0.005 * i
        mpc.update(t, x)
        for step in range(5):
            mpc.control(t + 0.001 * step, x)
            in_force.append(round(mpc.active.t0, 6))
    assert in_force[:12] == [0.0] * 12  # until 0.017 the start-up plan
    assert sorted(set(in_force)) == [0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03]
    assert in_force[12] == 0.005 and in_force[17] == 0.01  # t = 0.017, 0.022: each 12 ms after its update


def test_a_plan_due_before_an_older_one_supersedes_it(experiment):
    """With a measured delay a later plan can be ready before an earlier one: the newest due plan wins."""
    mpc = started_with_latency(experiment, 0.02)
    x = mpc.active.X[1]
    mpc.update(0.005, x)   # due at 0.025
    slow = mpc._pending[-1][1]
    mpc.settings = dataclasses.replace(mpc.settings, latency_s=0.001)
    mpc.update(0.010, x)   # due at 0.011
    mpc.control(0.011, x)
    assert mpc.active.t0 == 0.010 and not mpc._pending  # the older plan is dropped, never applied
    assert mpc.active is not slow


def test_a_failed_update_keeps_the_previous_plan_and_is_counted(mpc, experiment, monkeypatch):
    mpc.start(0.0, experiment.x0)
    before = mpc.active
    ddp = mpc.ddp
    nan_plan = DDPResult(np.full((ddp.N + 1, 8), np.nan), np.zeros((ddp.N, 2)), np.zeros((ddp.N, 2, 8)),
                         np.nan, False, "initial_rollout_diverged", 0, impulses=np.zeros((ddp.N, 1, 2)))
    monkeypatch.setattr(ddp, "solve", lambda *a, **k: nan_plan)
    info = mpc.update(0.005, before.X[1])
    assert info.failed and mpc.failed_updates == 1
    assert mpc.active is before
    assert np.all(np.isfinite(mpc.control(0.006, before.X[1])))


def test_the_loop_keeps_going_through_failed_updates(experiment, monkeypatch):
    """Every other update fails: the run still completes with finite controls and counts them."""
    scenario = load_scenario("hop_in_place", plant="model", duration=0.2)
    e = build(scenario)
    real_solve, calls = e.ddp.solve, []

    def flaky(*args, **kwargs):
        calls.append(1)
        update = len(calls) - 2  # the first two calls are the start-up solves
        if update > 0 and update % 2 == 0:
            return DDPResult(np.zeros((51, 8)), np.zeros((50, 2)), np.zeros((50, 2, 8)), 0.0, False,
                             "initial_rollout_diverged", 0, impulses=np.zeros((50, 1, 2)))
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(e.ddp, "solve", flaky)
    trace = run_experiment(scenario, experiment=e)
    assert trace.n_plant == 200 and trace.n_mpc == 40
    assert np.all(np.isfinite(trace.u))
    assert list(np.flatnonzero(trace.failed)) == list(range(2, 40, 2))


def test_references():
    const = Reference(ReferenceSettings(kind="constant", target=(0, 0.6, 0, 0.3, 0, 0, 0, 0)), 8)
    out = np.zeros((3, 8))
    assert np.array_equal(const.horizon(1.0, 2, 0.005, out), np.tile(const.target, (3, 1)))

    step = Reference(ReferenceSettings(kind="step", target=(1.0,) * 8, initial=(0.0,) * 8, step_time=0.01), 8)
    assert np.array_equal(step.horizon(0.0, 2, 0.005, out)[:, 0], [0, 0, 1])

    moving = Reference(ReferenceSettings(kind="velocity", target=(0, 0.3, 0, 0.3, 0, 0, 0, 0),
                                         velocity=(0.5, 0, 0, 0)), 8)
    X = moving.horizon(2.0, 2, 0.005, out)
    assert np.allclose(X[:, 0], [1.0, 1.0025, 1.005]) and np.allclose(X[:, 4], 0.5)
    static = moving.horizon(2.0, 2, 0.005, out.copy(), static=True)
    assert np.allclose(static[:, 0], 1.0) and np.allclose(static[:, 4], 0.0)


def test_mpc_settings_defaults_follow_the_paper():
    s = MPCSettings()
    assert (s.horizon, s.rate_hz, s.max_iter_per_update, s.latency) == (50, 200.0, 2, "none")
    # not the paper's: latency compensation (issue 27), which changes only a run with a latency
    assert s.latency_compensation == "predict"


def test_multiple_shooting_warm_starts_from_the_shifted_states_with_the_gap_at_x0():
    e = build(load_scenario("hop_in_place", plant="model", overrides=['ddp.shooting="multiple"']))
    mpc = MPC(e.ddp, e.scenario.cost, e.scenario.mpc, Reference(e.scenario.reference, 8))
    mpc.start(0.0, e.x0)
    previous = mpc.active
    loads = []
    original = e.ddp.load

    def load(x0, U0, X_ref, weights, X0=None):
        J = original(x0, U0, X_ref, weights, X0)
        loads.append((X0.copy(), e.ddp.gaps.copy()))
        return J

    e.ddp.load = load
    x = previous.X[2] + 0.01  # the measured state, off the plan
    mpc.update(2 * mpc.dt, x)
    X0, gaps = loads[0]
    assert np.array_equal(X0[:-2], previous.X[2:]) and np.array_equal(X0[-2:], [previous.X[-1]] * 2)
    np.testing.assert_allclose(gaps[0], x - previous.X[2], rtol=0, atol=1e-15)  # (M1): fbar_0 = x - X_0
    assert np.abs(gaps[1:-2]).max() < 1e-9     # the plan was a rollout: no defect along it
    assert np.abs(gaps[-1]).max() > 1e-6       # the held last state breaks the dynamics


# ---------------------------------------------------------------- latency compensation (issue 27)

def predicting(e, **mpc) -> MPC:
    """An MPC of the experiment's scenario with latency_compensation = "predict" (and `mpc`'s settings), on
    the planner's model at the plant's 1 ms step with a plant latency of `delay` steps."""
    delay, clock = mpc.pop("delay", 0), mpc.pop("clock", time.perf_counter)
    settings = dataclasses.replace(e.scenario.mpc, latency_compensation="predict", **mpc)
    return MPC(e.ddp, e.scenario.cost, settings, Reference(e.scenario.reference, 8), clock=clock, plant_dt=0.001,
               actuation_delay=delay, predictor=e.ddp.model.with_settings(dt=0.001))


def test_a_predicted_plan_starts_at_the_time_it_acts_from_its_first_knot(experiment):
    """Fixed 3 ms: the plan of the update at 5 ms is made from the state predicted for 8 ms, from there on
    (t0 = 8 ms), and in force at 8 ms at its first knot: there its policy at its own first state is U[0]."""
    mpc = predicting(experiment, latency="fixed", latency_s=0.003)
    start = mpc.start(0.0, experiment.x0)
    assert start.t_predicted == 0.0 and np.array_equal(start.x_predicted, experiment.x0)   # no plant delay
    old = mpc.active
    x = old.X[1]
    info = mpc.update(0.005, x)
    assert info.t_predicted == pytest.approx(0.008, abs=1e-15) and info.plan.t0 == info.t_predicted
    # the prediction: three plant steps of the start-up plan's policy, which is in force until 8 ms
    x_hat = x
    for t in (0.005, 0.006, 0.007):
        x_hat = mpc.predictor.step(x_hat, mpc._clip(mpc._policy(old, t, x_hat)))
    assert np.array_equal(info.x_predicted, x_hat) and np.array_equal(info.plan.X[0], x_hat)
    mpc.control(0.007, x)
    assert mpc.active is old
    assert np.allclose(mpc.control(0.008, info.plan.X[0]), info.plan.U[0], rtol=0, atol=1e-12)
    assert mpc.active is info.plan


def test_a_measured_delay_is_predicted_by_the_last_solve_time(experiment):
    """latency = "measured": an update's own solve time is known only after it, so its prediction spans the
    last update's (3.5 ms here, by a clock that advances 3.5 ms per reading: 4 plant steps), and the plan,
    in force after its own 3.5 ms, is read from knot 0 at 4 ms."""
    ticks = iter(np.arange(0.0, 1.0, 0.0035))
    mpc = predicting(experiment, latency="measured", clock=lambda: float(next(ticks)))
    mpc.start(0.0, experiment.x0)
    x = mpc.active.X[1]
    first = mpc.update(0.005, x)          # no update before it: no delay predicted
    assert first.t_predicted == 0.005 and np.array_equal(first.x_predicted, x)
    second = mpc.update(0.010, x)
    assert second.solve_ms == pytest.approx(3.5) and second.t_predicted == pytest.approx(0.014, abs=1e-15)
    mpc.control(0.013, x)
    assert mpc.active is not second.plan
    mpc.control(0.014, x)
    assert mpc.active is second.plan


def test_with_a_plant_delay_the_policy_is_read_when_the_command_acts(experiment):
    """A plant latency of 4 steps: the start-up plan starts 4 ms on, from the state the queued zero commands
    lead to, and control(t, x) is the policy at t + 4 ms at the state predicted for then."""
    mpc = predicting(experiment, delay=4)
    x0 = experiment.x0
    info = mpc.start(0.0, x0)
    x_hat = x0
    for _ in range(4):
        x_hat = mpc.predictor.step(x_hat, np.zeros(2))
    assert info.t_predicted == pytest.approx(0.004, abs=1e-15) and np.array_equal(info.x_predicted, x_hat)
    plan = mpc.active
    assert plan.t0 == info.t_predicted and np.array_equal(plan.X[0], x_hat)
    u = mpc.control(0.0, x0)                 # acts at 4 ms: the plan's first knot, at its own first state
    assert np.allclose(u, plan.U[0], rtol=0, atol=1e-12)
    assert np.array_equal(mpc._given[-1], mpc._clip(u)) and len(mpc._given) == 4


def test_on_the_twin_the_prediction_is_exact(tmp_path):
    """The plant is the planner's own model (no mismatch) with 7 ms of actuation delay and the MPC's
    fixed 8 ms on top: every prediction, 15 plant steps ahead, matches the state reached to round-off,
    and the plan starts there."""
    scenario = load_scenario("hop_in_place", plant="model", duration=1.0,
                             overrides=["plant.latency_steps=7", "mpc.latency=fixed", "mpc.latency_s=0.008",
                                        "mpc.latency_compensation=predict"])
    trace = run_experiment(scenario)
    error = trace.prediction_error()
    reached = np.all(np.isfinite(error), axis=1)
    assert reached.sum() == trace.n_mpc - 3           # the last three are due after the run's end
    assert np.allclose(trace.t_predicted[1:], trace.mpc_t[1:] + 0.015, rtol=0, atol=1e-12)
    assert trace.t_predicted[0] == pytest.approx(0.007)  # the start-up plan: the plant's delay alone
    assert np.max(np.abs(error[reached])) < 1e-9
    assert np.array_equal(trace.X_plan[:, 0], trace.x_predicted)
    summary = summarize(trace, scenario)
    assert summary["prediction_error_rms"] < 1e-9 and summary["hops"] >= 3
    # the states predicted are not the states measured: 15 ms of motion lies between them
    measured = trace.x[np.rint(trace.mpc_t / 0.001).astype(int)]
    assert np.max(np.abs(measured - trace.x_predicted)) > 0.01


@pytest.mark.parametrize("overrides", [["plant.latency_steps=3", "mpc.latency_compensation=none"],
                                       ["plant.latency_steps=0"]])
def test_without_compensation_or_latency_nothing_is_predicted(overrides):
    scenario = load_scenario("hop_in_place", plant="model", duration=0.1, overrides=overrides)
    trace = run_experiment(scenario)
    assert np.all(np.isnan(trace.x_predicted)) and np.all(np.isnan(trace.t_predicted))
    assert summarize(trace, scenario)["prediction_error_rms"] is None


def test_without_latency_predict_is_the_uncompensated_loop_bit_for_bit():
    runs = [run_experiment(load_scenario("hop_in_place", plant="model", duration=0.3,
                                         overrides=[f"mpc.latency_compensation={c}"])) for c in ("none", "predict")]
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].U_plan, runs[1].U_plan)


@pytest.mark.slow
def test_prediction_holds_hop_in_place_through_19_ms_on_mujoco():
    """hop_in_place on MuJoCo with 19 ms of actuation delay, seeds 0-4: planned from the state as measured it
    drifts over a quarter of a metre away on some seeds; planned from the predicted state it hops on the spot
    on every one (hopper_robustness's 16-20 ms bin, docs/sweeps.md). The prediction is no longer exact
    (MuJoCo is not the model), but close. The uncompensated loop is chaotic (that bin fails 39 % of its
    draws), so which seeds drift moves with the arithmetic: its claim is a count (measured: 3 of the 5)."""
    drifted = 0
    for seed in range(5):
        figures = {}
        for compensation in ("none", "predict"):
            scenario = load_scenario("hop_in_place", overrides=["plant.latency_steps=19", f"seed={seed}",
                                                                f"mpc.latency_compensation={compensation}"])
            figures[compensation] = summarize(run_experiment(scenario), scenario)
        none, predict = figures["none"], figures["predict"]
        assert none["prediction_error_rms"] is None
        drifted += abs(none["x_final_m"]) > 0.25
        assert abs(predict["x_final_m"]) < 0.05, seed
        assert sum(f["start_s"] > 2.0 for f in predict["flights"]) >= 2, seed
        assert 1e-3 < predict["prediction_error_rms"] < 1.0, seed
    assert drifted >= 2


def _recorded_solves(mpc, monkeypatch):
    """(x_ref rows, explicit_knots) of each ddp.solve the MPC makes."""
    calls, solve = [], mpc.ddp.solve
    def recording(x0, U0, X_ref, *args, **kwargs):
        calls.append((X_ref.copy(), mpc.ddp.explicit_knots))
        return solve(x0, U0, X_ref, *args, **kwargs)
    monkeypatch.setattr(mpc.ddp, "solve", recording)
    return calls


@pytest.mark.parametrize("warm_start, solves", [("reference", 2), ("static_first", 3)])
def test_static_first_solves_the_standing_reference_before_the_scenarios(experiment, monkeypatch, warm_start, solves):
    e = experiment
    mpc = MPC(e.ddp, e.scenario.cost, dataclasses.replace(e.scenario.mpc, warm_start=warm_start),
              Reference(e.scenario.reference, 8))
    calls = _recorded_solves(mpc, monkeypatch)
    info = mpc.start(0.0, e.x0)
    assert len(calls) == solves and not info.failed
    standing = np.concatenate([e.x0[:4], np.zeros(4)])
    assert np.array_equal(calls[0][0], np.tile(standing, (mpc.N + 1, 1))) == (warm_start == "static_first")
    assert np.array_equal(calls[-1][0], np.tile(e.scenario.reference.target, (mpc.N + 1, 1)))


def test_explicit_knots_apply_to_the_updates_not_the_start_up(experiment, monkeypatch):
    e = experiment
    mpc = MPC(e.ddp, e.scenario.cost, dataclasses.replace(e.scenario.mpc, explicit_knots=5),
              Reference(e.scenario.reference, 8))
    calls = _recorded_solves(mpc, monkeypatch)
    mpc.start(0.0, e.x0)
    mpc.update(mpc.period, mpc.active.X[1])
    assert [k for _, k in calls] == [0, 0, 5]
    mpc.start(0.0, e.x0)  # a new start-up has no previous plan: hard knots off again
    assert calls[-1][1] == 0
    e.ddp.set_explicit_knots(0)


def test_more_explicit_knots_than_the_horizon_is_refused_before_the_run(experiment):
    e = experiment
    with pytest.raises(ValueError, match=r"mpc.explicit_knots: must be in \[0, 50\], got 51"):
        MPC(e.ddp, e.scenario.cost, dataclasses.replace(e.scenario.mpc, explicit_knots=51),
            Reference(e.scenario.reference, 8))


def test_a_heading_reference_drives_an_arc_at_its_speed_and_yaw_rate():
    """kind = "heading": the heading joints on a circle of radius v / w, their rates v cos yaw, v sin yaw, w."""
    names = ("x", "y", "z", "yaw", "a", "b")
    target = (0.5, -0.2, 0.3, 0.4, 0.1, 0.0) + (0.0,) * 6
    ref = Reference(ReferenceSettings(kind="heading", target=target, speed=0.3, yaw_rate=0.5), 12, names)
    for t in (0.0, 1.0, 2.7):
        x = ref.at(t)
        yaw = 0.4 + 0.5 * t
        centre = np.array([0.5, -0.2]) + 0.6 * np.array([-np.sin(0.4), np.cos(0.4)])
        assert np.hypot(*(x[:2] - centre)) == pytest.approx(0.6, abs=1e-12)   # radius v / w
        assert x[3] == pytest.approx(yaw) and x[2] == 0.3 and x[4] == 0.1
        np.testing.assert_allclose(x[6:10], [0.3 * np.cos(yaw), 0.3 * np.sin(yaw), 0.0, 0.5], atol=1e-12)
    out = np.zeros((4, 12))
    ref.horizon(1.0, 3, 0.1, out)
    np.testing.assert_allclose(out[2], ref.at(1.2), atol=1e-12)
    straight = Reference(ReferenceSettings(kind="heading", target=target, speed=0.3), 12, names)
    np.testing.assert_allclose(straight.at(2.0)[:2], [0.5 + 0.6 * np.cos(0.4), -0.2 + 0.6 * np.sin(0.4)])
    with pytest.raises(ValueError, match="heading_joints.*'yaw'"):
        Reference(ReferenceSettings(kind="heading", target=target, speed=0.3), 12, ("x", "y", "z", "q", "a", "b"))
