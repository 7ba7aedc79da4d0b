"""Scene expressions: hostile text is refused before anything runs; legitimate text gives exact
numpy values; every expression the scenes and tests use still compiles."""
import math
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from fem_skin.config.expressions import (MAX_LENGTH, POSITION, POSITION_TIME, TIME, check,
                                  compile_expression, evaluate)
from fem_skin.run.scene import SceneError
from tests.support.paths import ROOT

WHERE = "scene.toml: key 'effects.attachments[0].where'"
# Points as columns: x[0] = X etc. (the callers pass mesh.X.T).
X = np.array([[0.0, 0.0, 0.0], [0.25, 0.5, 0.75], [1.0, 1.0, 1.0], [-0.5, 2.0, 0.4]]).T

HOSTILE = [
    "__import__('os').system('touch pwned')",
    "np.save('pwned', x)",
    "().__class__.__base__.__subclasses__()",
    "x.__class__",
    "[c for c in ()]",
    "lambda: 1",
    "open('pwned', 'w')",
    "exec('open(\"pwned\", \"w\")')",
    "eval('1')",
    "getattr(x, 'T')",
    "globals()",
    "x[0:2]",
    "x[t]",
    "x['a']",
    "x[-1]",
    "x[3]",
    "x[True]",
    "x[0][0]",
    "t[0]",
    "sin(x=1)",
    "sin(*x)",
    "sin(**{})",
    "sin(1, 2)",
    "where(x[0] > 0, 1)",
    "9**9**9",
    "2**100000",
    "x[0] ** 65",
    "x[0] ** -65",
    "1e308 * 10",
    "(" * 200 + "1" + ")" * 200,
    "-" * 200 + "1",
    "sin(" * 60 + "t" + ")" * 60,
    "'a'*10**9",
    "(y := 1)",
    'f"{x}"',
    'b"x"',
    "'x'",
    "1j",
    "None",
    "...",
    "x[0].real",
    "sin.__call__(1)",
    "type(x)",
    "__builtins__",
    "{}",
    "[1,2]",
    "{1}",
    "(1, 2)",
    "sin",
    "x",
    " + ".join(["t"] * 1250),
    "y",
    "dir()",
    "vars()",
    "breakpoint()",
    "np",
    "x[0] @ x[1]",
    "t << 2",
    "t is None",
    "1 in x",
    "(lambda: open('pwned', 'w'))()",
    "[open('pwned', 'w') for _ in (1,)]",
    "x[0] <",
    "1\x00",
    "pi.real",
    "e()",
]


@pytest.mark.parametrize("text", HOSTILE, ids=[repr(t)[:40] for t in HOSTILE])
def test_hostile_expression_is_refused_naming_the_key_without_side_effects(text, tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SceneError) as err:
        check(text, WHERE, POSITION_TIME)
    assert WHERE in str(err.value)
    with pytest.raises(SceneError):
        evaluate(text, WHERE, POSITION_TIME, x=X, t=0.5)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text,message", [
    ("().__class__", r"attribute access '\.__class__' is not allowed \(col 3\)"),
    ("t +  x.T", r"attribute access '\.T' is not allowed \(col 7\)"),
    ("sin(x=1)", r"keyword argument 'x=' is not allowed in sin\(\) \(col 5\)"),
    ("t + y", r"unknown name 'y' .*\(col 5\)"),
    ("open('f')", r"'open' is not a function .*\(col 1\)"),
    ("x[t]", r"index 't' of 'x' must be 0, 1 or 2 \(col 3\)"),
    ("t * 'a'", r"string literal .* \(col 5\)"),
    ("9**9**9", r"exponent 3\.8742e\+08 is too large .*\(col 4\)"),
    ("  y", r"unknown name 'y' .*\(col 3\)"),
    ("clip(t, 0)", r"clip\(\) takes 3 arguments, got 2 \(col 1\)"),
    ("x[0] <", r"cannot parse"),
    ("(" * 51 + "1" + ")" * 51, r"brackets nested more than 50 deep \(col 51\)"),
    ("1" * (MAX_LENGTH + 1), rf"{MAX_LENGTH + 1} characters long"),
])
def test_refusal_names_the_construct_and_its_column(text, message):
    with pytest.raises(SceneError, match=message) as err:
        compile_expression(text, WHERE, POSITION_TIME)
    assert str(err.value).startswith(WHERE + ": ")


def test_power_refusal_happens_when_compiling_not_when_evaluating():
    # Constant sub-expressions are folded at compile time, so the refusal needs no evaluation.
    with pytest.raises(SceneError, match="exponent"):
        compile_expression("t + 9**9**9", WHERE, TIME)
    assert compile_expression("x[0] ** 64 + 2 ** 2 ** 3", WHERE, POSITION)(x=X)[2] == 1.0 + 256.0


def test_names_outside_the_field_are_refused():
    with pytest.raises(SceneError, match="unknown name 't'"):
        compile_expression("x[0] * t", WHERE, POSITION)
    with pytest.raises(SceneError, match="unknown name 'x'"):
        compile_expression("x[0] * t", WHERE, TIME)


@pytest.mark.parametrize("text,expected", [
    ("x[0] < 1e-9", [True, False, False, True]),
    ("0.1*t", 0.05),
    ("where(x[2] > 0.5, 1.0, 0.0)", [0.0, 1.0, 1.0, 0.0]),
    ("clip(x[1], 0, 1)", [0.0, 0.5, 1.0, 1.0]),
    ("2 ** 3 == 8", True),
    ("-x[1]", [-0.0, -0.5, -1.0, -2.0]),
    ("0 < x[0] < 1", [False, True, False, False]),
    ("0 <= x[0] <= 1 != x[2]", [True, True, False, False]),
    ("x[0] if x[1] > 0.75 else -x[2]", [-0.0, -0.75, 1.0, -0.5]),
    ("sin(pi/2) == 1", True),
    ("e == exp(1)", True),
    ("7 // 2 + 7 % 2", 4.0),
    ("2 ** -1", 0.5),
    ("(x[0] > 0) & (x[1] < 1) | (x[2] < 0.1)", [True, True, False, False]),
    ("(x[0] > 0) and not (x[1] > 0.75) or x[2] < 0.1", [True, True, False, False]),
    ("~(x[0] > 0)", [True, False, False, True]),
    ("1e7 * (1.0 + (x[0] > 0.0))", [1e7, 2e7, 2e7, 1e7]),
    ("hypot(3, 4) + maximum(x[0], 0.5) - minimum(x[0], 0)", [5.5, 5.5, 6.0, 6.0]),
    ("smoothstep(0, 1, x[1])", [0.0, 0.5, 1.0, 1.0]),
    ("arctan2(1, 1) * 4 == pi", True),
    ("abs(x[0]) + sign(x[0]) + floor(x[2]) + ceil(x[1])", [0.0, 2.25, 4.0, 1.5]),
    ("True + True + False", 2.0),
    ("1/0", math.inf),
])
def test_legitimate_expression_gives_exact_values(text, expected):
    value = compile_expression(text, WHERE, POSITION_TIME)(x=X, t=0.5)
    assert np.array_equal(value, expected)
    assert np.shape(value) == np.shape(expected)


def test_compiled_expression_is_reusable_and_the_cache_keeps_the_callers_key():
    expr = compile_expression("0.5 * x[0] + t", WHERE, POSITION_TIME)
    assert np.array_equal(expr(x=X, t=1.0), 0.5 * X[0] + 1.0)
    assert np.array_equal(expr(x=2 * X, t=0.0), X[0])
    assert expr.used == {"x", "t"} and not expr.constant
    assert evaluate(3.5, WHERE, TIME, t=1.0) == 3.5 and evaluate(2, WHERE, TIME) == 2
    assert evaluate("2 * t", WHERE, TIME, t=0.25) == 0.5
    # The same text compiled for another key reports that key in its run-time errors.
    with pytest.raises(SceneError, match="key 'other'"):
        evaluate("0.5 * x[0] + t", "key 'other'", POSITION_TIME, x=X, t=np.ones(7))


def test_runtime_failures_are_scene_errors_naming_the_key():
    with pytest.raises(SceneError, match=rf"{re.escape(WHERE)}: evaluating .* failed"):
        evaluate("x[0] + t", WHERE, POSITION_TIME, x=X, t=np.ones(3))       # shapes (4,), (3,)
    with pytest.raises(SceneError, match="overflow"):
        evaluate("exp(1000 * x[2])", WHERE, POSITION, x=X)
    with pytest.raises(SceneError, match="uses t, which this field does not provide"):
        evaluate("x[0] * t", WHERE, POSITION_TIME, x=X)
    with pytest.raises(SceneError, match=r"shape \(3, \.\.\.\)"):
        evaluate("x[0]", WHERE, POSITION, x=X.T)                            # (n, 3) by mistake
    with pytest.raises(TypeError):
        evaluate("x[0]", WHERE, POSITION, x=X, t=1.0)                       # t not declared


def test_division_by_zero_gives_inf_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        inv = evaluate("1 / x[0]", WHERE, POSITION, x=X)
        root = evaluate("sqrt(x[1] - 1)", WHERE, POSITION, x=X)
    assert np.array_equal(inv, [math.inf, 4.0, 1.0, -2.0])
    assert np.isnan(root[0]) and np.isnan(root[1]) and np.array_equal(root[2:], [0.0, 1.0])


def test_check_accepts_numbers_and_refuses_bad_text():
    check(1.5, WHERE, TIME)
    check("0.2 * t", WHERE, TIME)
    with pytest.raises(SceneError, match=re.escape(WHERE)):
        check("0.2 * s", WHERE, TIME)


# -- every expression the project's scenes and tests use ---------------------------------------

EXPRESSION_KEYS = {"where", "displacement", "weights", "angle"}


def _expressions_in(value, key=None):
    """String values under the expression keys and 'expr:' stiffness maps, anywhere in a table."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _expressions_in(v, k)
    elif isinstance(value, list):
        for v in value:
            yield from _expressions_in(v, key)
    elif isinstance(value, str):
        if key in EXPRESSION_KEYS:
            yield value
        elif key and key.endswith("stiffness") and value.startswith("expr:"):
            yield value.partition(":")[2]


# `key = "..."` or `key = [...]` anywhere in a test file (in the Python strings holding scenes), or
# `"key": "..."` / `"key": [...]` (the scene dicts tests/support/scenes.py writes).
TEST_SCENE_KEY = re.compile(r"\b(where|displacement|weights|angle|\w*_stiffness)\"?\s*[=:]\s*"
                            r"(\[(?:[^\]\"]|\"[^\"\n]*\")*\]|\"[^\"\n]*\")")     # a list may span lines


# Test files whose scene expressions are wrong on purpose (they test the refusals).
DELIBERATELY_BAD = {"test_bad_input.py", "test_expressions.py"}


def _scene_keys_of_tests():
    """Tables {key: value} for the scene keys written in tests/**/*.py; fragments that are Python
    format templates (holding '{') are not expressions and are skipped."""
    for path in sorted((ROOT / "tests").rglob("*.py")):
        if path.name in DELIBERATELY_BAD:
            continue
        for key, rhs in TEST_SCENE_KEY.findall(path.read_text()):
            if "{" in rhs:
                continue
            try:
                yield tomllib.loads(f"{key} = {rhs}")
            except tomllib.TOMLDecodeError:
                continue


def _project_expressions():
    found = set()
    for path in sorted((ROOT / "scenes").glob("*.toml")):
        found.update(_expressions_in(tomllib.loads(path.read_text())))
    for table in _scene_keys_of_tests():
        found.update(_expressions_in(table))
    # Built by test_flesh from corner coordinates (not a literal line).
    found.add("(abs(x[0] - 0) < 1e-9) & (abs(x[1] - 0.4) < 1e-9) & (abs(x[2] - 0) < 1e-9)")
    found.discard("x[0] <")        # test_scene's deliberately unparsable edit (not a TOML line)
    found.discard(" & ")           # test_flesh's joiner of the corner selector above (Python, not a scene)
    found.discard("sqrt(x[0] - 0.5) < 1")    # test_durable's deliberately undefined selector
    return sorted(found)


def test_every_scene_and_test_expression_compiles_and_evaluates():
    exprs = _project_expressions()
    # The collection must see the scenes' and tests' expressions, or the test would be vacuous.
    for known in ("x[0] < 1e-9", "1.0 * t", "1e7 * (1.0 + (x[0] > 0.0))", "abs(x[1] - 0.5) > 0.1",
                  "0.3 * t", "1.0 + 10.0 * x[0]", "0.15 * sin(2.0 * x[0])", "10.0 + x[1]"):
        assert known in exprs
    assert len(exprs) >= 20
    for text in exprs:
        value = evaluate(text, WHERE, POSITION_TIME, x=X, t=0.5)
        assert np.broadcast_to(value, (X.shape[1],)).shape == (X.shape[1],)
        assert np.all(np.isfinite(np.asarray(value, float)))


@pytest.mark.parametrize("text,expected", [
    # a comparison, `not` or a choice on an undefined value is undefined (numpy: NaN < 1 is False)
    ("sqrt(x[1] - 0.3) < 1", [math.nan, 1.0, 1.0, 0.0]),
    ("not (sqrt(x[1] - 0.3) < 1)", [math.nan, 0.0, 0.0, 1.0]),
    ("~(log(x[1] - 0.3) < 0)", [math.nan, 0.0, 0.0, 1.0]),
    ("1 if sqrt(x[1] - 0.3) > 0 else 2", [math.nan, 1.0, 1.0, 1.0]),
    ("where(0 * sqrt(x[1] - 0.3) == 0, 1, 2)", [math.nan, 1.0, 1.0, 1.0]),
    ("0 < sqrt(x[1] - 0.3) < 2", [math.nan, 1.0, 1.0, 1.0]),
    # and / or are undefined only where the defined operands do not decide them (Kleene)
    ("x[1] > 0.3 and sqrt(x[1] - 0.3) > 0", [0.0, 1.0, 1.0, 1.0]),
    ("(x[1] > 0.3) & (sqrt(x[1] - 0.3) > 0)", [0.0, 1.0, 1.0, 1.0]),
    ("x[1] < 0.3 or sqrt(x[1] - 0.3) > 0.8", [1.0, 0.0, 1.0, 1.0]),
    ("(x[1] > 0.3) or (sqrt(x[1] - 0.3) > 0)", [math.nan, 1.0, 1.0, 1.0]),
    ("(x[1] > 0.3) | (sqrt(x[1] - 0.3) > 0)", [math.nan, 1.0, 1.0, 1.0]),
    # without a NaN nothing changes: booleans stay booleans
    ("(x[1] > 0.3) and (x[0] > 0)", [False, True, True, False]),
])
def test_undefined_values_stay_undefined_through_comparisons_and_logic(text, expected):
    value = compile_expression(text, WHERE, POSITION_TIME)(x=X, t=0.5)
    assert np.array_equal(value, expected, equal_nan=True), value
    if "sqrt" not in text and "log" not in text:          # no undefined operand anywhere
        assert value.dtype == bool
