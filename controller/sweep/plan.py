"""Resolving a sweep's runs: every (seed, axis values) made into a validated scenario
(the base with `--set` overrides), its hash, and the command that reruns it alone."""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import shlex
from dataclasses import dataclass
from typing import Any, Iterable, TextIO

import numpy as np

from ciddp.controller.scenario import ScenarioError, load_scenario, read_files, scenario_to_dict
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.sweep.spec import Sweep

MAX_RUNS = 100_000   # runs in one sweep: beyond, resolving them alone takes many minutes (~10 ms each)
NOTE_RUNS = 2_000    # a sweep of more runs says it is resolving them (it prints nothing else meanwhile)
_SEGMENT = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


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
