"""Rerun logging of runs, and reading the logs back: the only module that touches rerun.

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
(:class:`LiveViewer`: connect to a running viewer, spawn one, or serve one);
the file is written the same either way.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import math
import os
import platform
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from ciddp.controller.trace import MPC_FIELDS, NEWER_MPC_FIELDS, PLANT_FIELDS, Trace

APPLICATION_ID = "ciddp"
FORMAT = "ciddp-log"
FORMAT_VERSION = 2
FLUSH_EVERY_S = 1.0     # simulated seconds between sends (a few dozen send_columns each) and file flushes
WEB_VIEWER_PORT = 9090      # where --serve's web viewer listens (rerun's default), on every interface
LIVE_FLUSH_TIMEOUT_S = 5.0  # wall s a flush waits for a live viewer before the run goes on without it
# Wall s a flush waits for the file. Finite on purpose: with an unbounded wait, a file writer that
# failed (a full disk, a file-size limit) leaves rerun's flush waiting for ever; with a bound it
# raises once it has passed. Far above a flush's time on a working disk (a simulated second is ~1 MB).
FILE_FLUSH_TIMEOUT_S = 15.0
SCENE_EVERY_S = 0.01    # simulated seconds between 3D scene frames
PLAN_EVERY_S = 0.1      # simulated seconds between drawn plans (raw/mpc keeps every plan)
FORCE_ARROW_M_PER_N = 0.005  # contact-force arrow length in the 3D scene

SOLVER_SERIES = ("iterations", "alpha", "regularization", "failed_total", "wall_s")  # planner/solver
_TEXT = "TextDocument:text"
_ROW = "row"


class LogError(Exception):
    """A log that cannot be written or read: the message is one line for the user."""


class LogWriteError(Exception):
    """rerun's file writer has failed (it said why)."""


@dataclass
class RunLog:
    """A run read back from its .rrd file."""

    trace: Trace
    scenario_dict: dict
    versions: dict
    summary: dict | None
    header: dict
    complete: bool            # close() ran: the log holds the whole run
    interrupted: bool         # the run was stopped early (or never closed)
    note: str | None = None   # what reading had to do (e.g. a truncated file salvaged), for the user

    @property
    def robot(self) -> str:
        """The robot as the scenario names it: a registered name or a robot file's path."""
        return self.header["robot"]

    @property
    def robot_spec(self):
        """The Robot the log was made with (loaded from the registry or its file)."""
        from ciddp.planner import robots
        try:
            return robots.load(self.robot)
        except robots.RobotError as e:
            raise LogError(f"the log's robot: {e}") from None


# ---------------------------------------------------------------------------
# Live viewing


@dataclass(frozen=True)
class LiveViewer:
    """Where a run streams while it is written, with rerun's flag names.

    mode "connect": to a viewer already listening at `url`; "spawn": start the
    native viewer listening at `url`'s port, then stream to it; "serve": host a
    gRPC server at `url` (bound to its host) and a web viewer connected to it.
    `url` is a rerun gRPC URL, rerun+http://HOST:PORT/proxy.
    """

    mode: str
    url: str

    MODES = ("connect", "spawn", "serve")

    def __post_init__(self):
        if self.mode not in self.MODES:
            raise ValueError(f"LiveViewer mode {self.mode!r}: expected one of {self.MODES}")
        self.address()  # a bad URL fails here, before any work

    def address(self) -> tuple[str, int]:
        """(host, port) of the URL; LogError if it is not rerun+http(s)://HOST:PORT/proxy or rerun://..."""
        parts = urlsplit(self.url)
        if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or parts.path != "/proxy" \
                or not parts.hostname:
            raise LogError(f"--url {self.url}: expected rerun+http://HOST:PORT/proxy")
        try:
            port = parts.port or 9876
        except ValueError:
            raise LogError(f"--url {self.url}: the port is not a number in [0, 65535]") from None
        return parts.hostname, port

    def check_ready(self) -> None:
        """LogError (one line, before any work) when this way of watching cannot work here."""
        host, port = self.address()
        if self.mode == "connect":
            try:
                socket.create_connection((host, port), timeout=2.0).close()
            except OSError as e:
                raise LogError(f"--connect: no viewer listening at {self.url} ({e.strerror or e}); "
                               f"start one with `rerun`, or use --spawn") from None
        elif self.mode == "spawn" and sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # The native viewer would fail to open a window (after seconds of its own errors).
            raise LogError("--spawn: no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY unset); "
                           "use --serve and a browser, or --connect to a viewer elsewhere")
        elif self.mode == "serve":  # rerun only logs a failed listen, and the run would serve nothing
            try:
                with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
                    probe.bind((host, port))
            except OSError as e:
                raise LogError(f"--serve: cannot listen at {self.url} ({e.strerror or e}); "
                               f"choose another address or port with --url") from None
            try:  # the web viewer rerun serves beside the data, on every interface
                with socket.socket(socket.AF_INET) as probe:
                    probe.bind(("0.0.0.0", WEB_VIEWER_PORT))
            except OSError as e:
                raise LogError(f"--serve: the web viewer's port {WEB_VIEWER_PORT} is in use ({e.strerror or e}): "
                               f"another run is serving; wait for it, or watch this one with --connect") from None

    def sink(self, rec: rr.RecordingStream):
        """The rerun sink streaming to this viewer (spawning the viewer first if asked)."""
        host, port = self.address()
        if self.mode == "serve":
            return _relay_server_sink(bind_ip=host, port=port)
        if self.mode == "spawn":
            # Starts `rerun` (the viewer), or reuses the one already listening on the port.
            rr.spawn(port=port, connect=False, recording=rec)
        return rr.GrpcSink(self.url)

    def after_start(self) -> None:
        """What follows the first data: for "serve", the web viewer, connected to our server."""
        if self.mode == "serve":
            try:
                rr.serve_web_viewer(web_port=WEB_VIEWER_PORT, open_browser=True, connect_to=self.url)
            except RuntimeError as e:  # taken since check_ready
                raise LogError(f"--serve: cannot serve the web viewer on port {WEB_VIEWER_PORT} "
                               f"({str(e).splitlines()[0]})") from None


# ---------------------------------------------------------------------------
# Writing


class RunLogger:
    """A sink of the MPC loop that streams the run to an .rrd file (and a live viewer, if given).

    `update` sends every trace row appended since the last send once at least
    FLUSH_EVERY_S of simulated time has passed, and flushes the file (see
    `flush`), so an interrupted run keeps its whole log (close() runs) and a
    run killed outright a readable log up to its last flush but one.
    `write_summary` may be called before or after `close`. The file's footer
    (a chunk index rerun readers use for random access) is written when the
    logger is garbage-collected or the process exits; the file reads fine
    without it.

    `claimed=True`: `path` is an empty file this process created exclusively
    (the CLI claims its outputs before the run); otherwise the logger creates
    it and refuses one that exists.
    """

    def __init__(self, path: str | os.PathLike, *, claimed: bool = False, live: LiveViewer | None = None):
        self.path = Path(path)
        self.claimed = claimed
        self.live = live
        self._rec: _Recordings | None = None
        self._drawing: Drawing | None = None
        self._sent_plant = 0
        self._sent_mpc = 0
        self._last_flush_t = 0.0      # the first send after FLUSH_EVERY_S (start() wrote the header)
        self._scene_slots = _Slots(SCENE_EVERY_S)
        self._plan_slots = _Slots(PLAN_EVERY_S)
        self._failed_total = 0
        self._git = GitDescribe()

    # -- the sink interface ------------------------------------------------

    def start(self, trace: Trace, scenario) -> None:
        """Open the recording and log the static metadata, ground and blueprint.

        `scenario` is a Scenario or its fully resolved dict."""
        if self._rec is not None:
            raise RuntimeError("RunLogger.start called twice")
        scenario_dict = _scenario_dict(scenario)
        from ciddp.planner import robots
        self._drawing = Drawing(robots.load(scenario_dict["robot"]))
        self._rec = _open_recording(self.path, self.claimed, self.live)
        header = _header(trace, scenario_dict, self._drawing)
        self._log_json("meta/ciddp", header)
        self._log_json("meta/scenario", scenario_dict)
        self._log_json("meta/versions", run_versions(scenario, trace.planner_build, self._git))
        self._drawing.log_static(self._rec)
        self._rec.send_blueprint(self._drawing.blueprint(), make_active=True, make_default=True)
        # The header on disk at once: even a run that dies at its first step is
        # recognisable as a ciddp log.
        self._flush_sinks()
        if self.live is not None:
            self.live.after_start()

    def update(self, trace: Trace, t: float) -> None:
        if t - self._last_flush_t >= FLUSH_EVERY_S:
            self.flush(trace, wait=False)
            self._last_flush_t = t

    def close(self, trace: Trace) -> None:
        """Send the remaining rows and mark the log complete."""
        if self._rec is None:
            return
        self.flush(trace)
        self._log_json("meta/status", {"n_plant": int(trace.n_plant), "n_mpc": int(trace.n_mpc),
                                       "interrupted": trace.interrupted, "diverged": trace.diverged})
        self._flush_sinks()

    def write_summary(self, summary: dict) -> None:
        self._require_started()
        self._log_json("meta/summary", summary)
        self._flush_sinks()

    def finish(self) -> None:
        """Close the file (writing its footer, the chunk index) and any live stream.

        Optional: rerun does it when the process exits; a file without its
        footer reads the same."""
        if self._rec is not None:
            self._rec.disconnect()

    # -- sending -------------------------------------------------------------

    def flush(self, trace: Trace, wait: bool = True) -> None:
        """Send every row appended since the last send and flush the file to disk.

        wait=False (the updates during a run): first wait until the previous
        send is on disk, then start writing this one without waiting for it, so
        that rerun encodes and writes while the loop runs on. A run killed
        outright thus keeps every row up to its last flush but one."""
        self._require_started()
        if not wait:
            self._flush_sinks()
        p0, p1 = self._sent_plant, trace.n_plant
        m0, m1 = self._sent_mpc, trace.n_mpc
        if p1 > p0:
            self._send_plant(trace, p0, p1)
        if m1 > m0:
            self._send_mpc(trace, m0, m1)
        self._flush_sinks(wait)

    def _flush_sinks(self, wait: bool = True) -> None:
        try:
            given_up = self._rec.flush(wait)
        except LogWriteError as err:
            # Nothing more can reach the file: close() and finish() have nothing to do.
            _ABANDONED.extend(self._rec.streams())
            self._rec = None
            raise LogError(f"{self.path}: cannot write the log ({err}; is the disk full?); "
                           f"it is readable up to its last complete chunk") from None
        if given_up is not None:
            warnings.warn(f"the live viewer at {self.live.url} does not answer ({given_up}); "
                          f"the log file is still written")

    def _send_plant(self, trace: Trace, i0: int, i1: int) -> None:
        rec, drawing = self._rec, self._drawing
        t = trace.t[i0:i1]
        times = [rr.TimeColumn("sim_time", duration=t)]
        raw = [_list_column(_raw_descriptor(_ROW), np.arange(i0, i1, dtype=np.int64))]
        raw += [_list_column(_raw_descriptor(f), getattr(trace, f)[i0:i1]) for f in PLANT_FIELDS]
        rec.send_columns("raw/plant", indexes=times, columns=raw)
        # Counted as sent as soon as the raw rows are: a Ctrl-C in the viewer series
        # below must not make close() send them twice.
        self._sent_plant = i1

        x, x_ref, force = trace.x[i0:i1], trace.x_ref[i0:i1], trace.force[i0:i1]
        nq = drawing.nq
        series = {"plant/q": x[:, :nq], "plant/qd": x[:, nq:], "plant/ref/q": x_ref[:, :nq],
                  "plant/ref/qd": x_ref[:, nq:], "plant/u": trace.u[i0:i1]}
        if drawing.contact_names:
            series["plant/force"] = force.reshape(len(t), -1)          # per contact: normal, tangential
            series["plant/contact_height"] = trace.contact_height[i0:i1]
        for entity, values in series.items():
            _send_scalars(rec, entity, times, values)

        rows = self._scene_slots.first_rows(t)
        if len(rows):
            drawing.log_scene(rec, t[rows], x[rows], force[rows], x_ref[rows])

    def _send_mpc(self, trace: Trace, j0: int, j1: int) -> None:
        rec = self._rec
        mpc_t = trace.mpc_t[j0:j1]
        times = [rr.TimeColumn("sim_time", duration=mpc_t),
                 rr.TimeColumn("mpc_step", sequence=np.arange(j0, j1, dtype=np.int64))]
        raw = [_list_column(_raw_descriptor(f), getattr(trace, f)[j0:j1]) for f in MPC_FIELDS]
        rec.send_columns("raw/mpc", indexes=times, columns=raw)
        self._sent_mpc = j1

        _send_scalars(rec, "planner/cost", times, trace.cost[j0:j1])
        _send_scalars(rec, "planner/solve_ms", times, trace.solve_ms[j0:j1])
        failed_total = self._failed_total + np.cumsum(trace.failed[j0:j1])
        self._failed_total = int(failed_total[-1])
        solver = np.column_stack([trace.iterations[j0:j1], trace.alpha[j0:j1], trace.regularization[j0:j1],
                                  failed_total, trace.wall_s[j0:j1]])
        _send_scalars(rec, "planner/solver", times, solver)
        if self._drawing.contact_names:
            _send_scalars(rec, "planner/impulse", times, trace.impulse_plan[j0:j1, 0].reshape(j1 - j0, -1))

        rows = self._plan_slots.first_rows(mpc_t)
        if len(rows):
            self._drawing.log_plan(rec, mpc_t[rows], j0 + rows, trace.X_plan[j0:j1][rows])

    def _log_json(self, entity: str, value: dict) -> None:
        self._rec.log(entity, rr.TextDocument(_to_json(value)), static=True)

    def _require_started(self) -> None:
        if self._rec is None:
            raise RuntimeError("RunLogger used before start()")


class _Slots:
    """Rows that start a new `every_s`-long slot of time: a reduced rate across flushes."""

    def __init__(self, every_s: float):
        self.every_s = every_s
        self._last = -1

    def first_rows(self, t: np.ndarray) -> np.ndarray:
        """Indices into t[T] (s, increasing) of the first row in each slot not seen before."""
        slots = np.floor(t / self.every_s + 1e-9).astype(np.int64)
        new_slots, first = np.unique(slots, return_index=True)
        keep = new_slots > self._last
        if keep.any():
            self._last = int(new_slots[keep][-1])
        return first[keep]


# Streams given up on, kept referenced: rerun closes a stream by flushing it, and waits without
# end for a gRPC viewer that does not read, or for a file writer that failed (a full disk).
_ABANDONED: list[rr.RecordingStream] = []


def abandoned_streams() -> bool:
    """True when a live viewer stopped reading, or a log file could not be written, in this
    process: closing its stream (at exit too) would wait for it forever, so the caller should
    end the process with os._exit once its own output is flushed (every other log is closed)."""
    return bool(_ABANDONED)


class _Recordings:
    """The run's file recording and, when it is watched, a second recording of the same calls
    for the viewer. Two streams, not two sinks of one: a viewer that stops reading holds its
    stream's pipeline, and must not hold the file's."""

    def __init__(self, file: rr.RecordingStream, live: rr.RecordingStream | None):
        self.file, self.live = file, live

    def streams(self) -> tuple[rr.RecordingStream, ...]:
        return (self.file,) if self.live is None else (self.file, self.live)

    def log(self, *args, **kwargs) -> None:
        for rec in self.streams():
            rec.log(*args, **kwargs)

    def send_columns(self, *args, **kwargs) -> None:
        for rec in self.streams():
            rec.send_columns(*args, **kwargs)

    def send_blueprint(self, *args, **kwargs) -> None:
        for rec in self.streams():
            rec.send_blueprint(*args, **kwargs)

    def flush(self, wait: bool = True) -> str | None:
        """Flush both (wait: until on disk / received); a viewer that does not take its data
        within LIVE_FLUSH_TIMEOUT_S is given up. Returns why, when it is."""
        try:
            self.file.flush(timeout_sec=FILE_FLUSH_TIMEOUT_S if wait else 0.0)
        except RuntimeError as err:
            raise LogWriteError(str(err).splitlines()[0]) from None
        if self.live is None:
            return None
        try:
            self.live.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S if wait else 0.0)
        except RuntimeError as err:  # only the viewer's network sink fails this way
            _ABANDONED.append(self.live)
            self.live = None
            return str(err).splitlines()[0]
        return None

    def disconnect(self) -> None:
        for rec in self.streams():
            rec.disconnect()


def _relay_server_sink(**address) -> rr.RelayServerSink:
    """rerun's in-process gRPC server: RelayServerSink from rerun-sdk 0.47 on (GrpcServerSink, its old
    name, is deprecated there), GrpcServerSink before it."""
    sink = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink
    return sink(**address)


def _open_recording(path: Path, claimed: bool, live: LiveViewer | None) -> _Recordings:
    if claimed:
        if not path.is_file() or path.stat().st_size:
            raise RuntimeError(f"{path}: not an empty file claimed for this run")
    else:
        from ciddp.controller.outputs import OutputError, claim
        try:
            claim(path, "log")
        except OutputError as e:
            raise LogError(str(e)) from None
    recording_id = uuid.uuid4()
    file = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    file.set_sinks(rr.FileSink(path))
    if live is None:
        return _Recordings(file, None)
    watched = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    watched.set_sinks(live.sink(watched))
    return _Recordings(file, watched)


def _scenario_dict(scenario) -> dict:
    if isinstance(scenario, dict):
        return scenario
    from ciddp.controller.scenario import scenario_to_dict
    return scenario_to_dict(scenario)


def _header(trace: Trace, scenario_dict: dict, drawing: Drawing) -> dict:
    return {"format": FORMAT, "format_version": FORMAT_VERSION,
            "robot": scenario_dict["robot"], "name": scenario_dict.get("name"),
            "seed": scenario_dict.get("seed"),
            "nx": trace.nx, "nu": trace.nu, "horizon": trace.horizon,
            "n_contacts": trace.n_contacts, "plant_dt": trace.plant_dt, "mpc_dt": trace.mpc_dt,
            "state_names": list(drawing.state_names),
            "control_names": list(drawing.control_names),
            "contact_names": list(drawing.contact_names)}


def software_versions(git: GitDescribe | None = None) -> dict:
    """The versions of ciddp and what it runs on, and the source tree's commit (git).

    `git`: a GitDescribe started earlier (it takes some milliseconds); default: run one now."""
    versions = dict(_package_versions())
    versions["python"] = platform.python_version()
    versions["git"] = (git or GitDescribe()).result()
    return versions


def run_versions(scenario, planner_build: str | None, git: GitDescribe | None = None) -> dict:
    """meta/versions of a run of the scenario: software_versions(git), what the run reads besides
    the scenario ("robot_file", "mjcf": "<path> sha256:...", controller.scenario.read_files; none for
    a scenario given as a dict) and the planner's build."""
    from ciddp.controller.scenario import read_files
    inputs = {} if isinstance(scenario, dict) else {
        role: f"{path} {digest}" for role, (path, digest) in read_files(scenario).items()}
    return {**software_versions(git), **inputs, "planner_build": planner_build}


@functools.cache
def _package_versions() -> tuple[tuple[str, str | None], ...]:
    found = []
    for package in ("ciddp", "mujoco", "casadi", "rerun-sdk", "numpy"):
        try:
            found.append((package, importlib.metadata.version(package)))
        except importlib.metadata.PackageNotFoundError:
            found.append((package, None))
    return tuple(found)


SOURCE_TREE = Path(__file__).resolve().parent.parent  # the folder holding the controller package


class GitDescribe:
    """`git describe --dirty` of ciddp's source tree (the commit, + "-dirty"), run in the background.

    Started when a RunLogger is made, so that it runs while the experiment
    is built; result() waits for it. None when `tree` (default: the folder
    holding this package) is not the top of a git checkout: an installed
    ciddp inside a user's own git project must not record that project's
    commit as ciddp's."""

    def __init__(self, tree: Path = SOURCE_TREE):
        self._process = None
        self._result: str | None = None
        if not (tree / ".git").exists():  # a folder in a checkout, or a file in a git worktree
            return
        try:
            self._process = subprocess.Popen(
                ["git", "describe", "--always", "--dirty", "--abbrev=40"],
                cwd=tree, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        except OSError:
            pass

    def result(self) -> str | None:
        if self._process is not None:
            try:
                out, _ = self._process.communicate(timeout=5)
                self._result = (out.strip() or None) if self._process.returncode == 0 else None
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.communicate()
            self._process = None
        return self._result


def _to_json(value) -> str:
    # Python's float repr round-trips exactly; NaN / Infinity are kept (json's extension):
    # this is the log's own record, read back by json.loads. Files for users are strict
    # JSON (controller.outputs.strict_json).
    return json.dumps(value, indent=2, default=_json_default)


def _json_default(obj):
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot log {type(obj).__name__} as JSON")


# -- columns built as arrow arrays directly (rerun's archetype helpers convert row by row)


class _Column:
    """The smallest rerun ComponentColumn: an arrow list array (one list per row) under a descriptor."""

    def __init__(self, descriptor: rr.ComponentDescriptor, array: pa.Array):
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self) -> rr.ComponentDescriptor:
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        return self._array


def _rows(values: pa.Array, n_rows: int) -> pa.ListArray:
    """`values` cut into n_rows lists of equal length."""
    width = len(values) // n_rows if n_rows else 0
    return pa.ListArray.from_arrays(pa.array(np.arange(n_rows + 1, dtype=np.int32) * width), values)


def _list_column(descriptor: rr.ComponentDescriptor, values: np.ndarray) -> _Column:
    """One row per leading index of values[n, ...]; each row the flattened rest, dtype unchanged."""
    return _Column(descriptor, _rows(pa.array(np.ascontiguousarray(values).reshape(-1)), len(values)))


def _raw_descriptor(field: str) -> rr.ComponentDescriptor:
    return rr.ComponentDescriptor(f"raw:{field}")


def _archetype_field(archetype: str, field: str, component: str) -> rr.ComponentDescriptor:
    """The descriptor rerun's own archetype would give `field` ("Points3D", "positions", "Position3D")."""
    return rr.ComponentDescriptor(f"{archetype}:{field}", archetype=f"rerun.archetypes.{archetype}",
                                  component_type=f"rerun.components.{component}")


_SCALARS = _archetype_field("Scalars", "scalars", "Scalar")
_POSITIONS = _archetype_field("Points3D", "positions", "Position3D")
_BOX_CENTERS = _archetype_field("Boxes3D", "centers", "Translation3D")
_ARROW_ORIGINS = _archetype_field("Arrows3D", "origins", "Position3D")
_ARROW_VECTORS = _archetype_field("Arrows3D", "vectors", "Vector3D")
_STRIPS = _archetype_field("LineStrips3D", "strips", "LineStrip3D")
_VEC3 = pa.list_(pa.field("item", pa.float32(), nullable=False), 3)


def _send_scalars(rec: "_Recordings", entity: str, times, values: np.ndarray) -> None:
    """values[T] or values[T, S]: S series of one entity, one send."""
    values = np.asarray(values, dtype=np.float64)
    rec.send_columns(entity, indexes=times, columns=[_list_column(_SCALARS, values)])


def _vec3(points: np.ndarray) -> pa.Array:
    """points[..., 3] -> arrow fixed-size lists of 3 float32 (rerun's Vec3D), flattened over the leading axes."""
    flat = np.ascontiguousarray(points, dtype=np.float32).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat), type=_VEC3)


def _send_vec3(rec: "_Recordings", entity: str, times, **columns: tuple[rr.ComponentDescriptor, np.ndarray]):
    """Each column points[T, n, 3]: n points per row."""
    rec.send_columns(entity, indexes=times,
                     columns=[_Column(d, _rows(_vec3(p), len(p))) for d, p in columns.values()])


def _send_strips(rec: "_Recordings", entity: str, times, points: np.ndarray, lengths) -> None:
    """points[T, S, 3]: per row, strips of `lengths` consecutive points (sum(lengths) = S)."""
    T, S = points.shape[:2]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    strip_offsets = (np.arange(T)[:, None] * S + starts[None, :]).reshape(-1)
    strip_offsets = np.append(strip_offsets, T * S).astype(np.int32)
    strips = pa.ListArray.from_arrays(pa.array(strip_offsets), _vec3(points))
    rec.send_columns(entity, indexes=times, columns=[_Column(_STRIPS, _rows(strips, T))])


# ---------------------------------------------------------------------------
# What the robot looks like: series names, 3D scene, planned paths, blueprint


def _xz(points: np.ndarray) -> np.ndarray:
    """Planar (..., 2) points (x, z) in the world's x-z plane (y = 0): (..., 3)."""
    return np.stack([points[..., 0], np.zeros(points.shape[:-1]), points[..., 1]], axis=-1)


class Drawing:
    """Any robot, drawn from its robot file: series names, links through named points, boxes, contacts."""

    def __init__(self, robot):
        self.robot = robot
        self.nq = robot.nq
        self.state_names, self.control_names = robot.state_names, robot.control_names
        self.contact_names = robot.contact_names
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
        return _xz(self.robot.point_array(x[:, :self.nq]))

    def series_names(self) -> dict[str, list[str]]:
        """The viewer's scalar entities and the names of their series."""
        joints, nq = self.state_names[:self.nq], self.nq
        names = {"plant/q": list(joints), "plant/qd": list(self.state_names[nq:]),
                 "plant/ref/q": [f"ref {n}" for n in joints],
                 "plant/ref/qd": [f"ref {n}" for n in self.state_names[nq:]],
                 "plant/u": list(self.control_names),
                 "planner/solver": list(SOLVER_SERIES)}
        if self.contact_names:
            both = [f"{c} {part}" for c in self.contact_names for part in ("normal", "tangential")]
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

    def log_static(self, rec: "_Recordings") -> None:
        rec.log("world/ground", rr.Boxes3D(centers=[[0.0, 0.0, -0.005]], half_sizes=[[5.0, 0.3, 0.005]],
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
            rrb.Horizontal(rrb.Spatial3DView(name="robot", origin="/world"),
                           rrb.Vertical(*plots), column_shares=[3, 2]),
            collapse_panels=False)

    def log_scene(self, rec, t, x, force, x_ref) -> None:
        """The 3D scene at times t[T] (s): x[T, nx], force[T, K, 2] (N), x_ref[T, nx]."""
        times = [rr.TimeColumn("sim_time", duration=t)]
        world = self._world(x)
        if self.boxes:
            _send_vec3(rec, "world/robot/boxes", times, centers=(_BOX_CENTERS, world[:, self._box_points]))
        _send_strips(rec, "world/robot/links", times, world[:, self._link_points], self._link_lengths)
        marker = self._world(x_ref)[:, [self._reference_point]]
        _send_vec3(rec, "world/reference", times, positions=(_POSITIONS, marker))
        if self.contact_names:
            feet = world[:, self._contact_points]
            arrows = _xz(force[:, :, ::-1]) * FORCE_ARROW_M_PER_N  # (tangential -> x, normal -> z)
            _send_vec3(rec, "world/robot/contacts", times, positions=(_POSITIONS, feet))
            _send_vec3(rec, "world/robot/forces", times, origins=(_ARROW_ORIGINS, feet),
                       vectors=(_ARROW_VECTORS, arrows))

    def log_plan(self, rec, t, steps, X_plan) -> None:
        """Planned paths of the base, the reference point and the contacts: X_plan[M, N+1, nx] at times t[M] (s)."""
        M, N1, nx = X_plan.shape
        times = [rr.TimeColumn("sim_time", duration=t), rr.TimeColumn("mpc_step", sequence=steps)]
        world = self._world(X_plan.reshape(M * N1, nx)).reshape(M, N1, -1, 3)
        paths = world[:, :, self._plan_points].transpose(0, 2, 1, 3)   # [M, paths, N+1, 3]
        _send_strips(rec, "world/plan", times, paths.reshape(M, -1, 3), [N1] * len(self._plan_points))


# ---------------------------------------------------------------------------
# Reading


def read_run(path: str | os.PathLike) -> RunLog:
    """Rebuild a run from its .rrd file alone. Raises LogError (one line) when it cannot.

    A file cut in the middle of a chunk (a full disk, a copy stopped early)
    is read up to its last complete chunk; `RunLog.note` then says so."""
    path = Path(path)
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a log file")
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    batches, note = _read_batches(path)
    header = _read_header(path, batches)
    trace = _rebuild_trace(path, header, batches)
    status = _last_json(path, batches, "/meta/status")
    if status is not None and not isinstance(status.get("interrupted"), bool):
        raise LogError(f"{path}: corrupt meta/status (no interrupted flag)")
    interrupted = True if status is None else status["interrupted"]
    trace.interrupted = interrupted
    if status is None:
        note = _joined(note, _trim_to_common_time(trace))
    elif isinstance(status.get("diverged"), str):
        trace.diverged = status["diverged"]
    scenario_dict = _last_json(path, batches, "/meta/scenario")
    if scenario_dict is None:
        raise LogError(f"{path}: corrupt ciddp log (no meta/scenario)")
    versions = _last_json(path, batches, "/meta/versions") or {}
    trace.planner_build = versions.get("planner_build")
    return RunLog(trace=trace,
                  scenario_dict=scenario_dict,
                  versions=versions,
                  summary=_last_json(path, batches, "/meta/summary"),
                  header=header, complete=status is not None, interrupted=interrupted, note=note)


def _trim_to_common_time(trace: Trace) -> str | None:
    """A log never closed (a killed run) can hold plant rows past the last MPC update's period, or
    MPC rows past the last plant row: each rate's rows are sent in turn. Keep the time both cover,
    so the summary's counts agree with its duration; say so when rows are dropped."""
    if trace.n_plant == 0 or trace.n_mpc == 0:
        return None
    eps = 1e-6 * trace.plant_dt
    # plant rows the last update's plan governed; then the updates up to the next plant step
    plant_end = int(np.searchsorted(trace.t, trace.mpc_t[-1] + trace.mpc_dt - eps))
    mpc_end = int(np.searchsorted(trace.mpc_t, trace.t[plant_end - 1] + trace.plant_dt + eps, side="right"))
    if (plant_end, mpc_end) == (trace.n_plant, trace.n_mpc):
        return None
    dropped = f"{trace.n_plant - plant_end} plant rows and {trace.n_mpc - mpc_end} MPC rows"
    trace.n_plant, trace.n_mpc = plant_end, mpc_end
    return (f"the log was never closed (the run was killed, or its disk filled): read to "
            f"t = {plant_end * trace.plant_dt:.3f} s, where its plant and MPC rows both reach "
            f"({dropped} beyond it dropped)")


def _joined(*notes: str | None) -> str | None:
    given = [n for n in notes if n]
    return "; ".join(given) if given else None


def _read_batches(path: Path) -> tuple[dict[str, list[pa.RecordBatch]], str | None]:
    """Every chunk of the file's first ciddp recording, as arrow batches by entity path,
    and a note if only a prefix of the file could be read.

    A file whose last message is cut is never handed to rerun whole: rerun (>= 0.46)
    would read it itself and say so in its own log lines, so its complete prefix is
    read instead and the note is ours."""
    cut = _cut_message_start(path)
    if cut is not None:
        return _read_prefix(path, cut, "its last message is cut"), _cut_note(path, cut, path.stat().st_size)
    try:
        return _read_chunks(path, path), None
    except (RuntimeError, ValueError, OSError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
    complete = _complete_prefix(path)  # a writer (a run still going) may have added to it since
    if complete is None:
        raise LogError(f"{path}: truncated or corrupt .rrd file ({reason})")
    size = path.stat().st_size
    batches = _read_prefix(path, complete, reason)
    if complete == size:  # the writer finished the message the first read found cut
        return batches, f"{path}: grew while it was read; read its first {complete} bytes (every complete chunk)"
    return batches, _cut_note(path, complete, size)


def _cut_note(path: Path, complete: int, size: int) -> str:
    return (f"{path}: truncated in the middle of a chunk; read its first {complete} of {size} bytes "
            f"(every complete chunk)")


def _read_prefix(path: Path, length: int, reason: str) -> dict[str, list[pa.RecordBatch]]:
    """The chunks of the first `length` bytes of `path`, read from a copy (the file itself is left alone)."""
    if length <= _RRD_HEADER:
        raise LogError(f"{path}: truncated or corrupt .rrd file ({reason}; no message is complete)")
    with tempfile.TemporaryDirectory() as directory:
        prefix = Path(directory) / path.name
        shutil.copyfile(path, prefix)
        os.truncate(prefix, min(length, prefix.stat().st_size))  # never padded: a file cut since stays cut
        try:
            return _read_chunks(prefix, path)
        except (RuntimeError, ValueError, OSError):
            raise LogError(f"{path}: truncated or corrupt .rrd file ({reason})") from None


def _read_chunks(path: Path, shown: Path) -> dict[str, list[pa.RecordBatch]]:
    with warnings.catch_warnings():
        # A file without its footer (a run still going, or killed) is read by a
        # whole-file scan; rerun warns about that, and it is expected here.
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
        recordings = reader.recordings()
        ours = [r for r in recordings if r.application_id == APPLICATION_ID]
        if not ours:
            found = ", ".join(sorted({r.application_id for r in recordings})) or "none"
            raise LogError(f"{shown}: not a ciddp log (application id: {found})")
        batches: dict[str, list[pa.RecordBatch]] = {}
        for chunk in reader.stream(store=ours[0]):
            batches.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return batches


_RRD_MAGIC = b"RRF2"      # rerun's .rrd stream: a 12-byte header (magic, version, options), then
_RRD_HEADER = 12          # messages of (kind u64, payload length u64, payload); kind 0 ends the
_RRD_MESSAGE = struct.Struct("<QQ")  # stream (a footer may follow).


def _scan_messages(path: Path) -> tuple[int, bool] | None:
    """(end of the last complete message, whether a message after it is cut), if `path` is an .rrd
    stream; None if it is not one. The scan stops at the end marker (what follows is the footer)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(4) != _RRD_MAGIC:
            return None
        end = _RRD_HEADER
        while end + _RRD_MESSAGE.size <= size:
            f.seek(end)
            kind, length = _RRD_MESSAGE.unpack(f.read(_RRD_MESSAGE.size))
            if kind == 0:
                return end, False
            if end + _RRD_MESSAGE.size + length > size:
                return end, True
            end += _RRD_MESSAGE.size + length
    return end, end < size  # a message header itself may be cut


def _complete_prefix(path: Path) -> int | None:
    """Bytes of `path` up to the end of its last complete message, if it is an .rrd with a message."""
    scan = _scan_messages(path)
    if scan is None:
        return None
    end = scan[0]
    return end if _RRD_HEADER < end <= path.stat().st_size else None


def _cut_message_start(path: Path) -> int | None:
    """Where the cut last message of an .rrd starts (the length of its complete prefix); None if it
    is whole or is not an .rrd stream."""
    scan = _scan_messages(path)
    return scan[0] if scan is not None and scan[1] else None


def _last_json(path: Path, batches, entity: str, label: str | None = None) -> dict | None:
    """The last static TextDocument logged at `entity`, parsed as a JSON object; None if there is none.

    `label`: what an error message calls it (default: the entity path)."""
    label = label or entity.lstrip("/")
    texts = [b.column(_TEXT)[b.num_rows - 1][0].as_py()
             for b in batches.get(entity, []) if _TEXT in b.schema.names and b.num_rows]
    if not texts:
        return None
    try:
        value = json.loads(texts[-1])
    except (json.JSONDecodeError, TypeError):
        raise LogError(f"{path}: corrupt {label} (not JSON)") from None
    if not isinstance(value, dict):
        raise LogError(f"{path}: corrupt {label} (a JSON {type(value).__name__}, expected an object)")
    return value


_COUNT, _NUMBER, _NAMES = "count", "number", "names"
_HEADER_FIELDS = {"robot": str, "nx": _COUNT, "nu": _COUNT, "horizon": _COUNT, "n_contacts": _COUNT,
                  "plant_dt": _NUMBER, "mpc_dt": _NUMBER,
                  "state_names": _NAMES, "control_names": _NAMES, "contact_names": _NAMES}


def _read_header(path: Path, batches) -> dict:
    header = _last_json(path, batches, "/meta/ciddp", "meta/ciddp header")
    if header is None or header.get("format") != FORMAT:
        raise LogError(f"{path}: not a ciddp log (no meta/ciddp header)")
    if header.get("format_version") != FORMAT_VERSION:
        raise LogError(f"{path}: ciddp log format {header.get('format_version')}, "
                       f"this ciddp reads format {FORMAT_VERSION}")
    for key, kind in _HEADER_FIELDS.items():
        if key not in header:
            raise LogError(f"{path}: corrupt meta/ciddp header (no {key!r})")
        problem = _header_problem(header[key], kind)
        if problem:
            raise LogError(f"{path}: corrupt meta/ciddp header ({key}: {problem})")
    for names, count in (("state_names", "nx"), ("control_names", "nu"), ("contact_names", "n_contacts")):
        if len(header[names]) != header[count]:
            raise LogError(f"{path}: corrupt meta/ciddp header ({len(header[names])} {names} for "
                           f"{count} = {header[count]})")
    return header


def _header_problem(value, kind) -> str | None:
    if kind is str:
        return None if isinstance(value, str) and value else "expected a non-empty string"
    if kind == _COUNT:
        ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 1_000_000
        return None if ok else f"expected a count, got {value!r}"
    if kind == _NUMBER:
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0
        return None if ok else f"expected a positive number, got {value!r}"
    ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    return None if ok else "expected a list of names"


def _column_values(batch_list, component: str) -> list[pa.Array]:
    name = f"raw:{component}"
    try:
        return [b.column(name) for b in batch_list]
    except KeyError:
        raise LogError(f"raw field {component!r} missing") from None


def _flat(lists: list[pa.Array], dtype) -> np.ndarray:
    parts = [col.flatten().to_numpy(zero_copy_only=False) for col in lists]
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


def _rebuild_trace(path: Path, header: dict, batches) -> Trace:
    # The Trace's own layout (each field's per-row shape and dtype), from an empty Trace of the header's sizes.
    layout = Trace(header["nx"], header["nu"], header["horizon"], header["plant_dt"], header["mpc_dt"],
                   n_contacts=header["n_contacts"], capacity_plant=0, capacity_mpc=0)
    plant = batches.get("/raw/plant", [])
    mpc = batches.get("/raw/mpc", [])
    try:
        plant_rows = _flat(_column_values(plant, _ROW), np.int64)
        mpc_rows = _sequence(mpc, "mpc_step")
    except (LogError, KeyError) as e:
        raise LogError(f"{path}: corrupt raw rows ({e})") from None
    plant_order = _row_order(path, "raw/plant", plant_rows)
    mpc_order = _row_order(path, "raw/mpc", mpc_rows)
    arrays = {}
    for fields, blist, rows, order in ((PLANT_FIELDS, plant, plant_rows, plant_order),
                                       (MPC_FIELDS, mpc, mpc_rows, mpc_order)):
        for f in fields:
            empty = getattr(layout, f)   # [0, ...] of the field's dtype
            try:  # the row count is explicit: a field may have no values per row (no contacts)
                values = _flat(_column_values(blist, f), empty.dtype)
                arrays[f] = values.reshape((len(rows),) + empty.shape[1:])[order]
            except LogError:
                if f in NEWER_MPC_FIELDS:   # a log from before the field: Trace.from_arrays fills it in
                    continue
                raise LogError(f"{path}: corrupt log (raw field {f!r} missing)") from None
            except (ValueError, IndexError):
                raise LogError(f"{path}: corrupt raw field {f!r} (shape does not match the header)") \
                    from None
    return Trace.from_arrays(header["plant_dt"], header["mpc_dt"], **arrays)


def _sequence(batch_list, timeline: str) -> np.ndarray:
    parts = [b.column(timeline).to_numpy() for b in batch_list]
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


def _row_order(path: Path, entity: str, rows: np.ndarray) -> np.ndarray:
    """Indices putting the logged rows in trace order; together they must be 0..n-1.

    A row sent twice (a Ctrl-C between sending it and counting it sent) is the
    same data twice: its first copy is kept."""
    unique, first = np.unique(rows, return_index=True)
    if not np.array_equal(unique, np.arange(len(unique))):
        raise LogError(f"{path}: corrupt {entity} (rows missing)")
    return first
