"""Headless replay of a logged run: summary, plots, video, and bit-for-bit verification.

Everything comes from the .rrd file alone (controller.log.read_run); nothing
here needs a screen.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ciddp.controller.log import LogError, RunLog, read_run, run_versions
from ciddp.controller.outputs import OutputError, check_distinct, claim, claim_directory, release, write_json
from ciddp.controller.trace import MPC_FIELDS, PLANT_FIELDS, Trace

PLOT_NAMES = ("configuration", "controls", "impulse", "gait", "attitude", "solve_time")
CONTACT_PLOTS = ("impulse", "gait")  # only for robots with contacts
ATTITUDE_ROLES = ("roll", "pitch", "yaw")  # the Robot fields naming the base's attitude joints


class ReplayError(Exception):
    """A replay request that cannot be carried out: one line for the user."""


def replay_main(path, json_path=None, plots_dir=None, video_path=None, verify=False) -> int:
    """`ciddp replay`: 0 on success, 1 if --verify found a difference, 2 on a user error."""
    from ciddp.controller.render import RenderError
    from ciddp.controller.scenario import ScenarioError
    from ciddp.controller.summary import format_summary
    claimed: list[Path] = []
    try:
        _check_video_name(video_path)
        run = read_run(path)
        if run.note:
            print(f"note: {run.note}", file=sys.stderr)
        scenario = _scenario(run, path)
        if verify:
            check_verifiable(scenario)  # before any work: a replay that cannot verify does nothing
        if video_path is not None and not run.robot_spec.mjcf_path.is_file():
            raise ReplayError(f"--video {video_path}: the robot's MJCF {run.robot_spec.mjcf_path} is not there "
                              f"to render it")
        # Every output claimed before any work: a replay never ends in "file exists".
        _claim_outputs(claimed, run, json_path, plots_dir, video_path)
        summary = _summary(run, scenario)
        print(format_summary(summary))
        if json_path is not None:
            write_json(Path(json_path), summary, "--json", claimed=True)
        if plots_dir is not None:
            for written in write_plots(run, Path(plots_dir), claimed=True):
                print(f"wrote {written}")
        if video_path is not None:
            from ciddp.controller.render import render_video
            frames = render_video(run.trace, run.robot_spec, video_path, claimed=True)
            print(f"wrote {video_path} ({frames} frames)")
        if verify:
            return verify_run(run, scenario)
        return 0
    except (LogError, ReplayError, RenderError, ScenarioError, OutputError) as err:
        print(f"ciddp: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an output the user named cannot be written (e.g. the disk is full)
        print(f"ciddp: error: {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 2
    finally:
        for out in claimed:
            release(out)  # what the replay never wrote is not left behind


VIDEO_SUFFIXES = (".gif", ".mp4")


def _check_video_name(video_path) -> None:
    # Before the log is read: a bad name is refused before any work.
    if video_path is not None and Path(video_path).suffix.lower() not in VIDEO_SUFFIXES:
        raise ReplayError(f"--video {video_path}: expected a {' or '.join(VIDEO_SUFFIXES)} file")


def _claim_outputs(claimed: list[Path], run: RunLog, json_path, plots_dir, video_path) -> None:
    """Claim every output (missing directories are made, existing files refused), appending each to `claimed`."""
    plot_files = [Path(plots_dir) / f"{name}.png" for name in plot_names(run)] if plots_dir is not None else []
    check_distinct([(what, p) for what, p in (("--json", json_path), ("--video", video_path),
                                              ("--plots", plots_dir)) if p is not None]
                   + [("--plots", p) for p in plot_files])
    for what, p in (("--json", json_path), ("--video", video_path)):
        if p is not None:
            claimed.append(claim(p, what))
    # The plots last: a refused --json or --video leaves no new plots directory behind.
    if plots_dir is not None:
        claim_directory(plots_dir, "--plots")
        for p in plot_files:
            claimed.append(claim(p, "--plots"))


def _scenario(run: RunLog, path):
    from ciddp.controller.scenario import scenario_from_dict
    return scenario_from_dict(run.scenario_dict, source=f"{path}: meta/scenario")


def _summary(run: RunLog, scenario) -> dict:
    from ciddp.controller.summary import summarize
    summary = summarize(run.trace, scenario, interrupted=run.interrupted)
    if run.summary is not None and _canonical(run.summary) != _canonical(summary):
        # The same trace and scenario should give the same numbers; say so if not.
        print("note: the summary recomputed from the log differs from the one the run logged",
              file=sys.stderr)
    return summary


def _canonical(summary: dict) -> str:
    return json.dumps(summary, sort_keys=True, default=str)


# ---------------------------------------------------------------------------
# Verify


# What --verify compares: every raw series of the log but the two wall-clock
# times, which no re-simulation reproduces.
NOT_VERIFIED = ("solve_ms", "wall_s")
VERIFIED_PLANT = PLANT_FIELDS
VERIFIED_MPC = tuple(f for f in MPC_FIELDS if f not in NOT_VERIFIED)


def verify_run(run: RunLog, scenario) -> int:
    """Re-simulate the logged scenario and seed; compare every raw series with the log bit for bit.

    Compared: the plant series (t, x, u, force, contact_height, x_ref) and the
    MPC series but NOT_VERIFIED (mpc_t, cost, iterations, alpha,
    regularization, failed, X_plan, U_plan, impulse_plan, x_predicted, t_predicted)."""
    from ciddp.controller.experiment import run_experiment
    from ciddp.controller.scenario import read_files
    check_verifiable(scenario)
    fresh = run_experiment(scenario)
    difference = first_difference(run.trace, fresh, run.header.get("state_names"),
                                  run.header.get("control_names"))
    if difference is not None:
        print(f"verify: FAILED: {difference}")
        changed = changed_versions(run.versions, run_versions(read_files(scenario), fresh.planner_build))
        if changed:
            print(f"note: the log was made with {changed}: other inputs, software or builds give other "
                  f"numbers (a build or a version may differ in the last bits only)")
        return 1
    note = " (the log was interrupted: its steps only)" if run.interrupted else ""
    print(f"verified: {run.trace.n_plant} plant steps and {run.trace.n_mpc} MPC updates identical{note}, "
          f"bit for bit in {', '.join(VERIFIED_PLANT + VERIFIED_MPC)} "
          f"(not compared: {', '.join(NOT_VERIFIED)}, wall-clock times)")
    return 0


def changed_versions(logged: dict, here: dict) -> str:
    """What the log's meta/versions names differently from here, e.g. "casadi 3.8.1 (here 3.8.2)";
    "" when nothing differs (an entry the log lacks is not compared)."""
    return "; ".join(f"{name} {logged[name]} (here {here.get(name)})" for name in logged
                     if logged[name] is not None and logged[name] != here.get(name))


def check_verifiable(scenario) -> None:
    """ReplayError when the logged scenario cannot be re-simulated here to the bit."""
    from ciddp.controller.plant import mjcf_path
    if scenario.mpc.latency == "measured":
        raise ReplayError('cannot verify: with mpc.latency = "measured" a run depends on the '
                          "wall clock (each plan takes effect after its measured solve time)")
    if scenario.plant.kind == "mujoco":
        mjcf = mjcf_path(scenario.robot_spec, scenario.plant)
        if not mjcf.is_file():
            raise ReplayError(f"cannot verify: the plant's MJCF {mjcf} is not there to re-simulate it")


def first_difference(logged: Trace, fresh: Trace, state_names=None, control_names=None) -> str | None:
    """The first difference in any bit between the logged rows and the re-simulation, described; None if none.

    Plant rows are compared before MPC rows at the same time; within a row,
    fields in trace order. The logged rows are a prefix of a full run when
    the log was interrupted."""
    candidates = []
    for fields, n_logged, n_fresh, times, what in (
            (VERIFIED_PLANT, logged.n_plant, fresh.n_plant, logged.t, "plant step"),
            (VERIFIED_MPC, logged.n_mpc, fresh.n_mpc, logged.mpc_t, "MPC update")):
        if n_fresh < n_logged:
            return f"the re-simulation has {n_fresh} {what}s, the log {n_logged}: {what} {n_fresh} is missing"
        for order, field in enumerate(fields):
            a, b = getattr(logged, field), getattr(fresh, field)[:n_logged]
            if a.shape != b.shape:
                return f"{field} has shape {b.shape[1:]} in the re-simulation, {a.shape[1:]} in the log"
            row, index = _first_differing_bit(a, b)
            if row is not None:
                candidates.append((float(times[row]), what == "MPC update", order, what, row, field, index))
    if not candidates:
        return None
    _, _, _, what, row, field, index = min(candidates)
    a, b = getattr(logged, field)[row], getattr(fresh, field)[row]
    label = field + "".join(f"[{k}]" for k in index)
    names = {"x": state_names, "x_ref": state_names, "u": control_names}.get(field)
    if names and len(index) == 1:
        label += f" ({names[index[0]]})"
    time_field = logged.t if what == "plant step" else logged.mpc_t
    return (f"{what} {row} (t = {float(time_field[row])!r} s): {label} logged {_scalar(a, index)!r}, "
            f"re-simulated {_scalar(b, index)!r}")


def _first_differing_bit(a: np.ndarray, b: np.ndarray) -> tuple[int | None, tuple[int, ...]]:
    """(row, index within the row) of the first element whose bits differ; (None, ()) if none."""
    # Bits, not values: -0.0 vs 0.0 differ, NaN equals the same NaN.
    if a.size == 0:
        return None, ()
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    differs = a.view(np.uint8).reshape(len(a), -1) != b.view(np.uint8).reshape(len(b), -1)
    rows = np.flatnonzero(differs.any(axis=1))
    if not len(rows):
        return None, ()
    row = int(rows[0])
    byte = int(np.flatnonzero(differs[row])[0])
    return row, tuple(int(k) for k in np.unravel_index(byte // a.itemsize, a.shape[1:])) if a.ndim > 1 else ()


def _scalar(row: np.ndarray, index: tuple[int, ...]):
    value = row[index] if index else row
    return value.item() if hasattr(value, "item") else value


# ---------------------------------------------------------------------------
# Plots


def plot_names(run: RunLog) -> tuple[str, ...]:
    # A robot without contacts has no impulse and no gait to show; a planar one no attitude
    # beyond the pitch its configuration plot has.
    names = PLOT_NAMES if run.trace.n_contacts else tuple(n for n in PLOT_NAMES if n not in CONTACT_PLOTS)
    return tuple(n for n in names if n != "attitude" or _attitude_joints(run.robot_spec))


def _attitude_joints(robot) -> list[tuple[str, str]]:
    """(role, joint name) of the base's roll, pitch and yaw joints a 3-D robot names."""
    if robot.dim != 3:
        return []
    return [(role, getattr(robot, role)) for role in ATTITUDE_ROLES if getattr(robot, role) is not None]


def write_plots(run: RunLog, directory: Path, *, claimed: bool = False) -> list[Path]:
    """One PNG per group (the paper's Fig. 2-5 in spirit); returns the files written.

    Each file is new, or (claimed=True) the empty file this command claimed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    makers = {"configuration": _plot_configuration, "controls": _plot_controls,
              "impulse": _plot_impulse, "gait": _plot_gait, "attitude": _plot_attitude,
              "solve_time": _plot_solve_time}
    found = _flights(run)
    written = []
    for name in plot_names(run):
        fig = makers[name](plt, run, found)
        out = directory / f"{name}.png"
        with open(out, "wb" if claimed else "xb") as f:
            fig.savefig(f, format="png", dpi=110)
        plt.close(fig)
        written.append(out)
    return written


def _flights(run: RunLog) -> list[dict]:
    """The flights the summary counts (summary.flights), shaded in the plots over time."""
    if run.trace.n_contacts == 0 or run.trace.n_plant == 0:
        return []
    from ciddp.controller.summary import flights
    return flights(run.trace, run.robot_spec)


def _shade_flight(ax, flights: list[dict]) -> None:
    """Grey bands over the flights the summary counts (so the plot and the hop count agree)."""
    for flight in flights:
        ax.axvspan(flight["start_s"], flight["start_s"] + flight["duration_s"], color="0.9", lw=0,
                   zorder=0)


def _titled(fig, bottom_axis, run: RunLog, what: str):
    """Every figure ends the same way: time on the bottom axis, the run's name and what is shown."""
    bottom_axis.set_xlabel("time (s)")
    fig.suptitle(f"{run.header.get('name')}: {what}")
    fig.tight_layout()
    return fig


def _plot_configuration(plt, run: RunLog, flights: list[dict]):
    trace, names = run.trace, run.header["state_names"]
    nq, K = len(names) // 2, trace.n_contacts
    fig, axes = plt.subplots(nq + (K > 0), 1, sharex=True, figsize=(8, 1.8 * (nq + 1)), squeeze=False)
    axes = axes[:, 0]
    for k in range(nq):
        ax = axes[k]
        _shade_flight(ax, flights)
        ax.plot(trace.t, trace.x[:, k], label=names[k])
        ax.plot(trace.t, trace.x_ref[:, k], "--", color="0.4", label="reference")
        ax.set_ylabel(names[k])
    if K:
        ax = axes[nq]
        _shade_flight(ax, flights)
        for k, name in enumerate(run.header["contact_names"]):
            ax.plot(trace.t, trace.contact_height[:, k], label=f"{name} height")
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_ylabel("contact z")
        ax.legend(loc="upper right", fontsize="small")
    axes[0].legend(loc="upper right", fontsize="small")
    return _titled(fig, axes[-1], run, "configuration (flight phases shaded)")


def _plot_gait(plt, run: RunLog, flights: list[dict]):
    """Stance per contact over time, as gait papers draw it, from the summary's events: a bar
    where the plant's normal force loads the contact (>= 1 N), a tick at each touchdown."""
    from ciddp.controller.gait import loaded, swings, true_runs
    from ciddp.controller.summary import normal_force
    trace, names = run.trace, run.header["contact_names"]
    normal = normal_force(trace)
    fig, ax = plt.subplots(figsize=(8, 1.4 + 0.4 * len(names)))
    _shade_flight(ax, flights)
    for k, name in enumerate(names):
        bars = [(trace.t[a], (b - a) * trace.plant_dt) for a, b in true_runs(loaded(normal[:, k]))]
        ax.broken_barh(bars, (k - 0.35, 0.7), color="0.2")
        touchdowns = [trace.t[b] for _, b in swings(normal[:, k], trace.plant_dt) if b < trace.n_plant]
        ax.plot(touchdowns, [k - 0.45] * len(touchdowns), "v", color="tab:red", ms=4,
                label="touchdown" if k == 0 else None)
    ax.set_yticks(range(len(names)), names)
    ax.set_ylim(-0.6, len(names) - 0.4)
    ax.invert_yaxis()
    return _titled(fig, ax, run, "gait (loaded >= 1 N per contact, touchdowns, flights shaded)")


def _plot_attitude(plt, run: RunLog, flights: list[dict]):
    """The trunk's roll, pitch and yaw joints over time against their reference, one panel each."""
    trace, robot = run.trace, run.robot_spec
    joints = _attitude_joints(robot)
    fig, axes = plt.subplots(len(joints), 1, sharex=True, figsize=(8, 1.4 + 1.6 * len(joints)), squeeze=False)
    for ax, (role, joint) in zip(axes[:, 0], joints):
        k = robot.joint_index(joint)
        _shade_flight(ax, flights)
        ax.plot(trace.t, np.degrees(trace.x[:, k]), lw=0.9, label=role)
        ax.plot(trace.t, np.degrees(trace.x_ref[:, k]), "--", color="0.4", lw=0.8, label="reference")
        ax.set_ylabel(f"{role} (deg)")
    axes[0, 0].legend(loc="upper right", fontsize="small")
    return _titled(fig, axes[-1, 0], run, "trunk attitude (flight phases shaded)")


def _plot_controls(plt, run: RunLog, flights: list[dict]):
    trace, names = run.trace, run.header["control_names"]
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(8, 2.2 * len(names)),
                             squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        _shade_flight(ax, flights)
        ax.plot(trace.t, trace.u[:, k], lw=0.8)
        ax.set_ylabel(names[k])
    return _titled(fig, axes[-1, 0], run, "applied controls")


def _plot_impulse(plt, run: RunLog, flights: list[dict]):
    trace, names = run.trace, run.header["contact_names"]
    planner_dt = float(run.scenario_dict["model"]["dt"])
    parts = ("normal", "tangential") if trace.dim == 2 else ("normal", "tangential x", "tangential y")
    fig, axes = plt.subplots(len(parts), 1, sharex=True, figsize=(8, 2.5 * len(parts)))
    for j, label in enumerate(parts):
        ax = axes[j]
        _shade_flight(ax, flights)
        # Both over one planner step, so that they compare: the plant's ground force
        # times the planner's step, and the planner's first predicted impulse at each update.
        for k, name in enumerate(names):
            line, = ax.plot(trace.t, trace.force[:, k, j] * planner_dt, lw=0.8,
                            label=f"{name}: plant (force x {planner_dt:g} s)")
            ax.plot(trace.mpc_t, trace.impulse_plan[:, 0, k, j], ".", ms=2, color=line.get_color(),
                    label=f"{name}: planned (first planner step)")
        ax.set_ylabel(f"{label} (N s)")
    axes[0].legend(loc="upper right", fontsize="small")
    return _titled(fig, axes[-1], run, "ground impulse")


def _plot_solve_time(plt, run: RunLog, flights: list[dict]):
    trace = run.trace
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 4.5))
    axes[0].plot(trace.mpc_t, trace.solve_ms, lw=0.8)
    axes[0].axhline(1000 * trace.mpc_dt, color="r", ls="--", lw=0.8, label="MPC period")
    failed = trace.failed
    axes[0].plot(trace.mpc_t[failed], trace.solve_ms[failed], "rx", label="failed update")
    axes[0].set_ylabel("solve (ms)")
    axes[0].legend(loc="upper right", fontsize="small")
    axes[1].step(trace.mpc_t, trace.iterations, where="post", lw=0.8)
    axes[1].set_ylabel("iterations")
    return _titled(fig, axes[1], run, "planner")
