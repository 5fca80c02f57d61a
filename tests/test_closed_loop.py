"""The paper's four experiments, closed loop on the MuJoCo plant, with a perturbed, seeded start.

test_hop_in_place_height is the CI test of hop-in-place height.
"""

import math
import os
import signal
import time

import numpy as np
import pytest

from ciddp.controller.experiment import run_experiment
from ciddp.controller.scenario import load_scenario
from ciddp.controller.summary import summarize
from ciddp.controller.sweep import reproducible
from ciddp.planner import compiled

pytestmark = pytest.mark.slow


def run(name, *overrides, **kwargs):
    scenario = load_scenario(name, overrides=list(overrides), **kwargs)
    trace = run_experiment(scenario)
    return scenario, trace, summarize(trace, scenario)


@pytest.fixture(scope="module")
def hop_in_place():
    return run("hop_in_place")


@pytest.fixture(scope="module")
def hop_in_place_exact_gradient():
    return run("hop_in_place", "model.rho=0", "model.rho_sep=0")


def test_hop_in_place_height(hop_in_place):
    scenario, trace, s = hop_in_place
    assert scenario.plant.kind == "mujoco" and scenario.duration == 3.0
    assert any(scenario.start_noise), "a symmetric start would not test drift"
    apexes = [f["apex_m"] for f in s["flights"]]
    assert s["hops"] >= 5, s["flights"]
    assert min(apexes) >= 0.45, apexes
    assert max(f["start_s"] for f in s["flights"]) > 2.5, "it must keep hopping"
    assert abs(s["x_drift_m"]) < 0.02
    assert s["max_penetration_m"] < 0.01  # the plant is a robot, not a trampoline


def test_exact_gradient_stops_hopping(hop_in_place, hop_in_place_exact_gradient):
    """Kim et al.'s claim: with the hard gradient (rho = rho_sep = 0) the planner
    sees no benefit in leaving the ground once standing, so it hops once and then stands."""
    _, _, relaxed = hop_in_place
    _, trace, exact = hop_in_place_exact_gradient
    assert exact["hops"] < relaxed["hops"]
    assert exact["hops"] == 1 and exact["flights"][0]["start_s"] < 0.5
    late = trace.t > 1.0
    assert np.max(trace.contact_height[late, 0]) < 0.01, "after 1 s the foot stays on the ground"
    assert np.abs(trace.x[late, 4:]).max() < 1e-3, "and the robot stands still (every joint velocity)"


def test_sideways_hop_reaches_target():
    scenario, trace, s = run("sideways_hop")
    assert scenario.initial_state[0] == -0.5 and scenario.reference.target[0] == 0.0
    assert s["hops"] >= 1
    assert abs(trace.x[-1, 0] - 0.0) < 0.1


def test_hop_forward_tracks_velocity():
    scenario, trace, s = run("hop_forward")
    assert scenario.reference.kind == "velocity" and scenario.reference.velocity[0] == 0.5
    last = trace.t >= trace.t[-1] - 2.0
    t, x = trace.t[last], trace.x[last, 0]
    mean_velocity = (x[-1] - x[0]) / (t[-1] - t[0])
    assert abs(mean_velocity - 0.5) < 0.1, mean_velocity
    assert s["hops"] >= 1


def test_cartpole_swingup_with_actuator_noise():
    scenario, trace, s = run("cartpole_swingup")
    assert scenario.plant.actuator_noise == (5.0,)
    assert s["upright_at_s"] is not None and s["upright_at_s"] <= 3.0
    assert s["upright_held_s"] >= 1.0
    up = trace.t >= s["upright_at_s"]
    assert np.all(np.abs(trace.x[up][: 1000, 1] - math.pi) < 0.1)
    assert np.all(np.abs(trace.x[up][: 1000, 0]) < 0.1)


def test_same_seed_same_run_bit_for_bit(hop_in_place):
    scenario, trace, s = hop_in_place
    short = load_scenario("hop_in_place", duration=0.5)
    again = run_experiment(short)
    n = again.n_plant
    assert np.array_equal(again.x, trace.x[:n]) and np.array_equal(again.u, trace.u[:n])
    assert np.array_equal(again.X_plan, trace.X_plan[: again.n_mpc])
    # What the bits depend on is named with them (the log records it, --verify compares it).
    assert again.planner_build.startswith(compiled.compiler_version(compiled.find_compiler()))
    assert again.planner_build.endswith(" on " + compiled.cpu_model())
    other = run_experiment(load_scenario("hop_in_place", duration=0.5, seed=1))
    assert not np.array_equal(other.x, again.x)


class CtrlCWhileClosing:
    """A sink that gets Ctrl-C (presses) times in the middle of its close()."""

    def __init__(self, presses: int):
        self.presses, self.closed = presses, False

    def start(self, trace, scenario):
        pass

    def update(self, trace, t):
        pass

    def close(self, trace):
        for _ in range(self.presses):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)   # the signal is handled at the next bytecode
        self.closed = True


def test_a_ctrl_c_while_the_logs_close_lets_them_finish():
    """Pressed after the last step, Ctrl-C cut the log's close short: no summary, rows lost."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (a runner in the
    try:                                                                  # background inherits it ignored)
        ctrl_c_while_closing()
    finally:
        signal.signal(signal.SIGINT, previous)


def ctrl_c_while_closing():
    short = load_scenario("hop_in_place", duration=0.05)
    sink = CtrlCWhileClosing(1)
    trace = run_experiment(short, sinks=[sink])
    assert sink.closed and not trace.interrupted and trace.n_plant == 50
    with pytest.raises(KeyboardInterrupt):  # a second press is obeyed at once
        run_experiment(short, sinks=[CtrlCWhileClosing(2)])


def test_a_planner_built_again_in_a_process_is_reused_and_runs_the_same(monkeypatch, tmp_path):
    from ciddp.controller import experiment

    short = load_scenario("hop_in_place", duration=0.3)
    first, again = experiment.build(short), experiment.build(short)
    assert again.ddp is not first.ddp and again.ddp.compile_info["reused"]
    a, b = run_experiment(short, experiment=first), run_experiment(short, experiment=again)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.X_plan, b.X_plan)
    assert experiment.build(short).ddp.mu == short.ddp.reg_init  # after those runs, a new solver's state
    # what changes the compiled code builds anew: the horizon, another compile cache
    tiny = load_scenario("hop_in_place", duration=0.3, overrides=["mpc.horizon=6"])
    assert "reused" not in experiment.build(tiny).ddp.compile_info
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(tmp_path))
    built = experiment.build(tiny)
    assert "reused" not in built.ddp.compile_info and built.ddp.compile_info["seconds"] > 0
    assert experiment.build(tiny).ddp.compile_info["reused"]
    # only the last PLANNERS_KEPT are kept
    monkeypatch.setattr(experiment, "PLANNERS_KEPT", 1)
    experiment.build(load_scenario("hop_in_place", duration=0.3, overrides=["mpc.horizon=7"]))
    assert "reused" not in experiment.build(tiny).ddp.compile_info


def test_same_seed_same_summary():
    a = run("hop_in_place", duration=0.6)[2]
    b = run("hop_in_place", duration=0.6)[2]
    assert reproducible(a) == reproducible(b)


@pytest.mark.parametrize("perturbation", [
    "plant.mass_scale=1.2",                            # a 20 % heavier base than the planner's table
    "plant.friction=0.4",                              # half the friction
    "plant.latency_steps=2",                           # controls applied 2 ms late
    "plant.pushes=[{time=1.0, impulse=[0.5, 0.0]}]",   # a 0.5 N s shove sideways mid-run
    "plant.actuator_noise=[0.5, 5.0]",                 # +-0.5 N m, +-5 N on every step
])
def test_hop_in_place_survives_a_plant_that_is_not_its_model(perturbation):
    _, _, s = run("hop_in_place", perturbation)
    assert s["hops"] >= 5
    assert max(f["start_s"] for f in s["flights"]) > 2.5
    assert min(f["apex_m"] for f in s["flights"]) >= 0.4
    assert abs(s["x_drift_m"]) < 0.05


def test_hop_in_place_perturbed_scenario_keeps_hopping():
    """runs/hop_in_place_perturbed.toml: every perturbation at once (mass, friction, latency, noise, two pushes)."""
    scenario, trace, s = run("hop_in_place_perturbed")
    assert scenario.plant.mass_scale > 1 and scenario.plant.latency_steps > 0 and len(scenario.plant.pushes) == 2
    assert s["hops"] >= 5
    assert max(f["start_s"] for f in s["flights"]) > 2.5
    assert min(f["apex_m"] for f in s["flights"]) >= 0.4
    assert abs(s["x_drift_m"]) < 0.05
