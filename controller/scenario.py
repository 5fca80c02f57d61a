"""Scenarios: runs/*.toml -> a validated, typed, frozen :class:`Scenario`.

A scenario file has a few top-level keys and one table per component; the
keys of each table are exactly the field names of that component's settings
dataclass (DESIGN.md, Conventions)::

    name = "hop_in_place"          # optional, default: the file's stem
    description = "..."            # optional
    robot = "hopper"               # "hopper" | "cartpole"            (required)
    duration = 3.0                 # s, > 0                           (required)
    seed = 0                       # int >= 0, seeds every random perturbation
    initial_state = [...]          # nx numbers                       (required)
    start_noise = [...]            # nx amplitudes >= 0: start + U(-a, a), seeded
    [model]     planner.model.ModelSettings
    [ddp]       planner.ddp.DDPSettings
    [cost]      planner.cost.CostWeights           (state, control required)
    [mpc]       controller.mpc.MPCSettings
    [reference] controller.reference.ReferenceSettings   (target required)
    [plant]     controller.plant.PlantSettings, pushes as [[plant.pushes]]

Every key is checked against the dataclass's type hints (int is accepted
for float, bool never for a number, lists have the robot's length), then
against its range; any problem is a :class:`ScenarioError` whose message is
one line naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from controller.mpc import MPCSettings
from controller.plant import PlantSettings
from controller.reference import ReferenceSettings
from planner import cartpole, hopper
from planner.cost import CostWeights
from planner.ddp import DDPSettings
from planner.model import INTEGRATORS, ModelSettings

REPO_ROOT = Path(__file__).resolve().parent.parent
RUNS_DIR = REPO_ROOT / "runs"


class ScenarioError(ValueError):
    """A scenario the user wrote is wrong. The message is one line: 'file: key: problem'."""


@dataclass(frozen=True)
class RobotSpec:
    """What the scenario and the summary need to know about a robot."""

    nq: int
    nu: int
    state_names: tuple[str, ...]
    u_max: tuple[float, ...]

    @property
    def nx(self) -> int:
        return 2 * self.nq


ROBOTS: dict[str, RobotSpec] = {
    "hopper": RobotSpec(hopper.NQ, hopper.NU, hopper.STATE_NAMES,
                        tuple(float(v) for v in hopper.HopperParams().u_max)),
    "cartpole": RobotSpec(cartpole.NQ, cartpole.NU, cartpole.STATE_NAMES,
                          tuple(float(v) for v in cartpole.CartPoleParams().u_max)),
}


def robot_spec(robot: str) -> RobotSpec:
    return ROBOTS[robot]


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One closed-loop experiment, fully resolved (every default filled in)."""

    name: str
    description: str = ""
    robot: str
    duration: float
    seed: int = 0
    initial_state: tuple[float, ...]
    start_noise: tuple[float, ...] = ()   # the loader always fills nx zeros when absent
    model: ModelSettings
    ddp: DDPSettings
    cost: CostWeights
    mpc: MPCSettings
    reference: ReferenceSettings
    plant: PlantSettings
    # Where it came from; not part of the scenario's content, so not compared.
    source: str = field(default="<memory>", compare=False)

    @property
    def nx(self) -> int:
        return ROBOTS[self.robot].nx

    @property
    def nu(self) -> int:
        return ROBOTS[self.robot].nu


# ----------------------------------------------------------------------------- schema tables
# Keys are dotted paths; list elements and pushes share their list's entry.

# Fields whose dataclass default is a placeholder, not a usable value.
REQUIRED = {"robot", "duration", "initial_state", "reference.target"}

# Defaults that differ per robot (the rest come from the dataclasses).
ROBOT_DEFAULTS: dict[str, dict[str, Any]] = {
    "hopper": {"mpc.horizon": 50, "mpc.rate_hz": 200.0},
    "cartpole": {"model.dt": 0.01, "mpc.horizon": 100, "mpc.rate_hz": 100.0},
}

ENUMS: dict[str, tuple[str, ...]] = {
    "robot": tuple(ROBOTS),
    "model.integrator": INTEGRATORS,
    "mpc.latency": ("none", "fixed", "measured"),
    "reference.kind": ("constant", "step", "velocity"),
    "plant.kind": ("mujoco", "model"),
}

# Variable-length lists: their length, as an attribute of RobotSpec.
LENGTHS: dict[str, str] = {
    "initial_state": "nx", "start_noise": "nx",
    "cost.state": "nx", "cost.control": "nu", "cost.terminal": "nx",
    "cost.state_lower": "nx", "cost.state_upper": "nx",
    "reference.target": "nx", "reference.initial": "nx", "reference.velocity": "nq",
    "plant.actuator_noise": "nu",
}

# Soft bounds may be written as +-inf ("no bound"); every other number must be finite.
INFINITE_OK = {"cost.state_lower", "cost.state_upper"}


def _positive(v): return v > 0
def _non_negative(v): return v >= 0
def _at_least_one(v): return v >= 1
def _open_unit(v): return 0 < v < 1
def _half_open_unit(v): return 0 < v <= 1
def _above_one(v): return v > 1


RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "duration": (_positive, "> 0"),
    "seed": (_non_negative, ">= 0"),
    "start_noise": (_non_negative, ">= 0"),
    "model.dt": (_positive, "> 0"),
    "model.rho": (_non_negative, ">= 0"),
    "model.rho_sep": (_non_negative, ">= 0"),
    "ddp.max_iter": (_at_least_one, ">= 1"),
    "ddp.tolerance": (_non_negative, ">= 0"),
    "ddp.armijo_gamma": (_open_unit, "in (0, 1)"),
    "ddp.n_alphas": (_at_least_one, ">= 1"),
    "ddp.min_alpha": (_half_open_unit, "in (0, 1]"),
    "ddp.reg_init": (_non_negative, ">= 0"),
    "ddp.reg_min": (_non_negative, ">= 0"),
    "ddp.reg_max": (_positive, "> 0"),
    "ddp.reg_factor": (_above_one, "> 1"),
    "ddp.boxqp_iterations": (_at_least_one, ">= 1"),
    "cost.state": (_non_negative, ">= 0"),
    "cost.terminal": (_non_negative, ">= 0"),
    "cost.control": (_positive, "> 0 (R must be positive definite)"),
    "cost.range_weight": (_non_negative, ">= 0"),
    "mpc.horizon": (_at_least_one, ">= 1"),
    "mpc.rate_hz": (_positive, "> 0"),
    "mpc.max_iter_per_update": (_at_least_one, ">= 1"),
    "mpc.startup_max_iter": (_at_least_one, ">= 1"),
    "mpc.latency_s": (_non_negative, ">= 0"),
    "reference.step_time": (_non_negative, ">= 0"),
    "plant.dt": (_positive, "> 0"),
    "plant.actuator_noise": (_non_negative, ">= 0"),
    "plant.mass_scale": (_positive, "> 0"),
    "plant.friction": (_non_negative, ">= 0"),
    "plant.latency_steps": (_non_negative, ">= 0"),
    "plant.pushes.time": (_non_negative, ">= 0"),
}

# Not keys of the file: set by the loader.
NOT_KEYS = {"source"}


# ----------------------------------------------------------------------------- conversion
class _Invalid(Exception):
    """A problem at one key; turned into a ScenarioError once the file name is known."""

    def __init__(self, key: str, problem: str):
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def _schema_key(key: str) -> str:
    """'plant.pushes[1].time' -> 'plant.pushes.time'; 'cost.state[2]' -> 'cost.state'."""
    return re.sub(r"\[\d+\]", "", key)


def _toml_type(value: Any) -> str:
    if value is None:  # only from a dict (JSON null); TOML has no null
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return f"a string {value!r}"
    if isinstance(value, (list, tuple)):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


class _Context:
    """The robot's dimensions and defaults while one scenario is being converted."""

    def __init__(self, robot: str):
        self.spec = ROBOTS[robot]
        self.defaults = ROBOT_DEFAULTS[robot]

    def length(self, key: str) -> int | None:
        attribute = LENGTHS.get(_schema_key(key))
        return None if attribute is None else getattr(self.spec, attribute)


def _check_range(value, key: str) -> None:
    rule = RANGES.get(_schema_key(key))
    if rule is not None and not rule[0](value):
        raise _Invalid(key, f"must be {rule[1]}, got {value!r}")


def _to_number(value, key: str, kind: type):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Invalid(key, f"expected {'an integer' if kind is int else 'a number'}, got {_toml_type(value)}")
    if kind is int:
        if not isinstance(value, int):
            raise _Invalid(key, f"expected an integer, got {_toml_type(value)} {value!r}")
        number = int(value)
    else:
        number = float(value)
        if math.isnan(number) or (math.isinf(number) and _schema_key(key) not in INFINITE_OK):
            raise _Invalid(key, f"expected a finite number, got {value!r}")
    _check_range(number, key)
    return number


def _to_string(value, key: str) -> str:
    if not isinstance(value, str):
        raise _Invalid(key, f"expected a string, got {_toml_type(value)}")
    allowed = ENUMS.get(_schema_key(key))
    if allowed is not None and value not in allowed:
        raise _Invalid(key, f"expected one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def _to_tuple(value, key: str, args: tuple, ctx: _Context) -> tuple:
    if args[-1] is Ellipsis:  # tuple[X, ...]: the robot's length if the schema has one
        element, n = args[0], ctx.length(key)
    else:                     # tuple[X, X]: fixed length
        element, n = args[0], len(args)
    noun = "numbers" if element in (int, float) else "entries"
    if not isinstance(value, (list, tuple)):
        raise _Invalid(key, f"expected an array of {n or 'any number of'} {noun}, got {_toml_type(value)}")
    if n is not None and len(value) != n:
        raise _Invalid(key, f"expected {n} {noun}, got {len(value)}")
    # An element's range is its list's range ("cost.state[2]" uses "cost.state").
    return tuple(_convert(v, element, f"{key}[{i}]", ctx) for i, v in enumerate(value))


def _convert(value, hint, key: str, ctx: _Context):
    """The value at `key` as the type `hint` says, or _Invalid."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):  # "X | None": None means absent
        if value is None:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _convert(value, hint, key, ctx)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, key, ctx)
    if origin is tuple:
        return _to_tuple(value, key, args, ctx)
    if hint in (int, float):
        return _to_number(value, key, hint)
    if hint is str:
        return _to_string(value, key)
    if hint is bool:
        if not isinstance(value, bool):
            raise _Invalid(key, f"expected true or false, got {_toml_type(value)}")
        return value
    raise TypeError(f"scenario schema: no conversion for {hint!r} at {key}")  # a program bug


def _build(cls, raw, key: str, ctx: _Context):
    """An instance of the settings dataclass `cls` from the table `raw` at `key`."""
    if not isinstance(raw, dict):
        raise _Invalid(key, f"expected a table, got {_toml_type(raw)}")
    prefix = f"{key}." if key else ""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in NOT_KEYS]
    for name in raw:
        if name not in names:
            raise _Invalid(prefix + str(name), f"unknown key (known: {', '.join(names)})")
    values = {}
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if f.name in NOT_KEYS:
            continue
        if f.name in raw:
            values[f.name] = _convert(raw[f.name], hints[f.name], path, ctx)
        elif path in REQUIRED:
            raise _Invalid(path, "missing required key")
        elif _schema_key(path) in ctx.defaults:
            values[f.name] = ctx.defaults[_schema_key(path)]
        elif dataclasses.is_dataclass(hints[f.name]):
            values[f.name] = _build(hints[f.name], {}, path, ctx)  # an absent table: all defaults
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _Invalid(path, "missing required key")
    return cls(**values)


# ----------------------------------------------------------------------------- cross-field checks
def _check_mpc_period(s: Scenario) -> None:
    # The loop applies a policy for a whole number of plant steps between updates.
    steps = 1.0 / (s.mpc.rate_hz * s.plant.dt)
    if round(steps) < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise _Invalid("mpc.rate_hz", f"the MPC period 1/{s.mpc.rate_hz:g} s must be a whole number "
                                      f"of plant steps (plant.dt = {s.plant.dt:g} s), got {steps:.6g}")


def _check_cost(s: Scenario) -> None:
    c = s.cost
    if c.state_lower is not None and c.state_upper is not None:
        for i, (lo, hi) in enumerate(zip(c.state_lower, c.state_upper)):
            if lo > hi:
                raise _Invalid(f"cost.state_lower[{i}]", f"must be <= cost.state_upper[{i}], got {lo!r} > {hi!r}")
    try:  # the cost's own rules, as a backstop to the ones above
        c.check(s.nx, s.nu)
    except ValueError as e:
        raise _Invalid("cost", str(e)) from None


def _check_reference(s: Scenario) -> None:
    r = s.reference
    if r.kind == "velocity" and r.velocity is None:
        raise _Invalid("reference.velocity", 'missing required key (kind = "velocity")')
    if r.kind != "velocity" and r.velocity is not None:
        raise _Invalid("reference.velocity", f'only used with kind = "velocity", not {r.kind!r}')
    if r.kind != "step" and r.initial is not None:
        raise _Invalid("reference.initial", f'only used with kind = "step", not {r.kind!r}')
    if r.kind != "step" and r.step_time != 0:
        raise _Invalid("reference.step_time", f'only used with kind = "step", not {r.kind!r}')


def _check_initial_state(s: Scenario) -> None:
    # A hopper started outside its joint range or with its foot in the ground
    # makes the plant explode on its first step: say so here instead.
    if s.robot != "hopper":
        return
    p = hopper.HopperParams()
    x, z, theta, r = s.initial_state[:4]
    if abs(theta) > p.theta_max:
        raise _Invalid("initial_state[2]", f"theta must be within +-{p.theta_max} rad, got {theta!r}")
    if not p.r_min <= r <= p.r_max:
        raise _Invalid("initial_state[3]", f"r must be in [{p.r_min}, {p.r_max}] m, got {r!r}")
    foot_height = z - r * math.cos(theta)
    if foot_height < -1e-9:
        raise _Invalid("initial_state", f"the foot starts {-foot_height:.3g} m below the ground "
                                        f"(z - r cos theta = {foot_height:.3g})")


def _check_ddp(s: Scenario) -> None:
    if s.ddp.reg_min > s.ddp.reg_max:
        raise _Invalid("ddp.reg_min", f"must be <= ddp.reg_max, got {s.ddp.reg_min!r} > {s.ddp.reg_max!r}")
    if s.ddp.reg_init > s.ddp.reg_max:
        raise _Invalid("ddp.reg_init", f"must be <= ddp.reg_max, got {s.ddp.reg_init!r} > {s.ddp.reg_max!r}")


def _check_mpc_latency(s: Scenario) -> None:
    if s.mpc.latency != "fixed" and s.mpc.latency_s != 0:
        raise _Invalid("mpc.latency_s", f'only used with latency = "fixed", not {s.mpc.latency!r}')


CROSS_CHECKS = (_check_mpc_period, _check_cost, _check_reference, _check_ddp, _check_mpc_latency,
                _check_initial_state)


# ----------------------------------------------------------------------------- building
def _resolve(s: Scenario) -> Scenario:
    """Fill the defaults that depend on other fields, so the scenario reads explicitly."""
    if s.cost.terminal is None:  # CostWeights: None means "the same as state"
        s = dataclasses.replace(s, cost=dataclasses.replace(s.cost, terminal=s.cost.state))
    return s


def _scenario_from_raw(raw: dict, source: str, overridden: frozenset = frozenset()) -> Scenario:
    try:
        if "robot" not in raw:
            raise _Invalid("robot", "missing required key")
        ctx = _Context(_to_string(raw["robot"], "robot"))
        raw = dict(raw)
        raw.setdefault("start_noise", [0.0] * ctx.spec.nx)
        scenario = _resolve(dataclasses.replace(_build(Scenario, raw, "", ctx), source=source))
        for check in CROSS_CHECKS:
            check(scenario)
        return scenario
    except _Invalid as e:
        key = _schema_key(e.key)
        from_set = any(key == k or key.startswith(k + ".") for k in overridden)
        raise ScenarioError(f"{source}: {e.key}: {e.problem}{' (from --set)' if from_set else ''}") from None


def scenario_from_dict(d: dict, source: str = "<log>") -> Scenario:
    """The scenario a :func:`scenario_to_dict` dict (e.g. from a log) describes, with the same checks."""
    if not isinstance(d, dict):
        raise ScenarioError(f"{source}: expected a table of scenario keys, got {_toml_type(d)}")
    return _scenario_from_raw(d, source)


def _plain(value):
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name not in NOT_KEYS and getattr(value, f.name) is not None}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def scenario_to_dict(s: Scenario) -> dict:
    """Every field, resolved, as plain dicts/lists/numbers/strings (None fields left out).

    JSON- and TOML-able; :func:`scenario_from_dict` rebuilds an equal Scenario.
    """
    return _plain(s)


# ----------------------------------------------------------------------------- files and overrides
def _display(path: Path) -> str:
    """A path as the user will recognise it: relative to the cwd when inside it."""
    try:
        rel = os.path.relpath(path)
    except ValueError:  # another drive (Windows)
        return str(path)
    return str(path) if rel.startswith("..") else rel


def _looks_like_path(name_or_path: str) -> bool:
    return name_or_path.endswith(".toml") or "/" in name_or_path or os.sep in name_or_path


def scenario_path(name_or_path: str) -> Path:
    """runs/<name>.toml for a bare name; the path itself otherwise."""
    if _looks_like_path(name_or_path):
        return Path(name_or_path)
    return RUNS_DIR / f"{name_or_path}.toml"


def _read_toml(name_or_path: str) -> tuple[dict, str]:
    path = scenario_path(name_or_path)
    source = name_or_path if _looks_like_path(name_or_path) else _display(path)
    if not path.is_file():
        if _looks_like_path(name_or_path):
            raise ScenarioError(f"{source}: no such file")
        known = ", ".join(name for name, _ in list_scenarios()) or "none"
        raise ScenarioError(f"no scenario named {name_or_path!r} ({source} not found; known: {known})")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f), source
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{source}: TOML syntax error: {e}") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{source}: not UTF-8 text: {e.reason} at byte {e.start}") from None
    except OSError as e:
        raise ScenarioError(f"{source}: cannot read: {e.strerror or e}") from None


_BARE_WORD = re.compile(r"^[A-Za-z_][A-Za-z0-9_./-]*$")


def parse_override(text: str, source: str = "--set") -> tuple[str, Any]:
    """'cost.range_weight=10' -> ('cost.range_weight', 10). Values are TOML values;
    a bare word is a string, so `--set plant.kind=model` needs no shell quoting."""
    key, sep, value_text = text.partition("=")
    key, value_text = key.strip(), value_text.strip()
    if not sep or not key:
        raise ScenarioError(f"{source} {text!r}: expected key=value")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)?", key):
        raise ScenarioError(f"{source} {text!r}: expected a key like duration or cost.range_weight")
    try:
        value = tomllib.loads(f"value = {value_text}")["value"]
    except tomllib.TOMLDecodeError as e:
        if not _BARE_WORD.match(value_text):
            raise ScenarioError(f"{source} {key}: not a TOML value: {value_text!r} ({e})") from None
        value = value_text
    return key, value


def apply_override(raw: dict, key: str, value: Any, source: str) -> None:
    """Set the dotted `key` of the raw scenario table `raw` to `value` (in place)."""
    parts = key.split(".")
    table = raw
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"{source}: {part}: expected a table, got {_toml_type(table)} (from --set)")
    table[parts[-1]] = value


def load_scenario(name_or_path: str, *, overrides: list[str] | tuple[str, ...] = (),
                  plant: str | None = None, duration: float | None = None,
                  seed: int | None = None) -> Scenario:
    """Read, override and validate a scenario; raise ScenarioError on any problem.

    `name_or_path`: a bare name (runs/<name>.toml beside this package) or a path.
    `overrides`: 'key=value' strings with dotted keys, applied in order;
    `plant`, `duration`, `seed` (the CLI's flags) are applied after them.
    """
    raw, source = _read_toml(name_or_path)
    raw.setdefault("name", scenario_path(name_or_path).stem)
    changes = [parse_override(text) for text in overrides]
    changes += [(k, v) for k, v in (("plant.kind", plant), ("duration", duration), ("seed", seed))
                if v is not None]
    for key, value in changes:
        apply_override(raw, key, value, source)
    return _scenario_from_raw(raw, source, frozenset(k for k, _ in changes))


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every runs/*.toml, by name. Only reads the descriptions."""
    result = []
    for path in sorted(RUNS_DIR.glob("*.toml")):
        try:
            with open(path, "rb") as f:
                description = str(tomllib.load(f).get("description", ""))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            description = f"(unreadable: {e})".replace("\n", " ")
        result.append((path.stem, description))
    return result
