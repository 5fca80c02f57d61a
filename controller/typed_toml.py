"""TOML tables -> typed, frozen settings dataclasses, for any schema of nested dataclasses: the keys a
file may set, each value converted to its field's type hint (int is accepted for float, bool never
for a number, ``X | None``, tuples of fixed or given length, nested tables) and checked against the
rule on its field (planner.settings), unknown and missing keys; and the two ways one table changes
another: merged under it (``extends``) and a dotted key set in it (``--set``).

It knows no robot and no scenario: a problem is an :class:`Invalid` (a key and what is wrong at it)
that the caller words with its file's name; what a schema needs beyond its dataclasses (required
keys, defaults, lengths) comes from the :class:`Schema` it is given.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import types
import typing
from typing import Any

from ciddp.planner.settings import problem


class Invalid(Exception):
    """A problem at one key; the caller names its file (a ScenarioError, say) once it knows it."""

    def __init__(self, key: str, problem: str):
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def schema_key(key: str) -> str:
    """'plant.pushes[1].time' -> 'plant.pushes.time'; 'cost.state[2]' -> 'cost.state'."""
    return re.sub(r"\[\d+\]", "", key)


def toml_type(value: Any) -> str:
    """A value's type as an error message says it: "an integer", "a string 'abc'", "a table"."""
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


@functools.cache
def schema_keys(cls, prefix: str = "", skip: frozenset[str] = frozenset()) -> frozenset[str]:
    """Every key a file of the dataclass `cls` may set, dotted and without indices ("mpc.horizon",
    "plant.pushes"); `skip`: field names that are not keys of the file."""
    hints = typing.get_type_hints(cls)
    keys = set()
    for f in dataclasses.fields(cls):
        if f.init and f.name not in skip:
            keys.add(prefix + f.name)
            if dataclasses.is_dataclass(hints[f.name]):
                keys |= schema_keys(hints[f.name], f"{prefix}{f.name}.", skip)
    return frozenset(keys)


class Schema:
    """What converting one file needs beyond its dataclasses: the keys it must set (`required`,
    dotted), the field names that are not its keys (`skip`), defaults by schema key that replace the
    dataclasses' own (`defaults`), and the length of a `tuple[X, ...]` field (`length`). A caller
    with lengths or defaults of its own (a robot's) subclasses it."""

    def __init__(self, required=frozenset(), skip=frozenset(), defaults=None):
        self.required, self.skip, self.defaults = frozenset(required), frozenset(skip), dict(defaults or {})

    def default(self, key: str, hint, field_):
        """The default for `key`, converted."""
        return convert(self.defaults[schema_key(key)], hint, key, self, field_)

    def length(self, field_: dataclasses.Field) -> int | None:
        """The length a `tuple[X, ...]` field's value must have; None: any."""
        return None


def _check_rule(value, key: str, field_: dataclasses.Field | None) -> None:
    why = None if field_ is None else problem(field_, value)
    if why is not None:
        raise Invalid(key, why)


def _to_number(value, key: str, kind: type, field_) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise Invalid(key, f"expected {'an integer' if kind is int else 'a number'}, got {toml_type(value)}")
    if kind is int:
        if not isinstance(value, int):
            raise Invalid(key, f"expected an integer, got {toml_type(value)} {value!r}")
        number = int(value)
    else:
        number = float(value)
        if math.isnan(number):
            raise Invalid(key, f"expected a finite number, got {value!r}")
    _check_rule(number, key, field_)
    return number


def to_string(value, key: str, field_) -> str:
    if not isinstance(value, str):
        raise Invalid(key, f"expected a string, got {toml_type(value)}")
    _check_rule(value, key, field_)
    return value


def _to_tuple(value, key: str, args: tuple, ctx: Schema, field_) -> tuple:
    if args[-1] is Ellipsis:  # tuple[X, ...]: the robot's length if the field has one
        element, n = args[0], None if field_ is None else ctx.length(field_)
    else:                     # tuple[X, X]: fixed length
        element, n = args[0], len(args)
    noun = "numbers" if element in (int, float) else "entries"
    if not isinstance(value, (list, tuple)):
        raise Invalid(key, f"expected an array of {n or 'any number of'} {noun}, got {toml_type(value)}")
    if n is not None and len(value) != n:
        raise Invalid(key, f"expected {n} {noun}, got {len(value)}")
    # An element's rule is its list's rule ("cost.state[2]" uses the field cost.state).
    return tuple(convert(v, element, f"{key}[{i}]", ctx, field_) for i, v in enumerate(value))


def convert(value, hint, key: str, ctx: Schema, field_=None):
    """The value at `key` as the type `hint` says (checked against field_'s rule), or Invalid."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):  # "X | None": None means absent
        if value is None:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return convert(value, hint, key, ctx, field_)
    if dataclasses.is_dataclass(hint):
        return build(hint, value, key, ctx)
    if origin is tuple:
        return _to_tuple(value, key, args, ctx, field_)
    if hint in (int, float):
        return _to_number(value, key, hint, field_)
    if hint is str:
        return to_string(value, key, field_)
    if hint is bool:
        if not isinstance(value, bool):
            raise Invalid(key, f"expected true or false, got {toml_type(value)}")
        return value
    raise TypeError(f"schema: no conversion for {hint!r} at {key}")  # a program bug


def build(cls, raw, key: str, ctx: Schema):
    """An instance of the settings dataclass `cls` from the table `raw` at `key`."""
    if not isinstance(raw, dict):
        raise Invalid(key, f"expected a table, got {toml_type(raw)}")
    prefix = f"{key}." if key else ""
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in ctx.skip]
    names = [f.name for f in fields]
    for name in raw:
        if name not in names:
            raise Invalid(prefix + str(name), f"unknown key (known: {', '.join(names)})")
    values = {}
    for f in fields:
        path = prefix + f.name
        if f.name in raw:
            values[f.name] = convert(raw[f.name], hints[f.name], path, ctx, f)
        elif path in ctx.required:
            raise Invalid(path, "missing required key")
        elif schema_key(path) in ctx.defaults:
            values[f.name] = ctx.default(path, hints[f.name], f)
        elif dataclasses.is_dataclass(hints[f.name]):
            values[f.name] = build(hints[f.name], {}, path, ctx)  # an absent table: all defaults
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise Invalid(path, "missing required key")
    return cls(**values)


def merged(base: dict, child: dict) -> dict:
    """child over base: tables merge key by key, everything else (arrays too) is replaced."""
    out = dict(base)
    for key, value in child.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


def set_dotted(raw: dict, key: str, value: Any) -> None:
    """Set the dotted `key` of the table `raw` to `value` (in place), making the tables on the way;
    Invalid at a part of the key that is there but not a table."""
    parts = key.split(".")
    table = raw
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise Invalid(part, f"expected a table, got {toml_type(table)}")
    table[parts[-1]] = value
