"""Success conditions of a sweep: small expressions over a run's summary.

The summary is what ``ciddp run --json`` writes; all of a sweep's conditions must hold:

    hops >= 5                         compare: < <= > >= == !=, chains: 0.4 < x < 0.6
    abs(x_drift_m) < 0.05             abs, min, max, len, count; + - * / on numbers
    solve_ms.p95 < 1.0                a.b reads key b of the table a
    count(flights.start_s > 1.0) >= 3 on a list of tables, a.b is the list of their b;
                                      a comparison with a list compares each element
    not interrupted and failed_updates < 10
    gait.pattern == "bound"           a string is a value only for == and != (a name, a pattern)

A missing value (null in the summary) makes its condition fail. So does an
arithmetic result that does not exist, such as ``hops / failed_updates`` when
no update failed: it is missing too, as a null would be, so the run counts as
not meeting the condition instead of stopping the sweep.

The expression is parsed with Python's ``ast`` and only the nodes above are
allowed: nothing in a condition is executed. A function called with the wrong
number of arguments is refused when the condition is parsed.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from typing import Callable, Iterable

_COMPARE = {ast.Lt: ("<", lambda a, b: a < b), ast.LtE: ("<=", lambda a, b: a <= b),
            ast.Gt: (">", lambda a, b: a > b), ast.GtE: (">=", lambda a, b: a >= b),
            ast.Eq: ("==", lambda a, b: a == b), ast.NotEq: ("!=", lambda a, b: a != b)}
_ARITHMETIC = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
               ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b}
# Every function takes at least one argument; at most this many (None: any number).
_MOST_ARGUMENTS = {"count": 1, "len": 1, "abs": 1, "min": None, "max": None}


class ConditionError(Exception):
    """A condition that cannot be evaluated on a summary (an unknown key, a wrong type)."""


def _numbers(values) -> list:
    return [v for v in values if v is not None]


def _describe(value) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    return repr(value)


def _count(values):
    if not isinstance(values, list):
        raise ConditionError("count() takes a list, e.g. count(flights.start_s > 1.0)")
    return sum(1 for v in values if v is True)


def _length(values):
    if not isinstance(values, list):
        raise ConditionError("len() takes a list")
    return len(values)


def _extreme(name: str, pick):
    def f(*args):
        values = args[0] if len(args) == 1 and isinstance(args[0], list) else list(args)
        for v in values:
            if isinstance(v, (list, dict, str)):
                raise ConditionError(f"{name}() takes numbers or one list of numbers, got {_describe(v)}")
        values = _numbers(values)
        return pick(values) if values else None
    return f


_FUNCTIONS: dict[str, Callable] = {"count": _count, "len": _length, "min": _extreme("min", min),
                                   "max": _extreme("max", max), "abs": lambda v: _elementwise(abs, v)}


def _elementwise(f, *operands, strings: bool = False):
    """f over scalars, or over the elements of the list operands; None (missing) stays None.
    strings: strings are operands too (== and !=); otherwise a string is an error."""
    lists = [o for o in operands if isinstance(o, list)]
    if lists:
        n = len(lists[0])
        if any(len(o) != n for o in lists):
            raise ConditionError("lists of different lengths")
        return [_elementwise(f, *[o[i] if isinstance(o, list) else o for o in operands], strings=strings)
                for i in range(n)]
    if any(o is None for o in operands):
        return None
    for o in operands:
        if isinstance(o, dict) or (isinstance(o, str) and not strings):
            raise ConditionError(f"expected a number, got {_describe(o)}")
    return f(*operands)


_EQUALITY = (ast.Eq, ast.NotEq)


def _defined_or_missing(operate):
    """The arithmetic operation, with a result that does not exist (x / 0, an overflow) as
    missing: the condition then fails as it does on a null in the summary."""
    def f(a, b):
        try:
            return operate(a, b)
        except ArithmeticError:
            return None
    return f


@dataclass(frozen=True)
class Verdict:
    passed: bool
    explanation: str                 # e.g. "0 >= 3", for the report
    margin: float | None             # how far it passes (> 0) or fails (< 0), in the condition's units


class Condition:
    """One success condition: a small expression over summary keys (see the module docstring)."""

    def __init__(self, text: str):
        self.text = text
        try:
            self.tree = ast.parse(text.strip(), mode="eval").body
        except SyntaxError as e:
            raise ConditionError(f"not an expression ({e.msg})") from None
        # A string is a value only as an operand of == or != (gait.pattern == "bound").
        equated = {id(operand) for node in ast.walk(self.tree) if isinstance(node, ast.Compare)
                   and all(isinstance(op, _EQUALITY) for op in node.ops)
                   for operand in (node.left, *node.comparators)}
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in equated:
                raise ConditionError(f"a string is a value only for == and !=, got {node.value!r}")
            self._check_node(node)

    @staticmethod
    def _check_node(node) -> None:
        allowed = (ast.Compare, ast.BoolOp, ast.UnaryOp, ast.BinOp, ast.Call, ast.Name, ast.Attribute,
                   ast.Constant, ast.Load, ast.And, ast.Or, ast.Not, ast.USub, ast.UAdd,
                   *_COMPARE, *_ARITHMETIC)
        if not isinstance(node, allowed):
            raise ConditionError(f"{type(node).__name__.lower()} is not allowed here")
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float, str)):
            raise ConditionError(f"only numbers, strings, true and false are values, got {node.value!r}")
        if isinstance(node, ast.Call):
            name = getattr(node.func, "id", None)
            if name not in _FUNCTIONS or node.keywords or not isinstance(node.func, ast.Name):
                raise ConditionError(f"unknown function (known: {', '.join(_FUNCTIONS)})")
            most = _MOST_ARGUMENTS[name]
            if not node.args or (most is not None and len(node.args) > most):
                wanted = "one argument" if most == 1 else "at least one argument"
                raise ConditionError(f"{name}() takes {wanted}, got {len(node.args)}")

    def __reduce__(self):  # pickled as its text: workers parse it again
        return Condition, (self.text,)

    def evaluate(self, summary: dict) -> Verdict:
        node = self.tree
        if isinstance(node, ast.Compare) and len(node.ops) == 1:
            a, b = self._value(node.left, summary), self._value(node.comparators[0], summary)
            symbol, compare = _COMPARE[type(node.ops[0])]
            result = _elementwise(compare, a, b, strings=isinstance(node.ops[0], _EQUALITY))
            explanation = f"{_show(a)} {symbol} {_show(b)}"
            margin = _margin(symbol, a, b)
        else:
            result = self._value(node, summary)
            explanation, margin = ("true" if result is True else "false" if result is False else "missing"), None
        if isinstance(result, list) or not (result is None or isinstance(result, bool)):
            raise ConditionError("must be true or false (a comparison); count(...) counts a list")
        return Verdict(result is True, explanation, margin)

    def _value(self, node, summary):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            if node.id in ("true", "false"):
                return node.id == "true"
            if node.id not in summary:
                raise ConditionError(f"unknown summary key {node.id!r} (known: {', '.join(summary)})")
            return summary[node.id]
        if isinstance(node, ast.Attribute):
            return _member(self._value(node.value, summary), node.attr)
        if isinstance(node, ast.UnaryOp):
            v = self._value(node.operand, summary)
            if isinstance(node.op, ast.Not):
                return _elementwise(lambda x: not x, v)
            return _elementwise((lambda x: -x) if isinstance(node.op, ast.USub) else (lambda x: +x), v)
        if isinstance(node, ast.BinOp):
            operate = _defined_or_missing(_ARITHMETIC[type(node.op)])
            return _elementwise(operate, self._value(node.left, summary), self._value(node.right, summary))
        if isinstance(node, ast.BoolOp):
            values = [self._value(v, summary) for v in node.values]
            if any(isinstance(v, list) for v in values):
                raise ConditionError("and / or take true or false, not a list")
            if isinstance(node.op, ast.And):
                return False if any(v is False for v in values) else None if None in values else all(values)
            return True if any(v is True for v in values) else None if None in values else any(values)
        if isinstance(node, ast.Compare):
            left, result = self._value(node.left, summary), True
            for op, right_node in zip(node.ops, node.comparators):
                right = self._value(right_node, summary)
                step = _elementwise(_COMPARE[type(op)][1], left, right, strings=isinstance(op, _EQUALITY))
                result = _elementwise(lambda x, y: x and y, result, step)
                left = right
            return result
        if isinstance(node, ast.Call):
            return _FUNCTIONS[node.func.id](*[self._value(a, summary) for a in node.args])
        raise ConditionError(f"{type(node).__name__.lower()} is not allowed here")  # _check_node stops this


def _member(value, name: str):
    if isinstance(value, dict):
        if name not in value:
            raise ConditionError(f"no key {name!r} (known: {', '.join(value)})")
        return value[name]
    if isinstance(value, list):
        return [_member(v, name) for v in value]
    if value is None:
        return None
    raise ConditionError(f".{name}: not a table")


def _show(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return f"[{len(value)} values]"
    return "missing" if value is None else str(value)


def _margin(symbol: str, a, b) -> float | None:
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b)):
        return None
    if symbol in (">", ">="):
        return float(a - b)
    if symbol in ("<", "<="):
        return float(b - a)
    return -abs(float(a - b)) if symbol == "==" else abs(float(a - b))


def judge(conditions: Iterable[Condition], summary: dict) -> dict:
    """The result columns of a run: success, the first failed condition (with its values) and its
    margin, how many failed, and whether each held (condition_0, condition_1, ...)."""
    verdicts = [(c, c.evaluate(summary)) for c in conditions]
    held = {f"condition_{i}": v.passed for i, (_, v) in enumerate(verdicts)}
    failed = [(c, v) for c, v in verdicts if not v.passed]
    if not failed:
        return {"success": True, "failed": None, "margin": None, "conditions_failed": 0, **held}
    condition, verdict = failed[0]
    return {"success": False, "failed": f"{condition.text} [{verdict.explanation}]",
            "margin": verdict.margin, "conditions_failed": len(failed), **held}
