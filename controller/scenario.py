"""Scenarios: runs/*.toml -> a validated, typed, frozen :class:`Scenario`.

A scenario file has a few top-level keys and one table per component; the
keys of each table are exactly the field names of that component's settings
dataclass (docs/design.md, Conventions)::

    extends = "hop_in_place"       # optional: start from another scenario (name or path)
    name = "hop_in_place"          # optional, default: the file's stem
    description = "..."            # optional
    robot = "<name>"               # a registered robot, or a robot file's path  (required)
    duration = 3.0                 # s, > 0                                     (required)
    seed = 0                       # int >= 0, seeds every random perturbation
    initial_state = [...]          # nx numbers; default: the robot's standing state
    start_noise = [...]            # nx amplitudes >= 0: start + U(-a, a), seeded
    [model]     planner.model.ModelSettings
    [ddp]       planner.ddp.DDPSettings
    [cost]      planner.cost.CostWeights           (state, control required)
    [mpc]       controller.mpc.MPCSettings
    [reference] controller.reference.ReferenceSettings   (target required)
    [plant]     controller.plant.PlantSettings, pushes as [[plant.pushes]]

Every key is checked against the dataclass's type hints (int is accepted for
float, bool never for a number, lists have the robot's length), then against
the rule on its field (planner.settings); any problem is a
:class:`ScenarioError` whose message is one line naming the file and the key.
Defaults come from the dataclasses, except those the robot file overrides
(``Robot.scenario_defaults``); the robot's joint limits are the default soft
state ranges. A scenario that ``extends`` another inherits every key it does
not set (tables merge key by key; arrays, like ``plant.pushes``, are replaced).

The conversion itself (type hints, rules, unknown and missing keys, merging, dotted keys) is
generic, in :mod:`ciddp.controller.typed_toml`; this module is what is particular to a scenario: its
schema (the Scenario dataclass, its required keys), the robot's part of it (lengths nx, nq, nu
and the robot file's defaults), the checks across fields, its files (runs/, paths relative to
the file, ``extends``) and ``--set``.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import importlib.resources
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ciddp.controller.mpc import MPCSettings
from ciddp.controller.plant import PlantSettings
from ciddp.controller.reference import ReferenceSettings
from ciddp.controller.typed_toml import (Invalid, Schema, build, merged, schema_key, schema_keys, set_dotted, to_string,
                                   toml_type)
from ciddp.planner import robots
from ciddp.planner.cost import NO_BOUND, CostWeights
from ciddp.planner.ddp import DDPSettings
from ciddp.planner.model import ModelSettings, robot_fingerprint
from ciddp.planner.robot import Robot
from ciddp.planner.settings import compile_key, compile_time, length_of, run_time

# The package's root (the repository's root in a checkout, site-packages/ciddp from a wheel) and
# its data package of scenarios, with the shipped sweep files in sweeps/.
REPO_ROOT = Path(str(importlib.resources.files("ciddp"))).resolve()
RUNS_DIR = Path(str(importlib.resources.files("ciddp.runs"))).resolve()
SWEEPS_DIR = RUNS_DIR / "sweeps"
MAX_EXTENDS_DEPTH = 16


class ScenarioError(ValueError):
    """A scenario the user wrote is wrong. The message is one line: 'file: key: problem'."""


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One closed-loop experiment, fully resolved (every default filled in).

    Compile-time or run-time as planner.settings marks them: the tables model, ddp, cost, mpc
    and reference mark their own fields; build_identity() is what decides the planner's build."""

    name: str = run_time()                 # run-time
    description: str = run_time("")        # run-time
    # compile-time: a registered name, or the absolute path of a robot file (build_identity
    # takes the robot's content, planner.model.robot_fingerprint, beside it)
    robot: str = compile_time()
    duration: float = run_time(rule="> 0")                          # run-time
    seed: int = run_time(0, ">= 0")                                 # run-time
    initial_state: tuple[float, ...] = run_time(length="nx")        # run-time
    start_noise: tuple[float, ...] = run_time((), ">= 0", length="nx")  # run-time
    model: ModelSettings
    ddp: DDPSettings
    cost: CostWeights
    mpc: MPCSettings
    reference: ReferenceSettings
    # run-time for the planner, which never reads it (the MuJoCo plant's own compiled step
    # depends on the robot alone); PlantSettings' fields are not marked one by one
    plant: PlantSettings = run_time()
    # Where it came from; not part of the scenario's content, so not compared.
    source: str = run_time("<memory>", compare=False)

    @property
    def robot_spec(self) -> Robot:
        """The Robot this scenario drives (loaded once per process)."""
        return robots.load(self.robot)

    @property
    def nx(self) -> int:
        return self.robot_spec.nx

    @property
    def nu(self) -> int:
        return self.robot_spec.nu


def build_identity(scenario: Scenario) -> tuple:
    """What decides a scenario's compiled planner, hashable: the robot's content
    (planner.model.robot_fingerprint) and every compile-time setting of the scenario
    (planner.settings.compile_key: model.dt and integrator, mpc.horizon, the solver's
    compiled choices, which states have soft bounds). Scenarios with equal identities share
    one build; run-time values (rho, the weights, the plant, the seed ...) are not in it.
    Nothing is built or generated (a few ms per robot, once per process), so a sweep can
    tell the distinct builds it needs from its runs' scenarios alone. The build environment
    (compiled.build_environment) is not in it either: it is one per process."""
    key = tuple(part for part in compile_key(scenario) if part[0] != "robot")  # its content instead
    return (robot_fingerprint(scenario.robot_spec), key)


def distinct_builds(scenarios) -> list[Scenario]:
    """One scenario for each distinct planner build among `scenarios` (the first of each, in
    their order), by build_identity: building these builds every compiled planner the others
    need (e.g. a sweep's runs, before its workers start). Nothing is built here."""
    first: dict[tuple, Scenario] = {}
    for scenario in scenarios:
        first.setdefault(build_identity(scenario), scenario)
    return list(first.values())


# ----------------------------------------------------------------------------- schema
# Fields whose dataclass default is a placeholder, not a usable value.
REQUIRED = frozenset({"robot", "duration", "reference.target"})
# Not keys of the file: set by the loader.
NOT_KEYS = frozenset({"source"})


# ----------------------------------------------------------------------------- the robot's part of the schema
class _Context(Schema):
    """The robot's dimensions and defaults while one scenario is being converted."""

    def __init__(self, robot: Robot):
        self.robot = robot
        keys = schema_keys(Scenario, skip=NOT_KEYS)
        unknown = sorted(set(robot.scenario_defaults) - keys)
        if unknown:
            close = difflib.get_close_matches(str(unknown[0]), keys, n=1)
            raise Invalid("robot", f"{robot.file or robot.name}: scenario_defaults: {unknown[0]!r} is not a "
                                   f"scenario key{f' (did you mean {close[0]!r}?)' if close else ''}")
        super().__init__(REQUIRED, NOT_KEYS, robot.scenario_defaults)
        self.defaults.setdefault("initial_state", tuple(float(v) for v in robot.standing))
        self.defaults.setdefault("start_noise", (0.0,) * robot.nx)

    def default(self, key: str, hint, field_):
        """The robot's default for `key`, converted; a bad one is blamed on the robot file."""
        try:
            return super().default(key, hint, field_)
        except Invalid as e:
            if schema_key(key) not in self.robot.scenario_defaults:
                raise
            raise Invalid(e.key, f"{e.problem} (the default of the robot file "
                                 f"{self.robot.file or self.robot.name}, scenario_defaults)") from None

    def length(self, field_: dataclasses.Field) -> int | None:
        attribute = length_of(field_)
        return None if attribute is None else {"nx": self.robot.nx, "nq": self.robot.nq,
                                                "nu": self.robot.nu}[attribute]


# ----------------------------------------------------------------------------- cross-field checks
def _check_mpc_period(s: Scenario) -> None:
    # The loop applies a policy for a whole number of plant steps between updates.
    steps = 1.0 / (s.mpc.rate_hz * s.plant.dt)
    if round(steps) < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise Invalid("mpc.rate_hz", f"the MPC period 1/{s.mpc.rate_hz:g} s must be a whole number "
                                     f"of plant steps (plant.dt = {s.plant.dt:g} s), got {steps:.6g}")


def _check_cost(s: Scenario) -> None:
    c = s.cost
    if c.state_lower is not None and c.state_upper is not None:
        for i, (lo, hi) in enumerate(zip(c.state_lower, c.state_upper)):
            if lo > hi:
                raise Invalid(f"cost.state_lower[{i}]", f"must be <= cost.state_upper[{i}], got {lo!r} > {hi!r}")
    if c.rocking and s.robot_spec.pitch is None:
        raise Invalid("cost.pitch_rate_weight", f"the pitch-rate term needs a robot with a pitch joint; "
                                                 f"{s.robot_spec.name} has none")
    _check_contact_groups(s, "cost.height_pairs", c.height_pairs, size=2)
    _check_contact_groups(s, "cost.clearance_contacts", [c.clearance_contacts] if c.clearance_contacts else [])
    _check_contact_groups(s, "cost.support_groups", c.support_groups)
    _check_contact_groups(s, "cost.placement_contacts", [c.placement_contacts] if c.placement_contacts else [])
    _check_contact_groups(s, "cost.slip_contacts", [c.slip_contacts] if c.slip_contacts else [])
    if c.support_groups and len(c.support_groups) != 2:
        raise Invalid("cost.support_groups", f"two groups of contacts, got {len(c.support_groups)}")
    if len({n for g in c.support_groups for n in g}) != sum(len(g) for g in c.support_groups):
        raise Invalid("cost.support_groups", "a contact is in both groups (or twice in one)")
    try:  # the cost's own rules, as a backstop to the ones above
        c.check(s.nx, s.nu)
    except ValueError as e:
        raise Invalid("cost", str(e)) from None


def _check_contact_groups(s: Scenario, key: str, groups, size: int | None = None) -> None:
    """Each group a list of the robot's contact names, distinct within it (of `size` names, if given)."""
    contacts = [k.name for k in s.robot_spec.contacts]
    for i, group in enumerate(groups):
        for name in group:
            if name not in contacts:
                raise Invalid(f"{key}[{i}]", f"unknown contact {name!r} (robot {s.robot_spec.name} "
                                             f"has {', '.join(contacts) or 'none'})")
        if not group or len(set(group)) != len(group) or (size is not None and len(group) != size):
            wanted = f"{size} different contacts" if size else "different contacts, at least one"
            raise Invalid(f"{key}[{i}]", f"{wanted}, got {list(group)}")


def _check_reference(s: Scenario) -> None:
    r = s.reference
    if r.kind == "velocity" and r.velocity is None:
        raise Invalid("reference.velocity", 'missing required key (kind = "velocity")')
    if r.kind != "velocity" and r.velocity is not None:
        raise Invalid("reference.velocity", f'only used with kind = "velocity", not {r.kind!r}')
    if r.kind != "step" and r.initial is not None:
        raise Invalid("reference.initial", f'only used with kind = "step", not {r.kind!r}')
    if r.kind != "step" and r.step_time != 0:
        raise Invalid("reference.step_time", f'only used with kind = "step", not {r.kind!r}')
    if r.kind != "waypoints" and r.waypoints:
        raise Invalid("reference.waypoints", f'only used with kind = "waypoints", not {r.kind!r}')
    if r.kind == "waypoints" and not r.waypoints:
        raise Invalid("reference.waypoints", 'missing required key (kind = "waypoints")')
    times = [w.time for w in r.waypoints]
    if times != sorted(times):
        raise Invalid("reference.waypoints", f"must be in time order, got times {times}")
    if r.kind != "heading" and (r.speed != 0 or r.yaw_rate != 0):
        raise Invalid("reference.speed" if r.speed != 0 else "reference.yaw_rate",
                      f'only used with kind = "heading", not {r.kind!r}')
    joints = s.robot_spec.joint_names
    if r.kind == "heading":
        for i, name in enumerate(r.heading_joints):
            if name not in joints:
                raise Invalid(f"reference.heading_joints[{i}]", f"no joint {name!r} (robot {s.robot_spec.name}: "
                                                             f"{', '.join(joints)})")


def _check_initial_state(s: Scenario) -> None:
    # A robot started outside its joint range, beyond the plant's divergence
    # bound or with a contact point in the ground makes the plant explode on its
    # first step: say so here instead, for every start the noise can draw.
    from ciddp.controller.plant import MAX_VALUE
    robot = s.robot_spec
    for i, (value, noise) in enumerate(zip(s.initial_state, s.start_noise)):
        if not abs(value) + noise < MAX_VALUE:
            key = f"initial_state[{i}]" if abs(value) >= MAX_VALUE else f"start_noise[{i}]"
            raise Invalid(key, f"initial_state[{i}] +- start_noise[{i}] reaches {abs(value) + noise:g}, "
                               f"beyond the plant's bound {MAX_VALUE:g}")
    for i, joint in enumerate(robot.joints):
        value, noise = s.initial_state[i], s.start_noise[i]
        if not joint.lower - 1e-12 <= value <= joint.upper + 1e-12:
            raise Invalid(f"initial_state[{i}]", f"{joint.name} must be in [{joint.lower:g}, {joint.upper:g}], "
                                                 f"got {value!r}")
        if not joint.lower - 1e-12 <= value - noise <= value + noise <= joint.upper + 1e-12:
            raise Invalid(f"start_noise[{i}]", f"{joint.name} starts at {value:g} +- {noise:g}, outside its range "
                                               f"[{joint.lower:g}, {joint.upper:g}]")
    if robot.contacts:
        from ciddp.controller.plant import Kinematics
        heights = Kinematics(robot).contact_heights(s.initial_state[:robot.nq])
        for contact, height in zip(robot.contacts, heights):
            if height < -1e-9:
                raise Invalid("initial_state", f"contact {contact.name!r} starts {-height:.3g} m below the ground")


def _check_pushes(s: Scenario) -> None:
    # A push is (px, pz) on a planar robot, (px, py, pz) on a 3-D one (robot.dim).
    dim = s.robot_spec.dim
    for i, push in enumerate(s.plant.pushes):
        if len(push.impulse) != dim:
            raise Invalid(f"plant.pushes[{i}].impulse", f"expected {dim} numbers, got {len(push.impulse)}")


def _check_duration(s: Scenario) -> None:
    if s.duration < s.plant.dt or s.duration < 1.0 / s.mpc.rate_hz:
        raise Invalid("duration", f"must be at least one plant step ({s.plant.dt:g} s) and one MPC period "
                                  f"({1.0 / s.mpc.rate_hz:g} s), got {s.duration!r}")


def _check_ddp(s: Scenario) -> None:
    if s.ddp.reg_min > s.ddp.reg_max:
        raise Invalid("ddp.reg_min", f"must be <= ddp.reg_max, got {s.ddp.reg_min!r} > {s.ddp.reg_max!r}")
    if s.ddp.reg_init > s.ddp.reg_max:
        raise Invalid("ddp.reg_init", f"must be <= ddp.reg_max, got {s.ddp.reg_init!r} > {s.ddp.reg_max!r}")


def _check_plant_latency(s: Scenario) -> None:
    # A delay as long as the run would only ever apply the queue's zeros (and its
    # queue would take memory in proportion: a typo of a few digits could fill it).
    plant_steps = int(round(s.duration / s.plant.dt))
    if s.plant.latency_steps >= plant_steps:
        raise Invalid("plant.latency_steps", f"must be less than the run's {plant_steps} plant steps "
                                             f"(duration / plant.dt), got {s.plant.latency_steps}")


def _check_plant_mjcf(s: Scenario) -> None:
    # Checked here so that the message names the key; the plant only knows the path.
    if s.plant.mjcf is not None and not Path(s.plant.mjcf).is_file():
        problem = "is a directory" if Path(s.plant.mjcf).is_dir() else "no such file"
        raise Invalid("plant.mjcf", f"{s.plant.mjcf}: {problem}")


def _check_mpc_latency(s: Scenario) -> None:
    if s.mpc.latency != "fixed" and s.mpc.latency_s != 0:
        raise Invalid("mpc.latency_s", f'only used with latency = "fixed", not {s.mpc.latency!r}')


CROSS_CHECKS = (_check_duration, _check_mpc_period, _check_cost, _check_reference, _check_ddp,
                _check_plant_latency, _check_mpc_latency, _check_initial_state, _check_pushes)
# Only for a scenario about to run: a log's scenario replays without the files it ran with.
RUN_CHECKS = (_check_plant_mjcf,)


# ----------------------------------------------------------------------------- building
def _resolve(s: Scenario) -> Scenario:
    """Fill the defaults that depend on other fields, so the scenario reads explicitly."""
    if s.cost.terminal is None:  # CostWeights: None means "the same as state"
        s = dataclasses.replace(s, cost=dataclasses.replace(s.cost, terminal=s.cost.state))
    lower, upper = joint_ranges(s.robot_spec)
    if s.cost.state_lower is None and s.cost.state_upper is None and (lower != upper):
        s = dataclasses.replace(s, cost=dataclasses.replace(s.cost, state_lower=lower, state_upper=upper))
    return s


def joint_ranges(robot: Robot) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The default soft state ranges: the joint limits, +-NO_BOUND elsewhere (both equal if none)."""
    if all(math.isinf(j.lower) and math.isinf(j.upper) for j in robot.joints):
        return (), ()
    lower = tuple(max(j.lower, -NO_BOUND) for j in robot.joints) + (-NO_BOUND,) * robot.nq
    upper = tuple(min(j.upper, NO_BOUND) for j in robot.joints) + (NO_BOUND,) * robot.nq
    return lower, upper


def _robot_for(raw: dict, base_dir: Path | None) -> Robot:
    """The robot a raw scenario names: a registered name, or a robot file relative to the scenario."""
    name = to_string(raw["robot"], "robot", None)
    try:
        return robots.load(name, relative_to=base_dir)
    except robots.RobotError as e:
        raise Invalid("robot", str(e)) from None


def _scenario_from_raw(raw: dict, source: str, overridden: dict[str, str] | None = None,
                       base_dir: Path | None = None, checks=CROSS_CHECKS) -> Scenario:
    try:
        if "robot" not in raw:
            raise Invalid("robot", "missing required key")
        robot = _robot_for(raw, base_dir)
        raw = dict(raw, robot=robot.name if robot.file and robot.file.parent == robots.PACKAGE_DIR
                   else str(robot.file))
        ctx = _Context(robot)
        scenario = _resolve(dataclasses.replace(build(Scenario, raw, "", ctx), source=source))
        for check in checks:
            check(scenario)
        return scenario
    except Invalid as e:
        key = schema_key(e.key)
        origin = next((flag for k, flag in (overridden or {}).items() if key == k or key.startswith(k + ".")),
                      None)
        raise ScenarioError(f"{source}: {e.key}: {e.problem}{f' (from {origin})' if origin else ''}") from None


def scenario_from_dict(d: dict, source: str = "<log>") -> Scenario:
    """The scenario a :func:`scenario_to_dict` dict (e.g. from a log) describes, with the same checks."""
    if not isinstance(d, dict):
        raise ScenarioError(f"{source}: expected a table of scenario keys, got {toml_type(d)}")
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


def read_files(s: Scenario) -> dict[str, tuple[Path, str]]:
    """The files a run of the scenario reads besides the scenario, by role, each as (path, its
    content's "sha256:<16 hex>", or "missing" if it cannot be read): "robot_file" (the robot's
    Python file) and, for a MuJoCo plant, "mjcf". A run's numbers depend on what is in them as much
    as on the scenario's values."""
    from ciddp.controller.plant import mjcf_path
    files = {"robot_file": s.robot_spec.file}
    if s.plant.kind == "mujoco":
        files["mjcf"] = mjcf_path(s.robot_spec, s.plant)
    return {role: (Path(path), _digest(Path(path))) for role, path in files.items() if path is not None}


def _digest(path: Path) -> str:
    try:
        return f"sha256:{hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"
    except OSError:
        return "missing"


# ----------------------------------------------------------------------------- files and overrides
def display_path(path: Path) -> str:
    """A path as the user will recognise it: relative to the cwd when inside it."""
    try:
        rel = os.path.relpath(path)
    except ValueError:  # another drive (Windows)
        return str(path)
    return str(path) if rel.startswith("..") else rel


def is_scenario_path(name_or_path: str) -> bool:
    """A scenario file's path (it ends in .toml or has a directory in it) rather than the name of
    a scenario in runs/."""
    return name_or_path.endswith(".toml") or "/" in name_or_path or os.sep in name_or_path


def scenario_path(name_or_path: str) -> Path:
    """runs/<name>.toml for a bare name; the path itself otherwise."""
    if is_scenario_path(name_or_path):
        return Path(name_or_path)
    return RUNS_DIR / f"{name_or_path}.toml"


def _read_toml(name_or_path: str, relative_to: Path | None = None) -> tuple[dict, str, Path]:
    """(raw table, source name for messages, resolved path) of one scenario file.

    Paths inside it (``robot`` as a file, ``plant.mjcf``) are made absolute,
    relative to the file, so that a scenario that extends it keeps them right."""
    if name_or_path.endswith(".py"):
        raise ScenarioError(f"{name_or_path}: is a robot file, not a scenario; a scenario (a name in runs/ or a "
                            f".toml file) names it with robot = \"{name_or_path}\"")
    path = scenario_path(name_or_path)
    if relative_to is not None and is_scenario_path(name_or_path) and not path.is_absolute():
        path = relative_to / path
    source = name_or_path if is_scenario_path(name_or_path) else display_path(path)
    if path.is_dir():
        raise ScenarioError(f"{source}: is a directory, not a scenario file")
    if not path.is_file():
        if is_scenario_path(name_or_path):
            raise ScenarioError(f"{source}: no such file")
        known = ", ".join(name for name, _ in list_scenarios()) or "none"
        raise ScenarioError(f"no scenario named {name_or_path!r} ({source} not found; known: {known})")
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{source}: TOML syntax error: {e}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: TOML nested too deeply to read") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{source}: not UTF-8 text: {e.reason} at byte {e.start}") from None
    except OSError as e:
        raise ScenarioError(f"{source}: cannot read: {e.strerror or e}") from None
    _absolute_paths(raw, path.parent.resolve())
    return raw, source, path.resolve()


def _absolute_paths(raw: dict, directory: Path) -> None:
    robot = raw.get("robot")
    if isinstance(robot, str) and robots.is_robot_path(robot) and not Path(robot).is_absolute():
        raw["robot"] = str((directory / robot).resolve())
    plant = raw.get("plant")
    if isinstance(plant, dict) and isinstance(plant.get("mjcf"), str) and not Path(plant["mjcf"]).is_absolute():
        plant["mjcf"] = str((directory / plant["mjcf"]).resolve())


def _read_extended(name_or_path: str, relative_to: Path | None = None,
                   chain: tuple[Path, ...] = ()) -> tuple[dict, str]:
    """A scenario file with everything it extends merged in (its own keys win)."""
    raw, source, path = _read_toml(name_or_path, relative_to)
    if path in chain:
        raise ScenarioError(f"{source}: extends: a cycle ({' -> '.join(p.name for p in chain + (path,))})")
    if len(chain) > MAX_EXTENDS_DEPTH:  # chain: the files extending this one
        raise ScenarioError(f"{source}: extends: more than {MAX_EXTENDS_DEPTH} levels")
    parent = raw.pop("extends", None)
    if parent is None:
        return raw, source
    if not isinstance(parent, str) or not parent:
        raise ScenarioError(f"{source}: extends: expected a scenario name or path, got {toml_type(parent)}")
    try:
        base, _ = _read_extended(parent, path.parent, chain + (path,))
    except ScenarioError as e:
        raise ScenarioError(f"{source}: extends: {e}") from None
    base.pop("name", None)  # a scenario is named after its own file
    return merged(base, raw), source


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


def apply_override(raw: dict, key: str, value: Any, source: str, origin: str = "--set") -> None:
    """Set the dotted `key` of the raw scenario table `raw` to `value` (in place); `origin`
    (e.g. "--set") is named in the error."""
    try:
        set_dotted(raw, key, value)
    except Invalid as e:
        raise ScenarioError(f"{source}: {e.key}: {e.problem} (from {origin})") from None


def load_scenario(name_or_path: str, *, overrides: list[str] | tuple[str, ...] = (),
                  plant: str | None = None, duration: float | None = None,
                  seed: int | None = None, overrides_origin: str = "--set") -> Scenario:
    """Read, override and validate a scenario; raise ScenarioError (a one-line message) on any problem.

    `name_or_path`: a bare name (runs/<name>.toml beside the packages: `ciddp list`) or a .toml path.
    `overrides`: 'key=value' strings with dotted keys and TOML values (e.g. 'cost.range_weight=100',
    'mpc.horizon=40'), applied in order; then `plant` ("mujoco" | "model"), `duration` (simulated s)
    and `seed`, as the CLI's --plant, --duration and --seed. An error in a value names where it
    came from: `overrides_origin` for the overrides (default "--set"), the flag for the others.
    Returns a frozen, fully resolved Scenario (every default filled in); `scenario.robot_spec` is its
    Robot, `scenario_to_dict(scenario)` its keys.
    """
    raw, source = _read_extended(name_or_path)
    raw.setdefault("name", scenario_path(name_or_path).stem)
    changes = [(*parse_override(text, overrides_origin), overrides_origin) for text in overrides]
    changes += [(k, v, flag) for k, v, flag in (("plant.kind", plant, "--plant"), ("duration", duration, "--duration"),
                                                ("seed", seed, "--seed")) if v is not None]
    for key, value, origin in changes:
        apply_override(raw, key, value, source, origin)
    origins = {key: flag for key, _, flag in changes}
    return _scenario_from_raw(raw, source, origins, checks=CROSS_CHECKS + RUN_CHECKS)


def scenarios_by_robot() -> dict[str, list[str]]:
    """{robot: [scenario names]} over runs/*.toml (with what they extend); unreadable files are skipped."""
    users: dict[str, list[str]] = {}
    for path in sorted(RUNS_DIR.glob("*.toml")):
        try:
            raw, _ = _read_extended(str(path))
        except ScenarioError:
            continue
        robot = raw.get("robot")
        if isinstance(robot, str):
            users.setdefault(Path(robot).stem if robots.is_robot_path(robot) else robot, []).append(path.stem)
    return users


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
