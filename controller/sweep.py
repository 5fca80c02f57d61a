"""Studies of many runs: ``ciddp sweep SWEEP.toml`` on local cores or a Ray cluster.

A sweep file (``runs/sweeps/*.toml``) names a base scenario, the axes to vary,
the seeds and what counts as success::

    description = "what the study asks"
    scenario = "hop_in_place"     # a name in runs/, or a path relative to the sweep file
    seeds = 20                    # a count (seeds 0 .. 19) or a list [0, 4, 7]
    success = ["count(flights.start_s > 1.0) >= 3", "abs(x_drift_m) < 0.05"]
    keep_logs = "failures"        # .rrd logs kept in DIR/logs: none | failures | all
    time_limit_s = 300            # wall-clock limit of one run
    samples = 500                 # points of the random design (needed by random axes)
    sample_seed = 0               # seeds the random design, not the runs

    [set]                         # fixed changes to the base, written as in a scenario file
    duration = 3.0

    [[axis]]                      # a grid axis: every value; keys varied together
    keys = ["model.rho", "model.rho_sep"]
    values = [[0.0, 0.0], [0.1, 0.01]]

    [[axis]]                      # a random axis: one draw per sample
    key = "plant.mass_scale"      # any scenario key; plant.pushes[0].time reaches into lists
    log_uniform = [0.5, 2.0]      # or uniform = [lo, hi], integers = [lo, hi], choice = [...]

The runs are every combination of the grid axes' values, times every sample of
the random axes (each sample draws every random axis once), times every seed.
Random draws are rounded to 4 significant digits, so the rerun command of a
run is short and exact.

Success conditions are small expressions over the run's summary
(``ciddp run --json`` shows its keys), all of which must hold; their syntax is
in :mod:`controller.conditions`.

Execution: the compiled planners are built once here before any worker starts
(the workers load them from the disk cache); then a pool of worker processes
(or Ray tasks) runs one run each at a time. A run that raises, or that exceeds
its time limit, becomes a row with its error; the sweep goes on. Each finished
run is appended at once to DIR/runs.csv, so a killed sweep loses only the runs
in flight and ``--resume`` finishes it (a row cut short by the kill is left
out, and its run done again).
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import shlex
import signal
import socket
import statistics
import sys
import tempfile
import threading
import time
import tomllib
from collections import Counter
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, TextIO
from urllib.parse import urlsplit

import numpy as np

from controller.conditions import Condition, ConditionError, judge
from controller.plant import PlantDiverged
from controller.scenario import (REPO_ROOT, ScenarioError, display_path, load_scenario, looks_like_path,
                                 read_files, scenario_to_dict, toml_type)
from planner.compiled import cpu_model

KEEP_LOGS = ("none", "failures", "all")
RANDOM_KINDS = ("uniform", "log_uniform", "integers", "choice")
GRID_KIND = "values"
DEFAULT_TIME_LIMIT_S = 600.0
HARD_LIMIT_GRACE_S = 30.0       # past its limit, a run that did not stop by itself is killed
DRAW_DIGITS = 4                 # significant digits of a random draw
PROBE_DURATION_S = 0.05         # the short run whose summary checks the success conditions
MAX_PROBES_PER_AXIS = 8
# Columns measured on the wall clock (summary figures and the row's own): the same run never
# repeats them, so they are left out when runs are compared.
WALL_CLOCK_KEYS = ("real_time_factor", "solve_ms", "wall_s", "compile_s")
TABLE_NAME = "runs.csv"
META_NAME = "sweep.json"
META_VERSION = 1                # of sweep.json: a reader refuses any other
DEFAULT_OUT_DIR = Path("runs") / "out" / "sweeps"   # relative: under the directory ciddp runs in, as logs are
LOCAL_RAY = "local"             # --ray without an address: a Ray instance started for the command


class SweepError(ScenarioError):
    """A sweep the user wrote or asked for is wrong: one line naming the file and the key."""


class RunTimeLimit(Exception):
    """Raised inside a run that is past its wall-clock limit."""


def _one_line(message: object) -> str:
    return " ".join(str(message).split()) or "(no message)"


# ============================================================================= the sweep file
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*((\.[A-Za-z_][A-Za-z0-9_]*)|(\[\d+\]))*")
_SEGMENT = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")
TOP_KEYS = ("description", "scenario", "seeds", "success", "keep_logs", "time_limit_s", "samples",
            "sample_seed", "set", "axis")
AXIS_KEYS = ("name", "key", "keys", GRID_KIND, *RANDOM_KINDS)


@dataclass(frozen=True)
class Axis:
    """One varied quantity: one or more scenario keys that change together."""

    name: str
    keys: tuple[str, ...]
    kind: str                         # "values" (grid) or one of RANDOM_KINDS
    values: tuple[tuple, ...] = ()    # values / choice: one tuple of key values per point
    low: float = 0.0                  # uniform, log_uniform, integers: the range
    high: float = 0.0

    @property
    def random(self) -> bool:
        return self.kind != GRID_KIND

    def draw(self, rng: np.random.Generator, n: int) -> list[tuple]:
        """n random points, each a tuple of the keys' values."""
        if self.kind == "choice":
            return [self.values[int(i)] for i in rng.integers(0, len(self.values), n)]
        if self.kind == "integers":
            return [(int(v),) for v in rng.integers(int(self.low), int(self.high) + 1, n)]
        if self.kind == "log_uniform":
            raw = np.exp(rng.uniform(math.log(self.low), math.log(self.high), n))
        else:
            raw = rng.uniform(self.low, self.high, n)
        return [(float(f"{v:.{DRAW_DIGITS}g}"),) for v in raw]

    def describe(self) -> dict:
        out = {"name": self.name, "keys": list(self.keys), "kind": self.kind}
        if self.kind in (GRID_KIND, "choice"):
            out["values"] = [list(v) for v in self.values]
        else:
            out["low"], out["high"] = self.low, self.high
        return out


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file."""

    name: str
    source: str                       # the file as the user named it
    text: str                         # its content, kept with the results
    description: str
    scenario: str                     # the base: a name, or a path as `ciddp run` takes it
    fixed: dict                       # [set] as override keys -> values
    axes: tuple[Axis, ...]
    seeds: tuple[int, ...]
    samples: int
    sample_seed: int
    success: tuple[Condition, ...]
    keep_logs: str
    time_limit_s: float


class _Reader:
    """Checks of one sweep file's values; every problem names the file and the key."""

    def __init__(self, source: str):
        self.source = source

    def error(self, key: str, problem: str) -> SweepError:
        return SweepError(f"{self.source}: {key}: {problem}")

    def table(self, value, key: str, known: tuple[str, ...]) -> dict:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {toml_type(value)}")
        for name in value:
            if name not in known:
                prefix = f"{key}." if key else ""
                raise self.error(prefix + name, f"unknown key (known: {', '.join(known)})")
        return value

    def string(self, value, key: str, choices: tuple[str, ...] = ()) -> str:
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {toml_type(value)}")
        if choices and value not in choices:
            raise self.error(key, f"expected one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def integer(self, value, key: str, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {toml_type(value)}")
        if value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value}")
        return value

    def number(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            # toml_type shows a string's text; other values are shown after their type
            shown = toml_type(value) if isinstance(value, str) else f"{toml_type(value)} {value!r}"
            raise self.error(key, f"expected a finite number, got {shown}")
        return float(value)

    def scenario_key(self, value, key: str) -> str:
        text = self.string(value, key)
        if not _KEY.fullmatch(text):
            raise self.error(key, f"expected a scenario key like model.rho or plant.pushes[0].time, got {text!r}")
        if text.split(".")[0].split("[")[0] == "seed":
            raise self.error(key, "the seed is not an axis: use seeds = N or a list")
        return text

    def seeds(self, value, key: str = "seeds") -> tuple[int, ...]:
        if isinstance(value, list):
            if not value:
                raise self.error(key, "expected at least one seed")
            seeds = tuple(self.integer(v, f"{key}[{i}]", 0) for i, v in enumerate(value))
            if len(set(seeds)) != len(seeds):
                raise self.error(key, "a seed is listed twice")
            return seeds
        return tuple(range(self.integer(value, key, 1)))

    def axis(self, raw, key: str) -> Axis:
        raw = self.table(raw, key, AXIS_KEYS)
        if ("key" in raw) == ("keys" in raw):
            raise self.error(key, "expected one of key = \"...\" or keys = [...]")
        if "key" in raw:
            keys = (self.scenario_key(raw["key"], f"{key}.key"),)
        else:
            if not isinstance(raw["keys"], list) or not raw["keys"]:
                raise self.error(f"{key}.keys", "expected an array of scenario keys")
            keys = tuple(self.scenario_key(k, f"{key}.keys[{i}]") for i, k in enumerate(raw["keys"]))
        kinds = [k for k in (GRID_KIND, *RANDOM_KINDS) if k in raw]
        if len(kinds) != 1:
            raise self.error(key, f"expected exactly one of {', '.join((GRID_KIND, *RANDOM_KINDS))}")
        kind = kinds[0]
        name = self.string(raw.get("name", ", ".join(keys)), f"{key}.name")
        where = f"{key}.{kind}"
        if kind in (GRID_KIND, "choice"):
            points = raw[kind]
            if not isinstance(points, list) or not points:
                raise self.error(where, "expected a non-empty array of values")
            if len(keys) == 1:
                values = tuple((v,) for v in points)
            else:
                for i, point in enumerate(points):
                    if not isinstance(point, list) or len(point) != len(keys):
                        raise self.error(f"{where}[{i}]", f"expected an array of {len(keys)} values, one per key")
                values = tuple(tuple(p) for p in points)
            if kind == GRID_KIND:
                seen = [repr(v) for v in values]
                twice = next((i for i, v in enumerate(seen) if v in seen[:i]), None)
                if twice is not None:
                    raise self.error(f"{where}[{twice}]", f"{points[twice]!r} is listed twice (its runs would "
                                                          f"count twice)")
            return Axis(name, keys, kind, values=values)
        if len(keys) != 1:
            raise self.error(where, "takes one key; vary keys together with values or choice")
        bounds = raw[kind]
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise self.error(where, "expected [low, high]")
        if kind == "integers":
            low, high = (self.integer(b, f"{where}[{i}]", -2 ** 62) for i, b in enumerate(bounds))
            if low > high:
                raise self.error(where, f"low must be <= high, got {low} > {high}")
        else:
            low, high = (self.number(b, f"{where}[{i}]") for i, b in enumerate(bounds))
            if not low < high:
                raise self.error(where, f"low must be < high, got {low!r} >= {high!r}")
            if kind == "log_uniform" and low <= 0:
                raise self.error(where, f"a log-uniform range must be > 0, got low = {low!r}")
        return Axis(name, keys, kind, low=low, high=high)


def _base_reference(value: str, sweep_path: Path, reader: _Reader) -> str:
    """The base scenario as `ciddp run` takes it from the current directory: a name, or a path."""
    text = reader.string(value, "scenario")
    if not looks_like_path(text):
        return text
    return display_path((sweep_path.parent / text).resolve())


def _dotted_keys(table: dict, prefix: str = "") -> list[str]:
    """{"model": {"rho": 0}, "duration": 1} -> ["model.rho", "duration"] (a TOML table's keys, dotted)."""
    keys = []
    for k, v in table.items():
        keys += _dotted_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}"]
    return keys


def read_sweep(path: str | os.PathLike, *, seeds: int | None = None) -> Sweep:
    """Parse and check a sweep file (SweepError on any problem). `seeds`: --seeds N, replaces the file's."""
    source, path = str(path), Path(path)
    reader = _Reader(source)
    if not path.is_file():
        raise SweepError(f"{source}: no such file")
    try:
        text = path.read_text()
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{source}: TOML syntax error: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"{source}: cannot read: {e}") from None
    reader.table(raw, "", TOP_KEYS)
    if "scenario" not in raw:
        raise reader.error("scenario", "missing required key (a scenario name or a path)")
    axes_raw = raw.get("axis", [])
    if not isinstance(axes_raw, list):
        raise reader.error("axis", "expected [[axis]] tables")
    axes = tuple(reader.axis(a, f"axis[{i}]") for i, a in enumerate(axes_raw))
    all_keys = [k for a in axes for k in a.keys]
    for k in all_keys:
        if all_keys.count(k) > 1:
            raise reader.error(k, "varied by two axes")
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise reader.error("axis", "two axes have the same name")
    if "seed" in names:
        raise reader.error("axis", "an axis named 'seed': that is the seeds' own column; name it otherwise")
    has_random = any(a.random for a in axes)
    if has_random and "samples" not in raw:
        raise reader.error("samples", "missing: random axes need the number of samples")
    if not has_random and "samples" in raw:
        raise reader.error("samples", "only used with random axes (uniform, log_uniform, integers, choice)")
    success = raw.get("success", [])
    if not isinstance(success, list):
        raise reader.error("success", "expected an array of conditions, e.g. [\"hops >= 3\"]")
    conditions = []
    for i, c in enumerate(success):
        try:
            conditions.append(Condition(reader.string(c, f"success[{i}]")))
        except ConditionError as e:
            raise reader.error(f"success[{i}]", f"{c!r}: {e}") from None
    fixed = raw.get("set", {})
    if not isinstance(fixed, dict):
        raise reader.error("set", f"expected a table of scenario keys, got {toml_type(fixed)}")
    if "seed" in fixed:
        raise reader.error("set.seed", "the seed is not set here: use seeds = N or a list")
    both = sorted(set(_dotted_keys(fixed)) & set(all_keys))
    if both:
        raise reader.error(f"set.{both[0]}", "also varied by an axis (which would silently win); set it in one place")
    return Sweep(
        name=path.stem, source=source, text=text,
        description=reader.string(raw.get("description", ""), "description"),
        scenario=_base_reference(raw["scenario"], path, reader),
        fixed=fixed, axes=axes,
        seeds=tuple(range(reader.integer(seeds, "--seeds", 1))) if seeds is not None
        else reader.seeds(raw.get("seeds", 1)),
        samples=reader.integer(raw.get("samples", 1), "samples", 1),
        sample_seed=reader.integer(raw.get("sample_seed", 0), "sample_seed", 0),
        success=tuple(conditions),
        keep_logs=reader.string(raw.get("keep_logs", "none"), "keep_logs", KEEP_LOGS),
        time_limit_s=_positive(reader, raw.get("time_limit_s", DEFAULT_TIME_LIMIT_S), "time_limit_s"),
    )


def _positive(reader: _Reader, value, key: str) -> float:
    number = reader.number(value, key)
    if number <= 0:
        raise reader.error(key, f"must be > 0, got {value!r}")
    return number


# ============================================================================= runs
def toml_value(value) -> str:
    """A value as TOML text (what `--set key=VALUE` takes); floats round-trip exactly."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = (f"{k if re.fullmatch(r'[A-Za-z0-9_-]+', k) else json.dumps(k)} = {toml_value(v)}"
                 for k, v in value.items())
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def scenario_hash(scenario) -> str:
    """The resolved scenario's identity, with what is in the files it reads (the robot file, the
    MJCF; not where they are): sha256 of the canonical JSON, 16 hex digits."""
    contents = {role: digest for role, (_, digest) in read_files(scenario).items()}
    identity = {**scenario_to_dict(scenario), "files": contents}
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Run:
    """One run of a sweep, resolved and validated."""

    index: int
    seed: int
    varied: dict                      # axis key -> value, as in the sweep file
    overrides: tuple[str, ...]        # the `--set key=value` strings that make it from the base
    scenario: Any                     # controller.scenario.Scenario
    hash: str

    def columns(self) -> dict:
        return {"run": self.index, "scenario_hash": self.hash, "seed": self.seed, **self.varied}


class Plan:
    """A sweep's runs: resolves (seed, axis values) into validated scenarios."""

    def __init__(self, sweep: Sweep):
        self.sweep = sweep
        self.base = self._load([], None, "scenario")
        self.base_dict = scenario_to_dict(self.base)
        self.fixed = self._flatten_fixed(sweep.fixed)
        self._load([f"{k}={toml_value(v)}" for k, v in self.fixed.items()], None, "set")

    def _load(self, overrides, seed, what: str):
        try:
            return load_scenario(self.sweep.scenario, overrides=overrides, seed=seed, overrides_origin="the sweep")
        except ScenarioError as e:
            raise SweepError(f"{self.sweep.source}: {what}: {e}") from None

    def _flatten_fixed(self, table: dict) -> dict:
        # [set] mirrors a scenario file: a table of a scenario table holds its keys.
        out = {}
        for key, value in table.items():
            if isinstance(value, dict) and isinstance(self.base_dict.get(key), dict):
                out.update({f"{key}.{k}": v for k, v in value.items()})
            else:
                out[key] = value
        return out

    def _split(self, key: str) -> tuple[str, list]:
        """'plant.pushes[0].time' -> ('plant.pushes', [0, 'time']): the override key and the path inside it."""
        parts = [name if name else int(index) for name, index in _SEGMENT.findall(key)]
        take = 2 if isinstance(self.base_dict.get(parts[0]), dict) and len(parts) > 1 \
            and isinstance(parts[1], str) else 1
        return ".".join(parts[:take]), parts[take:]

    def _current(self, merged: dict, target: str):
        if target in merged:
            return merged[target]
        value = self.base_dict
        for part in target.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        return value

    def overrides(self, varied: dict) -> tuple[str, ...]:
        merged = dict(self.fixed)
        for key, value in varied.items():
            target, path = self._split(key)
            if not path:
                merged[target] = value
                continue
            container = copy.deepcopy(self._current(merged, target))
            if not _replace_element(container, path, value):
                raise SweepError(f"{self.sweep.source}: {key}: {target} has no such element in the base "
                                 f"scenario (give it one in [set]: an axis changes values, it adds none)")
            merged[target] = container
        return tuple(f"{k}={toml_value(v)}" for k, v in merged.items())

    def resolve(self, index: int, seed: int, varied: dict) -> Run:
        overrides = self.overrides(varied)
        shown = ", ".join(f"{k}={toml_value(v)}" for k, v in varied.items())
        scenario = self._load(list(overrides), seed, f"run {index} ({shown + ', ' if shown else ''}seed {seed})")
        return Run(index, seed, varied, overrides, scenario, scenario_hash(scenario))

    def points(self) -> list[dict]:
        """Every combination of axis values (without the seed), in run order."""
        sweep = self.sweep
        grid = [a for a in sweep.axes if not a.random]
        random_axes = [a for a in sweep.axes if a.random]
        rng = np.random.default_rng(sweep.sample_seed)
        draws = [a.draw(rng, sweep.samples) for a in random_axes]
        samples = list(zip(*draws)) if random_axes else [()]
        result = []
        for combination in itertools.product(*[a.values for a in grid]):
            for sample in samples:
                varied = {}
                for axis, value in zip(grid + random_axes, combination + tuple(sample)):
                    varied.update(zip(axis.keys, value))
                result.append(varied)
        return result

    def count(self) -> int:
        """How many runs the sweep makes (without making them)."""
        grid = math.prod(len(a.values) for a in self.sweep.axes if not a.random)
        return len(self.sweep.seeds) * grid * (self.sweep.samples if any(a.random for a in self.sweep.axes) else 1)

    def runs(self, stream: TextIO | None = None) -> list[Run]:
        """Every run, each scenario validated (SweepError at the first bad one). Seeds outermost, so a
        sweep stopped early has seen every axis value. SweepError above MAX_RUNS; with `stream`, a
        sweep of more than NOTE_RUNS says that resolving them takes a while."""
        n = self.count()
        if n > MAX_RUNS:
            raise SweepError(f"{self.sweep.source}: {n} runs, more than {MAX_RUNS} in one sweep: split it "
                             f"(fewer values or seeds per file)")
        if stream is not None and n > NOTE_RUNS:
            print(f"{self.sweep.name}: resolving and checking {n} runs' scenarios first ...", file=stream)
        points = self.points()
        return [self.resolve(i * len(points) + j, seed, varied)
                for i, seed in enumerate(self.sweep.seeds) for j, varied in enumerate(points)]


def _replace_element(container, path: list, value) -> bool:
    """Set container[path[0]][path[1]]... = value in place; False if that element does not exist."""
    for i, part in enumerate(path):
        exists = (isinstance(container, dict) and isinstance(part, str) and part in container) or \
                 (isinstance(container, list) and isinstance(part, int) and part < len(container))
        if not exists:
            return False
        if i == len(path) - 1:
            container[part] = value
        else:
            container = container[part]
    return True


def rerun_command(scenario: str, seed: int, overrides: Iterable[str]) -> str:
    """The `ciddp run` command line that runs one run of a sweep alone."""
    return " ".join(["ciddp run", shlex.quote(scenario), f"--seed {seed}",
                     *[f"--set {shlex.quote(o)}" for o in overrides]])


# ============================================================================= one run
@dataclass(frozen=True)
class Task:
    """What a worker needs for one run."""

    run: Run
    conditions: tuple[Condition, ...]
    log_path: str | None              # absolute; None: no log
    keep_logs: str
    time_limit_s: float


class _Limit:
    """What a _time_limit block knows: whether its alarm fired."""

    def __init__(self, seconds: float):
        self.message = f"time limit: still running after {seconds:g} s"
        self.fired = False
        self.leaving = False   # the block is ending: an alarm now only records


TIME_LIMIT_RETRY_S = 0.1  # the alarm again this soon after firing, should something swallow it


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise RunTimeLimit in this thread after `seconds` of wall time (at the next Python bytecode:
    every MPC update returns to Python), yielding a _Limit. Only the main thread can take signals;
    elsewhere the caller's hard limit is the only one.

    Code that catches every exception can swallow the RunTimeLimit (rerun turns an error inside
    its calls into a warning): the alarm then fires again, and a block that still ends normally
    after it fired raises RunTimeLimit on leaving, so a run past its limit is never a result."""
    limit = _Limit(seconds)
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield limit
        return

    def expired(signum, frame):
        limit.fired = True
        if limit.leaving:
            return
        signal.setitimer(signal.ITIMER_REAL, TIME_LIMIT_RETRY_S)
        raise RunTimeLimit(limit.message)

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield limit
    finally:
        try:
            limit.leaving = True   # first: a repeat of the alarm must not skip the restoring below
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
    if limit.fired:
        raise RunTimeLimit(limit.message)


def flatten_summary(summary: dict, prefix: str = "") -> dict:
    """The summary as flat columns. A table's keys join with '.', a list becomes its length
    (key.n), the min and max of each number field of its elements (flights.apex_m.min) and,
    so nothing is lost, its JSON (key.json)."""
    out: dict[str, Any] = {}
    for key, value in summary.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_summary(value, f"{name}."))
        elif isinstance(value, (list, tuple)):
            out[f"{name}.n"] = len(value)
            for field in sorted({k for v in value if isinstance(v, dict) for k in v}):
                numbers = [v.get(field) for v in value if isinstance(v, dict)]
                numbers = [x for x in numbers if isinstance(x, (int, float)) and not isinstance(x, bool)]
                if numbers:
                    out[f"{name}.{field}.min"], out[f"{name}.{field}.max"] = min(numbers), max(numbers)
            scalars = [v for v in value if isinstance(v, (int, float)) and not isinstance(v, bool)]
            if scalars and len(scalars) == len(value):
                out[f"{name}.min"], out[f"{name}.max"] = min(scalars), max(scalars)
            out[f"{name}.json"] = json.dumps(value)
        else:
            out[name] = value
    return out


def reproducible(row: dict) -> dict:
    """A row without its wall-clock columns and its log path: what the same run always repeats."""
    return {k: v for k, v in row.items()
            if k != "log" and not any(k == w or k.startswith(w + ".") for w in WALL_CLOCK_KEYS)}


def failure_row(task: Task, error: str, wall_s: float) -> dict:
    """The row of a run that produced no summary."""
    return {**task.run.columns(), "success": False, "failed": None, "margin": None, "conditions_failed": None,
            "error": error, "wall_s": wall_s, "compile_s": None, "log": _kept_log(task, False),
            "overrides": json.dumps(list(task.run.overrides))}


def _kept_log(task: Task, success: bool) -> str | None:
    if task.log_path is None or not os.path.exists(task.log_path):
        return None
    if task.keep_logs == "all" or (task.keep_logs == "failures" and not success):
        return task.log_path
    os.remove(task.log_path)
    return None


def execute(task: Task) -> dict:
    """Run one task and return its row. Never raises for the run's own failure (its error is in
    the row); a Ctrl-C of the sweep (in this process) raises KeyboardInterrupt."""
    from controller.experiment import build, run_experiment
    from controller.summary import summarize

    started = time.perf_counter()
    limit = None
    try:
        with _time_limit(task.time_limit_s) as limit:
            experiment = build(task.run.scenario)
            compile_s = _compile_seconds(experiment)
            sinks = []
            if task.log_path:
                from controller.log import RunLogger
                Path(task.log_path).parent.mkdir(parents=True, exist_ok=True)
                sinks.append(RunLogger(task.log_path))
            trace = run_experiment(task.run.scenario, sinks=sinks, experiment=experiment)
            if trace.interrupted:   # Ctrl-C reached the run: the sweep stops, the run is not a result
                raise KeyboardInterrupt
            if trace.diverged:      # a run whose plant diverged is an error row, as it always was
                raise PlantDiverged(trace.diverged)
            summary = summarize(trace, task.run.scenario)
            for logger in sinks:
                logger.write_summary(summary)
                logger.finish()  # the file complete now: a worker runs many runs in one process
            verdict = judge(task.conditions, summary)
    except Exception as e:
        # Past the limit whatever was raised (the alarm can land in an import, which then fails
        # with an ImportError of its own): a time-out.
        text = limit.message if limit is not None and limit.fired else _error_text(e)
        return failure_row(task, text, time.perf_counter() - started)
    row = {**task.run.columns(), **verdict, "error": None, "wall_s": time.perf_counter() - started,
           "compile_s": compile_s, "log": _kept_log(task, verdict["success"]),
           "overrides": json.dumps(list(task.run.overrides))}
    row.update({k: v for k, v in flatten_summary(summary).items() if k not in row})
    return row


def _error_text(e: BaseException) -> str:
    if isinstance(e, RunTimeLimit):
        return str(e)
    return f"{type(e).__name__}: {_one_line(e)}"


# ============================================================================= executing many runs
class _Worker:
    """One worker process of the local pool, with the task it is running."""

    def __init__(self, context, function):
        self.connection, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child, function), daemon=True)
        self.process.start()
        child.close()
        self.task: Task | None = None
        self.since: float | None = None   # when the worker began the task (its start-up not counted)

    def give(self, task: Task) -> None:
        self.task, self.since = task, None
        self.connection.send(task)

    def running_for(self) -> float:
        return 0.0 if self.since is None else time.monotonic() - self.since

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.process.kill()
        else:
            with contextlib.suppress(OSError):
                self.connection.send(None)
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.connection.close()


_STARTED = "started"


def _worker_main(connection, function) -> None:
    # Ctrl-C belongs to the parent, which stops the sweep; a worker must not turn it into an
    # "interrupted" run and report it as a result.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            task = connection.recv()
        except EOFError:
            return
        if task is None:
            return
        connection.send(_STARTED)
        connection.send(function(task))


def pool_rows(tasks: list[Task], workers: int, function: Callable[[Task], dict] = execute,
              hard_limit_s: float | None = None) -> Iterator[dict]:
    """Rows in the order runs finish, from `workers` processes (spawned: no state is inherited).

    A worker that dies (a crash in C) or runs a task past `hard_limit_s` (the run's own limit did
    not fire) is replaced; its run becomes an error row."""
    context = multiprocessing.get_context("spawn")
    queue = list(reversed(tasks))
    pool = [_Worker(context, function) for _ in range(min(workers, len(tasks)))]

    def next_task(worker: _Worker) -> None:
        if queue:
            worker.give(queue.pop())

    try:
        for worker in pool:
            next_task(worker)
        while any(w.task is not None for w in pool):
            busy = {w.connection: w for w in pool if w.task is not None}
            for connection in multiprocessing.connection.wait(list(busy), timeout=1.0):
                worker = busy[connection]
                try:
                    message = connection.recv()
                except (EOFError, OSError):
                    worker.process.join(timeout=5)
                    row = failure_row(worker.task, f"worker process died (exit code {worker.process.exitcode})",
                                      worker.running_for())
                    worker = _replace(pool, worker, context, function)
                else:
                    if message == _STARTED:
                        worker.since = time.monotonic()
                        continue
                    row, worker.task = message, None
                yield row
                next_task(worker)
            for worker in list(pool):
                if worker.task is not None and hard_limit_s is not None and worker.running_for() > hard_limit_s:
                    task = worker.task
                    worker = _replace(pool, worker, context, function, kill=True)
                    yield failure_row(task, f"time limit: killed after {hard_limit_s:g} s", hard_limit_s)
                    next_task(worker)
    finally:
        for worker in pool:
            worker.stop(kill=worker.task is not None)


def _replace(pool: list[_Worker], worker: _Worker, context, function, kill: bool = False) -> _Worker:
    worker.stop(kill=kill)
    fresh = _Worker(context, function)
    pool[pool.index(worker)] = fresh
    return fresh


def serial_rows(tasks: list[Task], function: Callable[[Task], dict] = execute) -> Iterator[dict]:
    for task in tasks:
        yield function(task)


def _ray_module():
    try:
        import ray
    except ImportError:
        raise SweepError("--ray needs Ray: pip install -e '.[cluster]'") from None
    return ray


def ray_source_checkout() -> Path:
    """The checkout whose code Ray ships to its workers. An installed package has none: its
    directory is site-packages, which Ray would try to upload whole."""
    if not (REPO_ROOT / "pyproject.toml").is_file():
        raise SweepError(f"--ray needs a source checkout installed with pip install -e '.[cluster]'; "
                         f"this ciddp is installed in {REPO_ROOT}, which is not one")
    return REPO_ROOT


def _ray_runtime_env(local: bool) -> dict:
    # The workers run this checkout's code (and its mjcf/), shipped by Ray, so the driver and
    # the cluster never run two versions. A local instance also shares this machine's cache.
    env = {"working_dir": str(ray_source_checkout()),
           "excludes": [".venv", "runs/out", "docs", "*.rrd", "__pycache__", ".pytest_cache",
                        "build", "*.egg-info"]}
    if local:
        env["env_vars"] = {k: v for k, v in os.environ.items() if k.startswith("CIDDP_")}
    return env


RAY_REACH_TIMEOUT_S = 5.0  # a cluster address must accept a connection within this (Ray's own retries take minutes)


def check_ray_reachable(address: str) -> None:
    """SweepError (one line, before any directory is made) when a HOST:PORT cluster address accepts no
    connection; LOCAL_RAY and "auto" are not checked."""
    if address in (LOCAL_RAY, "auto"):
        return
    parts = urlsplit(address if "://" in address else f"ray://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise SweepError(f"--ray {address}: expected HOST:PORT (or ray://HOST:PORT, or auto)")
    try:
        socket.create_connection((host, port), timeout=RAY_REACH_TIMEOUT_S).close()
    except OSError as e:
        raise SweepError(f"--ray {address}: cannot reach the cluster ({e.strerror or e}); is its head "
                         f"running (`ray start --head`)?") from None


def ray_rows(tasks: list[Task], address: str, workers: int, plan: Plan, runs: list[Run],
             hard_limit_s: float | None = None, stream: TextIO = sys.stderr) -> Iterator[dict]:
    """Rows in the order runs finish, from Ray tasks: on the cluster at `address`, or on a Ray
    instance started for this call (address LOCAL_RAY, `workers` CPUs)."""
    import logging
    ray = _ray_module()
    local = address == LOCAL_RAY
    options = {"num_cpus": workers, "include_dashboard": False} if local else {}
    try:
        ray.init(address=address, log_to_driver=False, runtime_env=_ray_runtime_env(local),
                 logging_level=logging.WARNING, **options)
    except Exception as e:  # Ray raises ConnectionError, ValueError, RuntimeError, TimeoutError...
        raise SweepError(f"--ray {address}: cannot start or reach the cluster: {_one_line(e)}") from None
    queue, pending = list(reversed(tasks)), {}
    try:
        if not local:
            _warm_ray_nodes(ray, plan, runs, stream)
        remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))
        while queue or pending:
            # No more in flight than CPUs: a task starts when it is submitted, so the time since
            # then is its run time (for the hard limit) and rows stream in finishing order.
            while queue and len(pending) < capacity:
                task = queue.pop()
                pending[remote.remote(task)] = (task, time.monotonic())
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                task, since = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as e:
                    yield failure_row(task, f"ray: {type(e).__name__}: {_one_line(e)[:300]}",
                                      time.monotonic() - since)
            for ref, (task, since) in list(pending.items()):
                if hard_limit_s is not None and time.monotonic() - since > hard_limit_s:
                    ray.cancel(ref, force=True)
                    del pending[ref]
                    yield failure_row(task, f"time limit: killed after {hard_limit_s:g} s", hard_limit_s)
    finally:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        ray.shutdown()


def _warm_ray_nodes(ray, plan: Plan, runs: list[Run], stream: TextIO) -> None:
    """Build the compiled planners once on every node before any run is sent to it."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]
    warm = ray.remote(num_cpus=1, max_retries=0)(warm_compiled_cache)
    refs = [warm.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
            .remote(plan, runs) for n in nodes]
    for node, info in zip(nodes, ray.get(refs)):
        print(f"{plan.sweep.name}: node {node.get('NodeManagerAddress')}: {info['libraries']} compiled "
              f"planner(s) ready in {info['seconds']:.1f} s", file=stream)


# ============================================================================= no compile storm
def _compile_seconds(experiment) -> float:
    """Seconds this build spent compiling C (0 when the library came from the cache)."""
    return float(experiment.ddp.compile_info["seconds"])


def _library(experiment) -> str | None:
    """The compiled planner's library, None when the planner runs interpreted."""
    info = experiment.ddp.compile_info
    return info["path"] if info["compiled"] else None


def warm_compiled_cache(plan: Plan, runs: list[Run]) -> dict:
    """Build here, once each, the compiled planners the runs need, so that workers starting
    together load them from the disk cache instead of all compiling the same C.

    Which axes change the compiled code is found by building the first run with one axis
    changed at a time (its extreme values, or up to 8 of its grid values); every combination
    of the axes that do is then built once. A build that fails is skipped: its run will fail
    in a worker and be recorded."""
    from controller.experiment import build

    began = time.perf_counter()
    builds = 0

    def library(scenario) -> str | None:
        nonlocal builds
        builds += 1
        try:
            return _library(build(scenario))
        except Exception:
            return None

    first = runs[0]
    base_library = library(first.scenario)
    libraries = {base_library}
    relevant = []
    for axis in plan.sweep.axes if base_library is not None else ():
        changed = False
        for value in _probe_values(axis, runs):
            varied = {**first.varied, **dict(zip(axis.keys, value))}
            try:
                scenario = plan.resolve(-1, first.seed, varied).scenario
            except SweepError:      # not a run of the sweep, and not a valid scenario
                continue
            found = library(scenario)
            libraries.add(found)
            changed |= found is not None and found != base_library
        if changed:
            relevant.append(axis)
    seen = set()
    for run in runs if relevant else ():
        key = json.dumps([run.varied[k] for a in relevant for k in a.keys])
        if key not in seen:
            seen.add(key)
            libraries.add(library(run.scenario))
    libraries.discard(None)
    return {"libraries": len(libraries), "builds": builds, "seconds": time.perf_counter() - began}


def _probe_values(axis: Axis, runs: list[Run]) -> list[tuple]:
    seen = list(dict.fromkeys(json.dumps([r.varied[k] for k in axis.keys]) for r in runs))
    values = [tuple(json.loads(s)) for s in seen]
    if axis.kind in ("uniform", "log_uniform", "integers"):
        return [min(values), max(values)]
    if len(values) > MAX_PROBES_PER_AXIS:
        picks = np.linspace(0, len(values) - 1, MAX_PROBES_PER_AXIS).round().astype(int)
        values = [values[i] for i in dict.fromkeys(picks)]
    return values


def probe_summary(run: Run) -> dict:
    """The summary of a few ms of the run: its keys are what success conditions can name."""
    from controller.experiment import build, run_experiment
    from controller.summary import summarize

    short = dataclasses.replace(run.scenario, duration=min(run.scenario.duration, PROBE_DURATION_S))
    return summarize(run_experiment(short, experiment=build(short)), short)


def check_conditions(sweep: Sweep, run: Run, stream: TextIO = sys.stderr) -> None:
    """SweepError naming the condition if it names a key the summary lacks or cannot be computed,
    found on a few ms of the run."""
    try:
        summary = probe_summary(run)
    except Exception as e:  # the run itself fails: it will be recorded as an error, like any other
        print(f"{sweep.name}: warning: the success conditions are not checked before the sweep: "
              f"run {run.index} fails: {_error_text(e)}", file=stream)
        return
    for i, condition in enumerate(sweep.success):
        try:
            condition.evaluate(summary)
        except ConditionError as e:
            raise SweepError(f"{sweep.source}: success[{i}]: {condition.text!r}: {e}") from None


# ============================================================================= the results table
MAX_RUNS = 100_000   # runs in one sweep: beyond, resolving them alone takes many minutes (~10 ms each)
NOTE_RUNS = 2_000    # a sweep of more runs says it is resolving them (it prints nothing else meanwhile)
RECORD_COLUMNS = ("run", "scenario_hash", "seed", "success")     # every row of a sweep has them
TEXT_COLUMNS = ("scenario_hash", "failed", "error", "log", "overrides")   # read back as text, never as numbers
_HASH = re.compile(r"sha256:[0-9a-f]{16}")
_CONDITION_COLUMN = re.compile(r"condition_\d+")


def format_cell(value) -> str:
    """A CSV cell that pandas and polars read back as the value (floats exactly)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    return str(value)


def parse_cell(text: str):
    """format_cell's inverse for numbers, booleans and empty cells; other text stays text."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _is_override_list(text) -> bool:
    try:
        value = json.loads(text)
    except (TypeError, ValueError):
        return False
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _optional(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda value: value is None or check(value)


# What the cells the sweep and its report read back must hold: (check, what it expects).
_CELL_CHECKS = {
    "run": (_is_count, "an integer >= 0"),
    "seed": (_is_count, "an integer >= 0"),
    "scenario_hash": (lambda v: isinstance(v, str) and _HASH.fullmatch(v) is not None,
                      "a hash like sha256:0123456789abcdef"),
    "success": (lambda v: isinstance(v, bool), "True or False"),
    "conditions_failed": (_optional(_is_count), "an integer >= 0 or empty"),
    "margin": (_optional(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)), "a number or empty"),
    "overrides": (_is_override_list, 'a JSON list of "key=value" strings'),
}
_CONDITION_CHECK = (_optional(lambda v: isinstance(v, bool)), "True, False or empty")


def _parse_row(path: Path, line: int, columns: list[str], cells: list[str]) -> dict:
    row = {}
    for column, text in zip(columns, cells):
        value = (text or None) if column in TEXT_COLUMNS else parse_cell(text)
        check = _CELL_CHECKS.get(column) or (_CONDITION_CHECK if _CONDITION_COLUMN.fullmatch(column) else None)
        if check is not None and not check[0](value):
            raise SweepError(f"{path}: line {line}: column {column!r}: expected {check[1]}, got {text!r}")
        row[column] = value
    return row


@dataclass(frozen=True)
class _TableText:
    """runs.csv as read: its header, its complete rows and the row a stopped sweep left incomplete."""

    columns: list[str]
    rows: list[tuple[int, list[str]]]     # (line number, cells), every row as long as the header
    incomplete_line: int | None           # the last row, cut short while it was written
    complete_bytes: int                   # the file's length without that row


def _csv_records(path: Path, lines: list[str]) -> list[tuple[int, list[str]]]:
    """(line number, cells) of every non-blank record; a record's line is where it starts."""
    reader = csv.reader(lines)
    records = []
    while True:
        line = reader.line_num + 1
        try:
            cells = next(reader)
        except StopIteration:
            return records
        except csv.Error as e:
            raise SweepError(f"{path}: line {line}: not CSV: {e}") from None
        if cells:
            records.append((line, cells))


def _cut_short(last_cells: list[str], columns: list[str], text: str) -> bool:
    """Each row is appended whole and ends with a line break: a last row without one, or with fewer
    cells than the header, is one the sweep was writing when it was stopped."""
    if len(last_cells) > len(columns):
        return False
    return not text.endswith("\n") or len(last_cells) < len(columns)


def _read_table(path: Path) -> _TableText:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return _TableText([], [], None, 0)
    except OSError as e:
        raise SweepError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise SweepError(f"{path}: line {line}: not UTF-8 text (byte {e.start}): not a table ciddp wrote, "
                         f"or damaged since") from None
    lines = list(io.StringIO(text, newline=""))
    records = _csv_records(path, lines)
    if not records:
        return _TableText([], [], None, len(data))
    (_, columns), rows = records[0], records[1:]
    repeated = next((c for c in columns if columns.count(c) > 1), None)
    if repeated is not None:
        raise SweepError(f"{path}: line 1: the column {repeated!r} appears twice")
    incomplete_line, complete_bytes = None, len(data)
    if rows and _cut_short(rows[-1][1], columns, text):
        incomplete_line = rows.pop()[0]
        start = sum(len(text_line) for text_line in lines[:incomplete_line - 1])
        complete_bytes = len(data) - len(text[start:].encode())
    for line, cells in rows:
        if len(cells) != len(columns):
            raise SweepError(f"{path}: line {line}: {len(cells)} cells, but the header has {len(columns)} columns")
    return _TableText(columns, rows, incomplete_line, complete_bytes)


class RunTable:
    """DIR/runs.csv: one row per finished run, appended and flushed as it finishes.

    Columns are fixed by the first row and widened when a later row brings new ones (the
    file is then rewritten whole, atomically). A last row cut short (the sweep was stopped
    while writing it) is not read, and the next append replaces it."""

    def __init__(self, path: Path):
        self.path = path
        self._read()

    def _read(self) -> _TableText:
        text = _read_table(self.path)
        self.columns: list[str] = text.columns
        self.incomplete_line = text.incomplete_line
        self._complete_bytes = text.complete_bytes
        return text

    def numbered_rows(self) -> list[tuple[int, dict]]:
        """(line number, row) of every complete row; SweepError naming the file, the line and the
        column of a cell that is not what the sweep wrote there."""
        text = self._read()
        missing = [c for c in RECORD_COLUMNS if c not in text.columns]
        if text.columns and missing:
            raise SweepError(f"{self.path}: line 1: no column {missing[0]!r}: not a table of ciddp sweep")
        numbered = [(line, _parse_row(self.path, line, text.columns, cells)) for line, cells in text.rows]
        first_line = {}
        for line, row in numbered:
            if row["run"] in first_line:  # counted twice, it would inflate every rate and interval
                raise SweepError(f"{self.path}: line {line}: run {row['run']} again (first on line "
                                 f"{first_line[row['run']]})")
            first_line[row["run"]] = line
        return numbered

    def rows(self) -> list[dict]:
        return [row for _, row in self.numbered_rows()]

    def append(self, row: dict) -> None:
        self._drop_incomplete_row()
        cells = {k: format_cell(v) for k, v in row.items()}
        new = [k for k in cells if k not in self.columns]
        if new:
            old_rows = self._raw_rows()
            self.columns += new
            tmp = self.path.with_suffix(".csv.tmp")
            with open(tmp, "w", newline="", encoding="utf-8") as f:
                writer = csv.DictWriter(f, self.columns)
                writer.writeheader()
                writer.writerows(old_rows)
            os.replace(tmp, self.path)
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, self.columns).writerow(cells)

    def _drop_incomplete_row(self) -> None:
        # Appended after it, the next row would continue its line: one garbled row for two runs.
        if self.incomplete_line is not None:
            os.truncate(self.path, self._complete_bytes)
            self.incomplete_line = None

    def _raw_rows(self) -> list[dict]:
        """The complete rows as the file has them: every cell a string."""
        text = _read_table(self.path)
        return [dict(zip(text.columns, cells)) for _, cells in text.rows]


def _utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _lasting_reference(scenario: str) -> str:
    """A base scenario as the record keeps it: a name, or an absolute path (a report may be read
    from another directory than the sweep ran in)."""
    return str(Path(scenario).resolve()) if looks_like_path(scenario) else scenario


def scenario_for_here(scenario: str) -> str:
    """A recorded base scenario as `ciddp run` takes it from the current directory."""
    return display_path(Path(scenario)) if looks_like_path(scenario) else scenario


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
        raise SweepError(f"{path}: cannot read: {_one_line(e)}") from None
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


def _write_meta(directory: Path, meta: dict) -> None:
    tmp = directory / f"{META_NAME}.tmp"
    try:
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        os.replace(tmp, directory / META_NAME)
    except OSError as e:
        raise SweepError(f"{directory / META_NAME}: cannot write: {e.strerror or e}") from None


LOCK_NAME = ".lock"  # held (flock) by the sweep running in a directory


@contextlib.contextmanager
def _exclusive(directory: Path):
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
    _write_meta(directory, meta)
    return directory, meta


# ============================================================================= progress
def _duration(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s" if m else f"{s}s"


class SweepProgress:
    """Runs done of total, failures so far and an ETA, on stderr: one line rewritten on a
    terminal, a plain line every `file_interval_s` otherwise."""

    def __init__(self, name: str, total: int, done: int, stream: TextIO = sys.stderr, *,
                 file_interval_s: float = 10.0, clock=time.monotonic):
        self.name, self.total, self.done = name, total, done
        self.stream, self.clock = stream, clock
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.interval_s = 0.25 if self.tty else file_interval_s
        self.started = clock()
        self.finished_here = self.failed = self.errors = 0
        self.last_print = -math.inf

    def line(self) -> str:
        elapsed = self.clock() - self.started
        remaining = self.total - self.done
        eta = _duration(elapsed / self.finished_here * remaining) if self.finished_here else "-"
        return (f"{self.name}: {self.done}/{self.total} runs, {self.failed} failed "
                f"({self.errors} errors), {_duration(elapsed)} elapsed, ETA {eta}")

    def finished(self, row: dict) -> None:
        self.done += 1
        self.finished_here += 1
        self.failed += not row.get("success")
        self.errors += bool(row.get("error"))
        now = self.clock()
        if now - self.last_print >= self.interval_s:
            self.last_print = now
            self._show()

    def close(self) -> None:
        self._show()
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def _show(self) -> None:
        text = self.line()
        self.stream.write(f"\r{text}\x1b[K" if self.tty else f"{text}\n")
        self.stream.flush()


# ============================================================================= the sweep
@dataclass
class SweepResult:
    directory: Path
    total: int                # runs of the sweep
    ran: int                  # runs this call executed
    skipped: int              # runs already in the table (--resume)
    wall_s: float
    interrupted: bool = False


def pending_runs(runs: list[Run], done_rows: list[dict]) -> list[Run]:
    """The runs not yet in the table. Runs are matched by their scenario's hash; k rows with a
    hash stand for the first k runs with it."""
    have = Counter(row.get("scenario_hash") for row in done_rows)
    todo = []
    for run in runs:
        if have[run.hash] > 0:
            have[run.hash] -= 1
        else:
            todo.append(run)
    return todo


def check_recorded_scenarios(sweep: Sweep, runs: list[Run], recorded: list[tuple[int, dict]], table: Path) -> None:
    """Refuse to resume when a recorded run was made from another scenario than the sweep makes for it now
    (the base scenario, or a file it names, was edited since): the table would mix two studies."""
    planned = {run.index: run.hash for run in runs}
    for line, row in recorded:
        now = planned.get(row["run"])
        if now is not None and row["scenario_hash"] != now:
            raise SweepError(f"--resume {table.parent}: run {row['run']} ({table} line {line}) was made from "
                             f"scenario {row['scenario_hash']}, but {sweep.source} now makes {now}: its base "
                             f"scenario {sweep.scenario} (or a scenario it extends, its robot file or its MJCF) "
                             f"changed since, or --seeds gives other seeds; undo that, or run the sweep into a "
                             f"new --out")


def _remove_partial_logs(tasks: list[Task], stream, name: str) -> None:
    """A log of a run still to do is what an attempt cut short left (a killed sweep): the sweep's own,
    of a run with no row; removed so that the run can log again."""
    partial = [t.log_path for t in tasks if t.log_path is not None and os.path.isfile(t.log_path)]
    for path in partial:
        os.remove(path)
    if partial:
        print(f"{name}: removed {len(partial)} partial log(s) of runs cut short, which run again: "
              f"{', '.join(os.path.basename(p) for p in partial)}", file=stream)


def check_writable(directory: Path, meta: dict) -> None:
    """A sweep directory this command cannot write (read-only, another user's): one line before any run
    rather than an OSError after them. Rewrites the record unchanged."""
    _write_meta(directory, meta)
    table = directory / TABLE_NAME
    try:
        if table.exists():
            open(table, "a").close()
    except OSError as e:
        raise SweepError(f"{table}: cannot write: {e.strerror or e}") from None


def _rows(tasks: list[Task], workers: int, ray: str | None, plan: Plan, function, stream) -> tuple[Iterator, str]:
    """The rows of the tasks as they finish, from the backend asked for, and its name."""
    hard_limit = plan.sweep.time_limit_s + HARD_LIMIT_GRACE_S
    if ray is not None:
        return ray_rows(tasks, ray, workers, plan, [t.run for t in tasks], hard_limit, stream), f"ray {ray}"
    if workers == 1:
        return serial_rows(tasks, function), "serial"
    return pool_rows(tasks, workers, function, hard_limit), "pool"


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (`kill PID`) stops the sweep as Ctrl-C does: its finished rows and its session kept."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _record(rows: Iterator[dict], table: RunTable, session: dict, progress: SweepProgress) -> bool:
    """Append each row to the table as it comes; True if Ctrl-C (or SIGTERM) stopped it."""
    interrupted = False
    try:
        for row in rows:
            table.append(row)
            session["runs"] += 1
            progress.finished(row)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with contextlib.suppress(Exception):
            rows.close()   # stops the workers
        progress.close()
    session["interrupted"] = interrupted
    return interrupted


def run_sweep(path: str, *, out: str | None = None, workers: int | None = None, ray: str | None = None,
              resume: bool = False, seeds: int | None = None, stream: TextIO = sys.stderr,
              function: Callable[[Task], dict] = execute) -> SweepResult:
    """`ciddp sweep`: every run of the sweep file not yet in DIR/runs.csv, appended as it finishes.

    workers: local processes (default: all cores; 1 runs in this process); ray: an address or
    LOCAL_RAY to run as Ray tasks instead."""
    began = time.perf_counter()
    if ray is not None:
        ray_source_checkout()
        check_ray_reachable(ray)
    sweep = read_sweep(path, seeds=seeds)
    plan = Plan(sweep)
    runs = plan.runs(stream)
    with contextlib.ExitStack() as held:  # the sweep directory's lock, from when it is known to the end
        if resume:
            directory, meta, todo = _resumed(sweep, out, runs, held, stream)
            if not todo:
                return SweepResult(directory, len(runs), 0, len(runs), time.perf_counter() - began)
        else:
            todo = runs
        if sweep.success:
            check_conditions(sweep, todo[0], stream)
        if not resume:
            directory, meta = prepare_directory(sweep, out, resume=False)
            held.enter_context(_exclusive(directory))
        return _run_todo(sweep, plan, runs, todo, directory, meta, workers or available_cores(), ray, resume,
                         function, stream, began)


def _resumed(sweep: Sweep, out: str | None, runs: list[Run], held: contextlib.ExitStack,
             stream: TextIO) -> tuple[Path, dict, list[Run]]:
    """(directory, record, runs still to do) of a sweep to resume, its directory held; [] when all are in."""
    if out is None:
        raise SweepError("--resume needs --out DIR: the directory of the sweep to continue")
    directory, meta = prepare_directory(sweep, out, resume=True)
    held.enter_context(_exclusive(directory))
    table = RunTable(directory / TABLE_NAME)
    recorded = table.numbered_rows()
    check_recorded_scenarios(sweep, runs, recorded, table.path)
    todo = pending_runs(runs, [row for _, row in recorded])
    if not todo:
        print(f"{sweep.name}: nothing to run: all {len(runs)} runs are in {table.path}", file=stream)
        return directory, meta, todo
    check_writable(directory, meta)
    if table.incomplete_line is not None:
        print(f"{sweep.name}: {table.path}: line {table.incomplete_line} is incomplete (the sweep was stopped "
              f"while writing it): replaced by its run's new row", file=stream)
    return directory, meta, todo


def _run_todo(sweep: Sweep, plan: Plan, runs: list[Run], todo: list[Run], directory: Path, meta: dict,
              workers: int, ray: str | None, resume: bool, function, stream: TextIO, began: float) -> SweepResult:
    """Run the runs still to do, appending their rows to the table and a session to the record."""
    warm = warm_compiled_cache(plan, todo)
    print(f"{sweep.name}: {len(todo)} of {len(runs)} runs to do; {warm['libraries']} compiled planner(s) "
          f"ready ({warm['builds']} builds, {warm['seconds']:.1f} s); results in {directory / TABLE_NAME}",
          file=stream)
    logs = (directory / "logs").resolve()
    tasks = [Task(run, sweep.success, str(logs / f"run-{run.index:05d}.rrd") if sweep.keep_logs != "none" else None,
                  sweep.keep_logs, sweep.time_limit_s) for run in todo]
    if resume:
        _remove_partial_logs(tasks, stream, sweep.name)
    rows, backend = _rows(tasks, workers, ray, plan, function, stream)
    session = {"started": _utc_now(), "backend": backend, "workers": workers, "runs": 0, "wall_s": None}
    meta["sessions"].append(session)
    progress = SweepProgress(sweep.name, len(runs), len(runs) - len(todo), stream)
    try:
        with _terminate_as_interrupt():
            interrupted = _record(rows, RunTable(directory / TABLE_NAME), session, progress)
    finally:
        session.update(wall_s=time.perf_counter() - began, finished=_utc_now())
        _write_meta(directory, meta)
    if interrupted:
        print(f"{sweep.name}: interrupted: {progress.done} of {len(runs)} runs in {directory / TABLE_NAME}; "
              f"continue with --resume --out {directory}", file=stream)
    return SweepResult(directory, len(runs), session["runs"], len(runs) - len(todo), session["wall_s"], interrupted)


# ============================================================================= benchmark
def available_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished, waited-for children (the pool's workers)."""
    import resource
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def bench_throughput(runs: int = 100, workers: int = 2, single: int = 5, scenario: str = "hop_in_place",
                     stream: TextIO = sys.stderr) -> dict:
    """The sweep's overhead: `runs` runs of `scenario` on `workers` processes against
    runs x (one run's wall time, alone in this process) / workers. The target: ratio <= 1.3.

    The same in CPU time (the sweep's: this process and its workers; one run's alone) is
    reported beside it: on a machine shared with other work, the wall-clock ratio also measures
    how many cores the others took (the load averages say how busy it was)."""
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="ciddp-sweep-bench-") as tmp:
        sweep_file = Path(tmp) / "throughput.toml"
        sweep_file.write_text(f'scenario = {json.dumps(scenario)}\nseeds = {runs}\n')
        plan = Plan(read_sweep(sweep_file))
        alone_wall, alone_cpu = [], []
        # The same runs the sweep makes, one at a time in this process; the first (untimed) one
        # fills the compiled-code cache.
        for run in plan.runs()[:single + 1]:
            task = Task(run, (), None, "none", DEFAULT_TIME_LIMIT_S)
            wall, cpu = time.perf_counter(), time.process_time()
            execute(task)
            alone_wall.append(time.perf_counter() - wall)
            alone_cpu.append(time.process_time() - cpu)
        alone_wall, alone_cpu = alone_wall[1:], alone_cpu[1:]
        cpu_before = _cpu_seconds()
        result = run_sweep(str(sweep_file), out=str(Path(tmp) / "out"), workers=workers, stream=stream)
        sweep_cpu = _cpu_seconds() - cpu_before
        rows = RunTable(result.directory / TABLE_NAME).rows()
    one, one_cpu = statistics.median(alone_wall), statistics.median(alone_cpu)
    ideal = runs * one / workers
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "scenario": scenario, "runs": runs,
            "workers": workers,
            "one_run_alone_s": {"median": one, "min": min(alone_wall), "max": max(alone_wall), "n": single},
            "sweep_wall_s": result.wall_s, "ideal_s": ideal, "ratio": result.wall_s / ideal, "bar": 1.3,
            "one_run_alone_cpu_s": one_cpu, "sweep_cpu_s": sweep_cpu, "cpu_ratio": sweep_cpu / (runs * one_cpu),
            "run_wall_s_in_sweep_median": statistics.median(r["wall_s"] for r in rows),
            "errors": sum(bool(r.get("error")) for r in rows),
            "load_average_1min": {"before": load_before[0], "after": os.getloadavg()[0]}}
