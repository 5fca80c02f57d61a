"""The sweep directory and its record: DIR/sweep.json (what the sweep was, its sessions), written
atomically and read back checked; the directory made new (or reused by --resume) and held by one
sweep at a time (the lock)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from datetime import datetime, timezone
from pathlib import Path

from ciddp.controller.scenario import display_path, is_scenario_path
from ciddp.controller.sweep.errors import SweepError, one_line
from ciddp.controller.sweep.execute import WALL_CLOCK_KEYS
from ciddp.controller.sweep.spec import GRID_KIND, RANDOM_KINDS, Sweep
from ciddp.controller.sweep.table import TABLE_NAME

META_NAME = "sweep.json"
META_VERSION = 1                # of sweep.json: a reader refuses any other
DEFAULT_OUT_DIR = Path("runs") / "out" / "sweeps"   # relative: under the directory ciddp runs in, as logs are


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _lasting_reference(scenario: str) -> str:
    """A base scenario as the record keeps it: a name, or an absolute path (a report may be read
    from another directory than the sweep ran in)."""
    return str(Path(scenario).resolve()) if is_scenario_path(scenario) else scenario


def scenario_for_here(scenario: str) -> str:
    """A recorded base scenario as `ciddp run` takes it from the current directory."""
    return display_path(Path(scenario)) if is_scenario_path(scenario) else scenario


def _sweep_meta(sweep: Sweep) -> dict:
    return {"format": "ciddp-sweep", "version": META_VERSION, "name": sweep.name, "source": sweep.source,
            "description": sweep.description, "sweep_sha256": hashlib.sha256(sweep.text.encode()).hexdigest(),
            "scenario": _lasting_reference(sweep.scenario), "axes": [a.describe() for a in sweep.axes],
            "success": [c.text for c in sweep.success], "keep_logs": sweep.keep_logs,
            "time_limit_s": sweep.time_limit_s, "samples": sweep.samples, "sample_seed": sweep.sample_seed,
            "wall_clock_keys": list(WALL_CLOCK_KEYS), "sessions": []}


_META_KEYS = (("name", str), ("description", str), ("scenario", str), ("sweep_sha256", str), ("success", list),
              ("axes", list), ("sessions", list))
# A session's numbers as the report reads them (wall_s is null while a session runs).
_SESSION_FIELDS = (("wall_s", (int, float, type(None))), ("runs", (int,)), ("workers", (int, type(None))))
_JSON_NAMES = {dict: "an object", list: "a list", str: "a string", int: "a number", float: "a number"}


def _json_type(value) -> str:
    if isinstance(value, bool):
        return "a boolean"
    return _JSON_NAMES.get(type(value), "null" if value is None else type(value).__name__)


def read_meta(directory: Path) -> dict:
    """DIR/sweep.json, checked: SweepError naming the file and the key of a record this ciddp cannot read."""
    path = directory / META_NAME
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{directory}: not a sweep directory (no {META_NAME})") from None
    except (OSError, ValueError) as e:
        raise SweepError(f"{path}: cannot read: {one_line(e)}") from None
    if not isinstance(meta, dict) or meta.get("format") != "ciddp-sweep":
        raise SweepError(f"{path}: not a ciddp sweep record")
    _check_meta(path, meta)
    return meta


def _check_meta(path: Path, meta: dict) -> None:
    if meta.get("version") != META_VERSION:
        shown = "missing" if "version" not in meta else f"{meta['version']!r}"
        raise SweepError(f"{path}: version: {shown}: this ciddp reads version {META_VERSION}")
    for key, kind in _META_KEYS:
        if key not in meta:
            raise SweepError(f"{path}: {key}: missing")
        if not isinstance(meta[key], kind):
            raise SweepError(f"{path}: {key}: expected {_JSON_NAMES[kind]}, got {_json_type(meta[key])}")
    for key, kind in (("success", str), ("sessions", dict)):
        for i, item in enumerate(meta[key]):
            if not isinstance(item, kind):
                raise SweepError(f"{path}: {key}[{i}]: expected {_JSON_NAMES[kind]}, got {_json_type(item)}")
    for i, session in enumerate(meta["sessions"]):
        for field, kinds in _SESSION_FIELDS:
            if field in session and not (isinstance(session[field], kinds) and not isinstance(session[field], bool)):
                raise SweepError(f"{path}: sessions[{i}].{field}: expected a number, got {_json_type(session[field])}")
    for i, axis in enumerate(meta["axes"]):
        _check_meta_axis(path, f"axes[{i}]", axis)


def _check_meta_axis(path: Path, key: str, axis) -> None:
    def wrong(where: str, expected: str) -> SweepError:
        return SweepError(f"{path}: {key}{where}: expected {expected}")

    if not isinstance(axis, dict):
        raise wrong("", f"an object, got {_json_type(axis)}")
    if not isinstance(axis.get("name"), str):
        raise wrong(".name", "a string")
    keys = axis.get("keys")
    if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
        raise wrong(".keys", "a list of scenario keys")
    kind = axis.get("kind")
    if kind not in (GRID_KIND, *RANDOM_KINDS):
        raise wrong(".kind", f"one of {', '.join((GRID_KIND, *RANDOM_KINDS))}")
    if kind in (GRID_KIND, "choice"):
        values = axis.get("values")
        if not isinstance(values, list) or not values or \
                not all(isinstance(v, list) and len(v) == len(keys) for v in values):
            raise wrong(".values", f"a list of points, each a list of {len(keys)} values")
        return
    low, high = axis.get("low"), axis.get("high")
    finite = all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) for b in (low, high))
    if not finite or low > high or (kind == "log_uniform" and low <= 0):
        raise wrong(".low, .high", "finite numbers, low <= high (and > 0 for log_uniform)")


def write_meta(directory: Path, meta: dict) -> None:
    tmp = directory / f"{META_NAME}.tmp"
    try:
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        os.replace(tmp, directory / META_NAME)
    except OSError as e:
        raise SweepError(f"{directory / META_NAME}: cannot write: {e.strerror or e}") from None


LOCK_NAME = ".lock"  # held (flock) by the sweep running in a directory


@contextlib.contextmanager
def exclusive(directory: Path):
    """Hold the sweep directory for this sweep: a second sweep into it at the same time (a --resume
    started while the first runs) would append the same runs twice and overwrite its record."""
    import fcntl
    try:
        lock = open(directory / LOCK_NAME, "a+")
    except OSError as e:
        raise SweepError(f"--out {directory}: cannot write: {e.strerror or e}") from None
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise SweepError(f"--out {directory}: another sweep is running in it; wait for it to end "
                             f"(or stop it), then --resume") from None
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def prepare_directory(sweep: Sweep, out: str | None, resume: bool) -> tuple[Path, dict]:
    """The output directory and its record; never reuses a directory unless --resume says so."""
    if out is None:
        directory = DEFAULT_OUT_DIR / f"{sweep.name}-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}"
    else:
        directory = Path(out)
    if resume:
        meta = read_meta(directory)
        if meta.get("sweep_sha256") != _sweep_meta(sweep)["sweep_sha256"]:
            raise SweepError(f"--resume {directory}: made by another sweep file (or this one before an edit); "
                             f"resume with that file or choose a new --out")
        return directory, meta
    if directory.exists() and not directory.is_dir():
        raise SweepError(f"--out {directory}: is a file, not a directory; choose another (nothing is overwritten)")
    if directory.exists() and any(directory.iterdir()):
        raise SweepError(f"--out {directory}: already exists and is not empty; --resume to continue "
                         f"the sweep in it, or choose another directory (nothing is overwritten)")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "sweep.toml").write_text(sweep.text)
    except OSError as e:
        raise SweepError(f"--out {directory}: cannot write: {e.strerror or e}") from None
    meta = _sweep_meta(sweep)
    write_meta(directory, meta)
    return directory, meta


def check_writable(directory: Path, meta: dict) -> None:
    """A sweep directory this command cannot write (read-only, another user's): one line before any run
    rather than an OSError after them. Rewrites the record unchanged."""
    write_meta(directory, meta)
    table = directory / TABLE_NAME
    try:
        if table.exists():
            open(table, "a").close()
    except OSError as e:
        raise SweepError(f"{table}: cannot write: {e.strerror or e}") from None
