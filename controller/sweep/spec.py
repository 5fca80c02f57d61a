"""Reading a sweep file: ``runs/sweeps/*.toml`` parsed and checked into a :class:`Sweep`
(SweepError naming the file and the key of any problem). The format is in
:mod:`ciddp.controller.sweep`'s docstring."""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ciddp.controller.conditions import Condition, ConditionError
from ciddp.controller.scenario import SWEEPS_DIR, display_path, is_scenario_path
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.typed_toml import toml_type

KEEP_LOGS = ("none", "failures", "all")
RANDOM_KINDS = ("uniform", "log_uniform", "integers", "choice")
GRID_KIND = "values"
DEFAULT_TIME_LIMIT_S = 600.0
DRAW_DIGITS = 4                 # significant digits of a random draw


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*((\.[A-Za-z_][A-Za-z0-9_]*)|(\[\d+\]))*")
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
    if not is_scenario_path(text):
        return text
    return display_path((sweep_path.parent / text).resolve())


def _dotted_keys(table: dict, prefix: str = "") -> list[str]:
    """{"model": {"rho": 0}, "duration": 1} -> ["model.rho", "duration"] (a TOML table's keys, dotted)."""
    keys = []
    for k, v in table.items():
        keys += _dotted_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}"]
    return keys


def sweep_path(name_or_path: str) -> Path:
    """The shipped runs/sweeps/<name>.toml for a bare name (as `ciddp run NAME` finds a scenario);
    the path itself otherwise."""
    return Path(name_or_path) if is_scenario_path(name_or_path) else SWEEPS_DIR / f"{name_or_path}.toml"


def shipped_sweeps() -> list[str]:
    """The names of the sweep files that come with ciddp."""
    return sorted(p.stem for p in SWEEPS_DIR.glob("*.toml"))


def read_sweep(path: str | os.PathLike, *, seeds: int | None = None) -> Sweep:
    """Parse and check a sweep file (SweepError on any problem). `seeds`: --seeds N, replaces the file's."""
    source, path = str(path), sweep_path(str(path))
    reader = _Reader(source)
    if not path.is_file():
        shipped = ", ".join(shipped_sweeps())
        raise SweepError(f"{source}: no such file" if is_scenario_path(source)
                         else f"{source}: no such sweep file, nor a shipped sweep of that name ({shipped})")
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
