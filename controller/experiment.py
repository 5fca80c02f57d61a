"""One closed-loop experiment: Scenario -> (Model, Cost, DDP) + Plant -> MPC loop -> Trace.

The loop, at the plant rate (1 kHz):

    x = plant.state()
    every MPC period: mpc.update(t, x)          (the first one: mpc.start)
    plant.step(mpc.control(t, x))

Sinks (the progress printer, the rerun logger) see the Trace grow: ``start``
once, ``update`` after every MPC update, ``close`` at the end, also after
Ctrl-C, which ends the run early with ``trace.interrupted = True``.

The Trace grows as the run goes (it starts with INITIAL_PLANT_ROWS rows and
doubles); a run whose whole trace could not fit in memory is refused before
it starts (:func:`check_fits`).
"""

from __future__ import annotations

import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ciddp.controller.mpc import MPC, UpdateInfo, predicts
from ciddp.controller.plant import Plant, PlantDiverged, make_plant
from ciddp.controller.reference import Reference
from ciddp.controller.scenario import Scenario, build_identity
from ciddp.controller.signals import ctrl_c_deferred
from ciddp.controller.trace import Trace
from ciddp.planner import compiled, cost
from ciddp.planner.ddp import DDP


INITIAL_PLANT_ROWS = 1 << 14   # 16 s at 1 kHz; the trace doubles when full
MEMORY_SHARE = 0.5             # a run's whole trace may take at most this share of the memory


class ExperimentError(ValueError):
    """A run that cannot be carried out as asked: one line for the user."""


@dataclass
class Experiment:
    scenario: Scenario
    ddp: DDP
    mpc: MPC
    plant: Plant
    x0: np.ndarray


def seeds(scenario: Scenario) -> tuple[np.random.Generator, int]:
    """Independent streams from the one scenario seed: start noise, plant."""
    start, plant = np.random.SeedSequence(scenario.seed).spawn(2)
    return np.random.default_rng(start), int(plant.generate_state(1)[0])


def initial_state(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    noise = np.asarray(scenario.start_noise, dtype=float)
    return np.asarray(scenario.initial_state, dtype=float) + noise * rng.uniform(-1.0, 1.0, noise.size)


# The planners built in this process, by what decides their compiled code (the robot, the
# model settings, the horizon, the solver settings, the ranged states, the build environment):
# a sweep's worker or a test session builds the same planner again and again, and building one
# (the symbolic model, the hot-path functions, their C source) takes 0.5-2 s, a fresh solver on
# its compiled functions a few milliseconds. The robot is kept with its entry, so its id stays its own.
PLANNERS_KEPT = 16   # about 6-9 MB each
_planners: OrderedDict = OrderedDict()


def pitch_rate_state(scenario: Scenario) -> int | None:
    """The index in x of the robot's pitch rate when the scenario's cost has the pitch-rate term on
    (planner.cost (S1)); None otherwise."""
    if not scenario.cost.rocking:
        return None
    robot = scenario.robot_spec
    if robot.pitch is None:
        raise ValueError(f"cost.pitch_rate_weight: robot {robot.name} has no pitch joint")
    return robot.nq + robot.joint_index(robot.pitch)


def height_shaping(scenario: Scenario) -> cost.HeightShaping:
    """The contacts (indices) of the height terms (planner.cost (H1), (H4), (H6)) and of the placement
    term (H7) the scenario's cost names; with placement, the robot's yaw (its heading frame, if it
    has one) and its horizontal axes."""
    c, robot = scenario.cost, scenario.robot_spec
    index = [k.name for k in robot.contacts].index
    placed = c.placement_contacts
    return cost.HeightShaping(
        pairs=tuple((index(a), index(b)) for a, b in c.height_pairs),
        clearance=tuple(index(n) for n in c.clearance_contacts),
        support=tuple(tuple(index(n) for n in group) for group in c.support_groups),
        placement=tuple(index(n) for n in placed),
        heading=robot.joint_index(robot.yaw) if placed and robot.yaw is not None else None,
        horizontal_axes=robot.dim - 1 if placed or c.slip_contacts else 2,
        slip=tuple(index(n) for n in c.slip_contacts))


def planner(scenario: Scenario) -> DDP:
    """A new solver for the scenario (DDP.fresh() of one built before in this process, if any)."""
    robot = scenario.robot_spec
    key = _planner_key(scenario)
    if key in _planners:
        _planners.move_to_end(key)
        return _planners[key][1].fresh(scenario.model, scenario.ddp)
    ddp = DDP(robot.model(scenario.model), scenario.mpc.horizon, scenario.ddp,
              ranged_states=cost.bounded_states(scenario.cost, robot.nx), pitch_rate_state=pitch_rate_state(scenario),
              height_shaping=height_shaping(scenario))
    _planners[key] = (robot, ddp)  # fresh() reads only what no run changes: model, settings, functions
    while len(_planners) > PLANNERS_KEPT:
        _planners.popitem(last=False)
    return ddp


def _planner_key(scenario: Scenario) -> tuple:
    return build_identity(scenario), compiled.build_environment()


# The predictors of latency compensation (the planner's model at the plant's step), kept as the
# planners are: building one is the symbolic model again, and a sweep's runs share it.
_predictors: OrderedDict = OrderedDict()


def predictor(scenario: Scenario, ddp: DDP):
    """The planner's model stepped at the plant's dt (a Model), for mpc.latency_compensation = "predict"."""
    key = (_planner_key(scenario), scenario.plant.dt)
    if key not in _predictors:
        _predictors[key] = ddp.model.with_settings(dt=scenario.plant.dt)
        while len(_predictors) > PLANNERS_KEPT:
            _predictors.popitem(last=False)
    _predictors.move_to_end(key)
    return _predictors[key]


def build(scenario: Scenario, clock=time.perf_counter, *, native_plant: bool = True) -> Experiment:
    """The experiment of a scenario; native_plant: a MuJoCo plant's step in C (False: in Python,
    the same numbers, slower)."""
    robot = scenario.robot_spec
    ddp = planner(scenario)
    model = ddp.model
    reference = Reference(scenario.reference, model.nx, scenario.robot_spec.joint_names)
    # The plant's actuation delay is known to the controller, as a real robot's would be measured.
    delay = scenario.plant.latency_steps
    mpc = MPC(ddp, scenario.cost, scenario.mpc, reference, clock=clock, plant_dt=scenario.plant.dt,
              actuation_delay=delay, predictor=predictor(scenario, ddp) if predicts(scenario.mpc, delay) else None)
    start_rng, plant_seed = seeds(scenario)
    plant = make_plant(robot, scenario.plant, seed=plant_seed, native=native_plant)
    return Experiment(scenario, ddp, mpc, plant, initial_state(scenario, start_rng))


def loop_counts(scenario: Scenario) -> tuple[int, int]:
    """(plant steps of the whole run, plant steps per MPC update)."""
    steps_per_update = int(round(1.0 / (scenario.mpc.rate_hz * scenario.plant.dt)))
    return int(round(scenario.duration / scenario.plant.dt)), steps_per_update


def memory_bytes() -> int:
    """This machine's memory, or the container's limit if lower (bytes)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit.isdigit():
            total = min(total, int(limit))
    except OSError:
        pass
    return total


def check_fits(scenario: Scenario, available: int | None = None) -> None:
    """ExperimentError if the whole run's Trace could not fit in memory (checked before any work).

    `available`: bytes of memory to allow MEMORY_SHARE of (default: this machine's)."""
    n_steps, steps_per_update = loop_counts(scenario)
    shape = Trace.for_run(scenario, capacity_plant=1, capacity_mpc=1)
    needed = shape.bytes_for(n_steps + 1, n_steps // steps_per_update + 2)
    available = memory_bytes() if available is None else available
    if needed > MEMORY_SHARE * available:
        raise ExperimentError(
            f"{scenario.source}: duration: {scenario.duration:g} s would need {needed / 1e9:.3g} GB of memory "
            f"for the run's trace, more than {MEMORY_SHARE:.0%} of the {available / 1e9:.3g} GB here; "
            f"run it in shorter pieces")


def run_experiment(scenario: Scenario, sinks=(), *, clock=time.perf_counter,
                   experiment: Experiment | None = None) -> Trace:
    """Run the closed loop for scenario.duration (simulated s) and return its Trace.

    `sinks`: objects with start(trace, scenario), update(trace, t) after every
    MPC update (t in simulated s) and close(trace) at the end; e.g. a
    controller.log.RunLogger (an .rrd log) and a controller.progress.ProgressPrinter.
    None are needed: without sinks nothing is written anywhere.
    `experiment`: a prebuilt :func:`build` (default: built here; building
    loads or compiles the planner's C code).

    Ctrl-C ends the run early: the Trace so far is returned with
    ``trace.interrupted = True`` (the sinks are closed either way).
    Raises ExperimentError if the run's trace could not fit in memory."""
    check_fits(scenario)
    exp = experiment or build(scenario, clock)
    plant, mpc = exp.plant, exp.mpc
    plant_dt = plant.dt
    n_steps, steps_per_update = loop_counts(scenario)
    trace = Trace.for_run(scenario, capacity_plant=min(n_steps + 1, INITIAL_PLANT_ROWS),
                          capacity_mpc=min(n_steps // steps_per_update + 2, INITIAL_PLANT_ROWS // steps_per_update + 2))
    trace.planner_build = exp.ddp.compile_info["build"]
    plant.reset(exp.x0)
    for sink in sinks:
        sink.start(trace, scenario)
    began = clock()
    try:
        for i in range(n_steps):
            t = i * plant_dt
            x = plant.state()
            if i % steps_per_update == 0:
                info = mpc.start(t, x) if i == 0 else mpc.update(t, x)
                _record_update(trace, t, info, clock() - began)
                for sink in sinks:
                    sink.update(trace, t)
            u = plant.step(mpc.control(t, x))
            contact = plant.contact()
            trace.append_plant(t, x, u, contact.force, contact.height, mpc.reference.at(t))
    except KeyboardInterrupt:
        trace.interrupted = True
    except PlantDiverged as e:  # the run ends here; what ran is its result (a push too hard, a gain too high)
        trace.diverged = str(e)
    finally:
        with ctrl_c_deferred():  # a Ctrl-C while the logs close would cut them short: the close finishes first
            for sink in sinks:
                sink.close(trace)
    return trace


def _record_update(trace: Trace, t: float, info: UpdateInfo, wall_s: float) -> None:
    p = info.plan
    trace.append_mpc(t, info.cost, info.iterations, info.alpha, info.regularization, info.solve_ms,
                     info.failed, wall_s, p.X, p.U, p.impulses,
                     np.nan if info.x_predicted is None else info.x_predicted, info.t_predicted)
