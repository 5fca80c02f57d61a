"""The reader: a run rebuilt from its .rrd file alone (read_run -> RunLog), its Trace bit for bit,
a cut file read to its last complete message by scanning rerun's byte framing."""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from ciddp.controller.log.layout import APPLICATION_ID, FORMAT, FORMAT_VERSION, ROW, LogError
from ciddp.controller.trace import MPC_FIELDS, NEWER_MPC_FIELDS, PLANT_FIELDS, Trace

_TEXT = "TextDocument:text"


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
                   n_contacts=header["n_contacts"], capacity_plant=0, capacity_mpc=0,
                   dim=int(header.get("contact_dim", 2)))  # 3 for a 3-D robot; older logs are planar
    plant = batches.get("/raw/plant", [])
    mpc = batches.get("/raw/mpc", [])
    try:
        plant_rows = _flat(_column_values(plant, ROW), np.int64)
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
