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

import contextlib
import dataclasses
import os
import signal
import statistics
import tempfile
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.mpc import MPC, UpdateInfo
from controller.plant import Plant, PlantDiverged, make_plant
from controller.reference import Reference
from controller.scenario import Scenario, load_scenario
from controller.trace import Trace
from planner import compiled, cost
from planner.bench import Problem
from planner.ddp import DDP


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


def planner(scenario: Scenario) -> DDP:
    """A new solver for the scenario (DDP.fresh() of one built before in this process, if any)."""
    robot = scenario.robot_spec
    ranged = cost.bounded_states(scenario.cost, robot.nx)
    rocking = pitch_rate_state(scenario)
    key = (id(robot), scenario.model, scenario.mpc.horizon, scenario.ddp, ranged, rocking,
           compiled.build_environment())
    if key in _planners:
        _planners.move_to_end(key)
        return _planners[key][1].fresh()
    ddp = DDP(robot.model(scenario.model), scenario.mpc.horizon, scenario.ddp, ranged_states=ranged,
              pitch_rate_state=rocking)
    _planners[key] = (robot, ddp)  # fresh() reads only what no run changes: model, settings, functions
    while len(_planners) > PLANNERS_KEPT:
        _planners.popitem(last=False)
    return ddp


def build(scenario: Scenario, clock=time.perf_counter, *, native_plant: bool = True) -> Experiment:
    """The experiment of a scenario; native_plant: a MuJoCo plant's step in C (False: in Python,
    the same numbers, slower)."""
    robot = scenario.robot_spec
    ddp = planner(scenario)
    model = ddp.model
    reference = Reference(scenario.reference, model.nx)
    mpc = MPC(ddp, scenario.cost, scenario.mpc, reference, clock=clock)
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
    robot = scenario.robot_spec
    n_steps, steps_per_update = loop_counts(scenario)
    shape = Trace(robot.nx, robot.nu, scenario.mpc.horizon, scenario.plant.dt, 1.0 / scenario.mpc.rate_hz,
                  n_contacts=len(robot.contacts), capacity_plant=1, capacity_mpc=1)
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
    trace = Trace(plant.nx, plant.nu, exp.ddp.N, plant_dt, mpc.period, n_contacts=plant.n_contacts,
                  capacity_plant=min(n_steps + 1, INITIAL_PLANT_ROWS),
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
        with _ctrl_c_deferred():  # a Ctrl-C while the logs close would cut them short: the close finishes first
            for sink in sinks:
                sink.close(trace)
    return trace


@contextlib.contextmanager
def _ctrl_c_deferred():
    """A first Ctrl-C inside the block is held back (the run's work is done; its outputs close in a
    moment, bounded by the log's flush timeout); a second one interrupts at once."""
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # e.g. a sweep's worker: Ctrl-C is its parent's
        yield
        return
    pressed = []

    def hold_back(signum, frame):
        if pressed:
            raise KeyboardInterrupt
        pressed.append(signum)

    previous = signal.signal(signal.SIGINT, hold_back)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _record_update(trace: Trace, t: float, info: UpdateInfo, wall_s: float) -> None:
    p = info.plan
    trace.append_mpc(t, info.cost, info.iterations, info.alpha, info.regularization, info.solve_ms,
                     info.failed, wall_s, p.X, p.U, p.impulses)


def bench_closed_loop(quick: bool = False, scenario_name: str = "hop_in_place") -> dict:
    """A scenario closed loop on its plant, no logging: update times (against the MPC period) and
    the real-time factor, with the MuJoCo plant's step in C; and the same loop with the plant's
    Python step (the same numbers), the two alternating on fresh experiments.

    closed_loop_rtf, mpc_update_ms: medians over the C-step runs (the update times pooled);
    python_plant_step: the real-time factor with the Python step; c_plant_step_speedup: the
    median of each C-step run's real-time factor over the Python-step run just before it."""
    scenario = load_scenario(scenario_name, duration=1.0 if quick else 3.0)
    pairs = 1 if quick else 3

    def one_run(native: bool) -> tuple[float, Trace]:
        exp = build(scenario, native_plant=native)
        began = time.perf_counter()
        trace = run_experiment(scenario, experiment=exp)
        return scenario.duration / (time.perf_counter() - began), trace

    runs = {True: [], False: []}
    for _ in range(pairs):
        for native in (False, True):
            runs[native].append(one_run(native))
    c_rtf = [rtf for rtf, _ in runs[True]]
    python_rtf = [rtf for rtf, _ in runs[False]]
    updates = np.concatenate([trace.solve_ms[1:] for _, trace in runs[True]])  # [0]: the start-up solve
    trace = runs[True][0][1]
    return {
        "scenario": scenario.name,
        "plant": scenario.plant.kind,
        "duration_s": scenario.duration,
        "repetitions": pairs,
        "mpc_update_ms": {"median": float(np.median(updates)), "p95": float(np.percentile(updates, 95))},
        "mpc_period_ms": 1e3 / scenario.mpc.rate_hz,
        "startup_ms": float(trace.solve_ms[0]),
        "closed_loop_rtf": statistics.median(c_rtf),
        "failed_updates": int(trace.failed.sum()),
        "python_plant_step": {"closed_loop_rtf": statistics.median(python_rtf)},
        "c_plant_step_speedup": statistics.median(c / p for c, p in zip(c_rtf, python_rtf)),
    }


def bench_logging(quick: bool = False, repetitions: int | None = None) -> dict:
    """The cost of `ciddp run`'s logging: hop in place on the MuJoCo plant, in this process.

    rtf_logged: simulated / wall time of the whole `ciddp run` path around
    the loop: the progress printer (to a file: a plain line every 2 s) and
    the rerun log (start with its metadata and blueprint, the flushes, close,
    the summary, the footer); rtf_unlogged: the bare loop, no sinks. As in
    `ciddp run`, the logger is made before the experiment is built (which is
    timed in neither). The two alternate, each on a fresh experiment:
    rtf_logged and rtf_unlogged are medians over the repetitions, ratio the
    median of rtf_logged / rtf_unlogged over each logged run and the bare run
    before it, cpu_ratio the same in process CPU time (all threads).
    One logged run comes first and is not counted: the first log of a process
    imports what rerun needs (pyarrow may pull in pandas, when installed).
    """
    from controller.log import RunLogger
    from controller.progress import ProgressPrinter
    from controller.summary import summarize

    scenario = load_scenario("hop_in_place", duration=1.0 if quick else 3.0)
    repetitions = repetitions or (3 if quick else 7)

    def one_run(directory: Path | None) -> tuple[float, float]:
        logger = RunLogger(directory / f"run-{time.perf_counter_ns()}.rrd") if directory else None
        exp = build(scenario)
        if logger is None:
            wall, cpu = time.perf_counter(), time.process_time()
            run_experiment(scenario, experiment=exp)
            return scenario.duration / (time.perf_counter() - wall), scenario.duration / (time.process_time() - cpu)
        with open(os.devnull, "w") as progress_stream:
            wall, cpu = time.perf_counter(), time.process_time()
            trace = run_experiment(scenario, sinks=[ProgressPrinter(progress_stream), logger], experiment=exp)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            summary = summarize(trace, scenario)   # the same work with or without a log: not timed
            more_wall, more_cpu = time.perf_counter(), time.process_time()
            logger.write_summary(summary)
            logger.finish()
            wall += time.perf_counter() - more_wall
            cpu += time.process_time() - more_cpu
        return scenario.duration / wall, scenario.duration / cpu

    logged, unlogged = [], []
    with tempfile.TemporaryDirectory() as d:
        one_run(Path(d))
        for _ in range(repetitions):
            unlogged.append(one_run(None))
            logged.append(one_run(Path(d)))
    # Each logged run against the bare run just before it: neighbours in time see the same
    # load from the rest of a shared machine, so the median of these ratios is the steady figure.
    paired = [a[0] / b[0] for a, b in zip(logged, unlogged)]
    paired_cpu = [a[1] / b[1] for a, b in zip(logged, unlogged)]
    return {"scenario": scenario.name, "duration_s": scenario.duration, "repetitions": repetitions,
            "rtf_logged": statistics.median(wall for wall, _ in logged),
            "rtf_unlogged": statistics.median(wall for wall, _ in unlogged),
            "ratio": statistics.median(paired), "cpu_ratio": statistics.median(paired_cpu)}


def startup_problem(name: str, **ddp_changes) -> Problem:
    """The start-up planning problem of a scenario (its model, horizon, cost and DDP settings): from its
    initial state, the robot's nominal control held, the reference at t = 0. What ``ciddp bench`` times."""
    scenario: Scenario = load_scenario(name)
    model, N = scenario.robot_spec.model(scenario.model), scenario.mpc.horizon  # as build() makes them
    X_ref = Reference(scenario.reference, model.nx).horizon(0.0, N, model.dt, np.zeros((N + 1, model.nx)),
                                                            static=True)
    return Problem(model, N, scenario.cost, np.asarray(scenario.initial_state, float),
                   np.tile(model.nominal_control(), (N, 1)), X_ref,
                   dataclasses.replace(scenario.ddp, **ddp_changes))
