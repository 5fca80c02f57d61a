"""One definition per setting: each settings field carries its own rule.

A settings dataclass declares a field as ``name: float = setting(0.005, "> 0")``;
the rule (a comparison, an interval, or a set of choices) lives on the field's
metadata, and :func:`check` applies the rules of every field. The scenario
loader, the planner model and the plant all call :func:`check`, so a range is
written once, beside its default.

Rules: ``"> 0"``, ``">= 0"``, ``">= 1"``, ``"> 1"``, ``"in (0, 1)"``,
``"in (0, 1]"``, ``"in [0, 1]"``, ``"<= 100000"`` ..., or ``choices=(...)``. A rule
on a tuple field applies to each element; ``None`` values are not checked.

Each field also says whether it changes the compiled code (docs/design.md,
"Settings: compile-time and run-time"), declared with :func:`compile_time` or
:func:`run_time` instead of :func:`setting`:

- compile-time: the value is baked into the generated C (the step dt, the
  integrator, the horizon N unrolled in the backward pass, the line search's
  batch sizes ...); another value is another library;
- run-time: the value is an argument of the compiled functions or is read by
  Python only (rho, the cost weights, the iteration limits ...); changing it
  never recompiles.

A run-time field may have a compiled *part*: ``run_time(..., compiled=f)``
with ``f(settings)`` the part that is (the soft bounds' values are inputs,
but which states have one decides the code). :func:`compile_key` collects
the compile-time fields and parts, and nothing else: two settings with the
same key share their compiled functions. A field nested inside a settings
dataclass that is itself a settings dataclass is recursed into unless marked.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import re
from typing import Any

_COMPARISONS = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}
_INTERVAL = re.compile(r"in ([\[(])\s*(\S+),\s*(\S+)\s*([\])])")


def setting(default: Any = dataclasses.MISSING, rule: str | None = None, *, choices: tuple | None = None,
            default_factory: Any = dataclasses.MISSING, finite: bool = True, length: str | None = None,
            compile: Any = None, compare: bool = True):
    """A dataclass field with its rule: ``setting(0.1, ">= 0")`` or ``setting("none", choices=(...))``.

    finite: numbers must be finite (False for bounds where +-inf means "none").
    length: for a tuple, the robot dimension it has: "nx", "nq" or "nu".
    compile: True (compile-time), False (run-time), a function of the settings
    (a run-time field's compiled part) or None (unmarked: only for a nested settings
    dataclass, whose own fields are marked). Use compile_time() / run_time().
    """
    metadata = {"rule": rule, "choices": choices, "finite": finite, "length": length, "compile": compile}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata, compare=compare)
    return dataclasses.field(default=default, metadata=metadata, compare=compare)


def compile_time(default: Any = dataclasses.MISSING, rule: str | None = None, **kwargs):
    """A setting baked into the generated code: another value is another compiled library."""
    return setting(default, rule, compile=True, **kwargs)


def run_time(default: Any = dataclasses.MISSING, rule: str | None = None, *, compiled=None, **kwargs):
    """A setting passed at call time (an argument of the compiled functions, or Python's alone).

    compiled: for a value whose *structure* is compiled, ``f(settings)`` -> that part (hashable).
    """
    return setting(default, rule, compile=False if compiled is None else compiled, **kwargs)


def compile_mark(field: dataclasses.Field):
    """True, False, a function (a run-time field's compiled part) or None (unmarked)."""
    return field.metadata.get("compile")


def compile_key(settings) -> tuple:
    """What of a settings dataclass decides the compiled code: ((name, value), ...) of its
    compile-time fields, (name, part) of its run-time fields' compiled parts, nested settings
    dataclasses recursed into. Run-time values are not in it. Hashable.

    Raises TypeError for a field that is neither marked nor a settings dataclass (a
    setting someone forgot to classify must not silently leave the key).
    """
    key = []
    for field in dataclasses.fields(settings):
        mark, value = compile_mark(field), getattr(settings, field.name)
        if mark is None:
            if not dataclasses.is_dataclass(value):
                raise TypeError(f"{type(settings).__name__}.{field.name}: not marked compile-time or run-time "
                                f"(planner.settings.compile_time / run_time)")
            key.append((field.name, compile_key(value)))
        elif mark is True:
            key.append((field.name, value))
        elif callable(mark):
            key.append((field.name, mark(settings)))
    return tuple(key)


def same_compiled_code(a, b) -> bool:
    """Whether two settings of one dataclass share their compiled code (equal compile_key)."""
    return type(a) is type(b) and compile_key(a) == compile_key(b)


def rule_of(field: dataclasses.Field) -> str | None:
    return field.metadata.get("rule")


def length_of(field: dataclasses.Field) -> str | None:
    return field.metadata.get("length")


def choices_of(field: dataclasses.Field) -> tuple | None:
    return field.metadata.get("choices")


def finite_required(field: dataclasses.Field) -> bool:
    return field.metadata.get("finite", True)


def satisfies(value: float, rule: str) -> bool:
    """Whether a number meets a rule such as "> 0" or "in (0, 1]"."""
    interval = _INTERVAL.fullmatch(rule)
    if interval:
        left, lo, hi, right = interval.groups()
        lo, hi = float(lo), float(hi)
        above = value >= lo if left == "[" else value > lo
        below = value <= hi if right == "]" else value < hi
        return above and below
    op, _, bound = rule.partition(" ")
    return _COMPARISONS[op](value, float(bound))


def problem(field: dataclasses.Field, value: Any) -> str | None:
    """Why `value` breaks the field's rule ("must be > 0, got -1"), or None if it does not."""
    if value is None:
        return None
    values = value if isinstance(value, tuple) else (value,)
    choices, rule = choices_of(field), rule_of(field)
    for v in values:
        if choices is not None and v not in choices:
            return f"expected one of {', '.join(map(repr, choices))}, got {v!r}"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if finite_required(field) and not math.isfinite(v):
            return f"expected a finite number, got {v!r}"
        if rule is not None and not satisfies(v, rule):
            return f"must be {rule}, got {v!r}"
    return None


def check_rule(name: str, value: Any, rule: str) -> None:
    """Raise ValueError("name: must be <rule>, got <value>") if a number breaks a rule: for a value
    that reaches its user outside its settings dataclass (a DDP's horizon), with the rule that
    dataclass's field carries."""
    if not satisfies(value, rule):
        raise ValueError(f"{name}: must be {rule}, got {value!r}")


def check(settings, prefix: str) -> None:
    """Raise ValueError("prefix.field: problem") for the first field that breaks its rule."""
    for field in dataclasses.fields(settings):
        why = problem(field, getattr(settings, field.name))
        if why is not None:
            raise ValueError(f"{prefix}.{field.name}: {why}")
