"""Success conditions: evaluation on a summary, the verdict's explanation and margin, refusals."""

from __future__ import annotations

import pytest

from ciddp.controller.conditions import Condition, ConditionError, judge

SUMMARY = {"hops": 4, "interrupted": False, "x_drift_m": -0.03, "fell": None,
           "flights": [{"start_s": 0.2, "apex_m": 0.5}, {"start_s": 1.1, "apex_m": 0.48},
                       {"start_s": 1.6, "apex_m": 0.47}, {"start_s": 2.2, "apex_m": 0.46}],
           "solve_ms": {"p50": 0.4, "p95": 0.6}, "gait": {"pattern": "bound"}}


@pytest.mark.parametrize("text, passed", [
    ("count(flights.start_s > 1.0) >= 3", True),
    ("count(flights.start_s > 1.5) >= 3", False),
    ("abs(x_drift_m) < 0.05", True),
    ("abs(x_drift_m) < 0.02", False),
    ("not interrupted", True),
    ("solve_ms.p95 < 1.0 and hops >= 4", True),
    ("solve_ms.p95 < 0.5 or hops > 10", False),
    ("0.45 < min(flights.apex_m) < 0.5", True),
    ("max(flights.apex_m) - min(flights.apex_m) <= 0.05", True),
    ("len(flights) == hops", True),
    ("count(flights.apex_m >= 0.47) == 3", True),
    ("not fell", False),          # missing (null): the condition fails
    ("x_drift_m * 100 > -5", True),
    ('gait.pattern == "bound"', True),
    ('gait.pattern != "bound"', False),
    ("gait.pattern == 'pronk'", False),
])
def test_conditions(text, passed):
    assert Condition(text).evaluate(SUMMARY).passed is passed


def test_judge_names_the_first_failed_condition_with_its_values_and_margin():
    conditions = [Condition("hops >= 3"), Condition("count(flights.start_s > 2.0) >= 3"),
                  Condition("abs(x_drift_m) < 0.01")]
    result = judge(conditions, SUMMARY)
    assert result["success"] is False and result["conditions_failed"] == 2
    assert result["failed"] == "count(flights.start_s > 2.0) >= 3 [1 >= 3]"
    assert result["margin"] == -2.0
    assert (result["condition_0"], result["condition_1"], result["condition_2"]) == (True, False, False)
    assert judge(conditions[:1], SUMMARY) == {"success": True, "failed": None, "margin": None,
                                                 "conditions_failed": 0, "condition_0": True}


@pytest.mark.parametrize("text, words", [
    ("hopz > 1", ["unknown summary key 'hopz'"]),
    ("flights.start_s > 1.0", ["true or false"]),
    ("hops", ["true or false"]),                          # a number is not a verdict
    ("solve_ms.p99 < 1", ["no key 'p99'"]),
    ("hops + flights > 1", ["expected a number"]),
    ('hops + gait.pattern == 1', ["expected a number"]),
    ("hops.__class__ > 1", [".__class__: not a table"]),   # attributes are summary keys, never Python's
])
def test_a_condition_that_cannot_be_evaluated_says_why(text, words):
    with pytest.raises(ConditionError) as e:
        Condition(text).evaluate(SUMMARY)
    for word in words:
        assert word in str(e.value)


@pytest.mark.parametrize("text, words", [
    ("__import__('os').system('true')", "unknown function"),
    ("[1, 2] == hops", "list is not allowed"),
    ("'a' < 'b'", "only for == and !="),
    ("hops + 'a' == 1", "only for == and !="),
    ("b'a' == hops", "only numbers, strings"),
    ("hops >", "not an expression"),
    ("hops > (lambda: 1)", "lambda is not allowed"),
])
def test_anything_but_the_small_language_is_refused_when_parsed(text, words):
    with pytest.raises(ConditionError, match=words):
        Condition(text)


@pytest.mark.parametrize("text, words", [
    ("len(flights, 2) > 1", "len\\(\\) takes one argument, got 2"),
    ("count() > 1", "count\\(\\) takes one argument, got 0"),
    ("abs(x_drift_m, 1) < 1", "abs\\(\\) takes one argument, got 2"),
    ("min() < 1", "min\\(\\) takes at least one argument, got 0"),
])
def test_a_function_with_the_wrong_number_of_arguments_is_refused_when_parsed(text, words):
    with pytest.raises(ConditionError, match=words):
        Condition(text)


@pytest.mark.parametrize("text", ["hops / failed_updates > 1", "hops / 0.0 > 1", "not (hops / failed_updates > 1)",
                                  f"hops * 1{'0' * 400} * 1.0 > 1"])   # an int too large for a float
def test_an_arithmetic_result_that_does_not_exist_is_missing_and_fails_its_condition(text):
    summary = {**SUMMARY, "failed_updates": 0}
    assert Condition(text).evaluate(summary).passed is False
    result = judge([Condition("hops / failed_updates > 1")], summary)
    assert result["success"] is False and result["failed"] == "hops / failed_updates > 1 [missing > 1]"


@pytest.mark.parametrize("text, words", [
    ("min(flights) < 1", "min\\(\\) takes numbers or one list of numbers, got a table"),
    ("max(solve_ms, 1) > 0", "max\\(\\) takes numbers or one list of numbers, got a table"),
    ("max(flights.apex_m, hops) > 0", "max\\(\\) takes numbers or one list of numbers, got a list"),
])
def test_min_and_max_take_numbers(text, words):
    with pytest.raises(ConditionError, match=words):
        Condition(text).evaluate(SUMMARY)


VALUES = {"number": 2.0, "zero": 0, "flag": True, "null": None, "text": "hop", "table": {"a": 1.0},
          "numbers": [1.0, None], "tables": [{"a": 1.0}], "lists": [[1.0, None], [2.0]], "empty": []}
TEMPLATES = ["min(V) < 1", "max(V, 1) > 0", "max(1, V, zero) > 0", "abs(V) < 1", "len(V) > 0",
             "count(V) > 0", "V / zero > 1", "zero / V > 1", "-V < 1", "not V", "V + 1 > 0", "V < 1",
             "V and true", "count(V > 1) >= 0"]


@pytest.mark.parametrize("template", TEMPLATES)
def test_a_condition_gives_a_verdict_or_a_condition_error_on_any_value(template):
    # Whatever the value, a verdict (True or False) or one ConditionError: never another exception.
    for name in VALUES:
        condition = Condition(template.replace("V", name))
        try:
            verdict = condition.evaluate(VALUES)
        except ConditionError:
            continue
        assert verdict.passed is True or verdict.passed is False, (template, name)


# Kleene's three-valued logic: a missing (null) operand decides nothing that the other operand decides.
@pytest.mark.parametrize("text, explanation", [
    ("hops >= 3 or fell", "true"), ("fell or hops >= 3", "true"),        # true or missing: true
    ("hops >= 9 or fell", "missing"), ("fell or hops >= 9", "missing"),  # false or missing: missing
    ("fell or fell", "missing"), ("true or false", "true"), ("false or false", "false"),
    ("hops >= 9 and fell", "false"), ("fell and hops >= 9", "false"),    # false and missing: false
    ("hops >= 3 and fell", "missing"), ("fell and hops >= 3", "missing"),  # true and missing: missing
    ("fell and fell", "missing"), ("true and true", "true"), ("true and false", "false"),
    ("hops >= 9 or fell or hops >= 3", "true"), ("hops >= 3 and fell and hops >= 9", "false"),
])
def test_and_or_with_a_missing_operand_follow_three_valued_logic(text, explanation):
    verdict = Condition(text).evaluate(SUMMARY)
    assert (verdict.explanation, verdict.passed) == (explanation, explanation == "true")


def test_a_condition_met_by_one_side_of_an_or_passes_though_the_other_is_missing():
    """'hops >= 5 or fell' with 7 hops and no 'fell' (null): true (a planted bug gave missing, a failure)."""
    verdict = Condition("hops >= 5 or fell").evaluate({**SUMMARY, "hops": 7, "fell": None})
    assert verdict.passed and verdict.explanation == "true"
    assert judge([Condition("hops >= 5 or fell")], {**SUMMARY, "hops": 7, "fell": None})["success"] is True
