"""The writer: RunLogger, the MPC loop's sink that streams a run to its .rrd file (and a live
viewer's recording), from plain data: the scenario as its dict, the files the run read."""

from __future__ import annotations

import json
import os
import uuid
import warnings
from pathlib import Path

import numpy as np
import rerun as rr

from ciddp.controller.log.columns import list_column, raw_descriptor, send_scalars
from ciddp.controller.log.layout import APPLICATION_ID, FORMAT, FORMAT_VERSION, ROW, LogError
from ciddp.controller.log.live import LiveViewer
from ciddp.controller.log.provenance import GitDescribe, run_versions
from ciddp.controller.log.scene import Drawing
from ciddp.controller.trace import MPC_FIELDS, PLANT_FIELDS, Trace

FLUSH_EVERY_S = 1.0     # simulated seconds between sends (a few dozen send_columns each) and file flushes
LIVE_FLUSH_TIMEOUT_S = 5.0  # wall s a flush waits for a live viewer before the run goes on without it
# Wall s a flush waits for the file. Finite on purpose: with an unbounded wait, a file writer that
# failed (a full disk, a file-size limit) leaves rerun's flush waiting for ever; with a bound it
# raises once it has passed. Far above a flush's time on a working disk (a simulated second is ~1 MB).
FILE_FLUSH_TIMEOUT_S = 15.0
SCENE_EVERY_S = 0.01    # simulated seconds between 3D scene frames
PLAN_EVERY_S = 0.1      # simulated seconds between drawn plans (raw/mpc keeps every plan)


class LogWriteError(Exception):
    """rerun's file writer has failed (it said why)."""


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

    What the run is comes as plain data, never as a Scenario: `scenario` is its
    fully resolved dict (controller.scenario.scenario_to_dict), logged as
    meta/scenario; `files` the files the run reads besides it, {role: (path,
    digest)} (controller.scenario.read_files), logged with the versions.

    `claimed=True`: `path` is an empty file this process created exclusively
    (the CLI claims its outputs before the run); otherwise the logger creates
    it and refuses one that exists.
    """

    def __init__(self, path: str | os.PathLike, *, scenario: dict, files: dict | None = None,
                 claimed: bool = False, live: LiveViewer | None = None):
        if not isinstance(scenario, dict):
            raise TypeError(f"RunLogger: scenario is the scenario's dict (scenario_to_dict), "
                            f"not a {type(scenario).__name__}")
        self.path = Path(path)
        self.scenario = scenario
        self.files = files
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

    def start(self, trace: Trace, scenario=None) -> None:
        """Open the recording and log the static metadata, ground and blueprint.

        `scenario`: what the MPC loop gives every sink (the Scenario), not read here: the log
        holds the plain data the logger was made with."""
        if self._rec is not None:
            raise RuntimeError("RunLogger.start called twice")
        from ciddp.planner import robots
        self._drawing = Drawing(robots.load(self.scenario["robot"]))
        self._rec = _open_recording(self.path, self.claimed, self.live)
        header = _header(trace, self.scenario, self._drawing)
        self._log_json("meta/ciddp", header)
        self._log_json("meta/scenario", self.scenario)
        self._log_json("meta/versions", run_versions(self.files, trace.planner_build, self._git))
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
        raw = [list_column(raw_descriptor(ROW), np.arange(i0, i1, dtype=np.int64))]
        raw += [list_column(raw_descriptor(f), getattr(trace, f)[i0:i1]) for f in PLANT_FIELDS]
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
            send_scalars(rec, entity, times, values)

        rows = self._scene_slots.first_rows(t)
        if len(rows):
            drawing.log_scene(rec, t[rows], x[rows], force[rows], x_ref[rows])

    def _send_mpc(self, trace: Trace, j0: int, j1: int) -> None:
        rec = self._rec
        mpc_t = trace.mpc_t[j0:j1]
        times = [rr.TimeColumn("sim_time", duration=mpc_t),
                 rr.TimeColumn("mpc_step", sequence=np.arange(j0, j1, dtype=np.int64))]
        raw = [list_column(raw_descriptor(f), getattr(trace, f)[j0:j1]) for f in MPC_FIELDS]
        rec.send_columns("raw/mpc", indexes=times, columns=raw)
        self._sent_mpc = j1

        send_scalars(rec, "planner/cost", times, trace.cost[j0:j1])
        send_scalars(rec, "planner/solve_ms", times, trace.solve_ms[j0:j1])
        failed_total = self._failed_total + np.cumsum(trace.failed[j0:j1])
        self._failed_total = int(failed_total[-1])
        solver = np.column_stack([trace.iterations[j0:j1], trace.alpha[j0:j1], trace.regularization[j0:j1],
                                  failed_total, trace.wall_s[j0:j1]])
        send_scalars(rec, "planner/solver", times, solver)
        if self._drawing.contact_names:
            send_scalars(rec, "planner/impulse", times, trace.impulse_plan[j0:j1, 0].reshape(j1 - j0, -1))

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


def _header(trace: Trace, scenario_dict: dict, drawing: Drawing) -> dict:
    return {"format": FORMAT, "format_version": FORMAT_VERSION,
            "robot": scenario_dict["robot"], "name": scenario_dict.get("name"),
            "seed": scenario_dict.get("seed"),
            "nx": trace.nx, "nu": trace.nu, "horizon": trace.horizon,
            "n_contacts": trace.n_contacts, "contact_dim": trace.dim, "plant_dt": trace.plant_dt, "mpc_dt": trace.mpc_dt,
            "state_names": list(drawing.state_names),
            "control_names": list(drawing.control_names),
            "contact_names": list(drawing.contact_names)}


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
