"""Tests for masilc.formula: correct arithmetic and refusal of hostile input."""

import time

import numpy as np
import pytest

from masilc.formula import Formula, FormulaError, evaluate, evaluate_entry

T = np.arange(5)


# ---------------------------------------------------------------- arithmetic

def test_decay_formula_matches_numpy():
    got = Formula("0.237 - 0.27*exp(-2*t)")(T)
    np.testing.assert_allclose(got, 0.237 - 0.27 * np.exp(-2 * T), rtol=0, atol=1e-15)
    assert got.dtype == np.float64
    assert got.shape == (5,)


def test_paper_reference_formula():
    t = np.arange(200)
    got = evaluate("1.1*sin(pi*t/20) + 0.25*cos(pi*t/20)", t)
    want = 1.1 * np.sin(np.pi * t / 20) + 0.25 * np.cos(np.pi * t / 20)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


@pytest.mark.parametrize("text, want", [
    ("-2**2", -4.0),
    ("2**3**2", 512.0),
    ("2**-1", 0.5),
    ("1 + 2*3", 7.0),
    ("(1 + 2)*3", 9.0),
    ("8/4/2", 1.0),
    ("10 - 4 - 3", 3.0),
    ("--3", 3.0),
    ("+-+3", -3.0),
    ("1e-3", 0.001),
    ("2.5E2", 250.0),
    (".5", 0.5),
    ("1_000", 1000.0),
])
def test_precedence_and_literals(text, want):
    assert evaluate(text, 0.0) == want


@pytest.mark.parametrize("name, ref", [
    ("sin", np.sin), ("cos", np.cos), ("tan", np.tan), ("exp", np.exp),
    ("log", np.log), ("sqrt", np.sqrt), ("abs", np.abs), ("tanh", np.tanh),
])
def test_all_functions(name, ref):
    t = np.array([0.5, 1.0, 2.5, 7.0])
    arg = t if name != "abs" else -t
    got = evaluate(f"{name}(t)" if name != "abs" else "abs(-t)", t)
    np.testing.assert_allclose(got, ref(arg), rtol=1e-15)


def test_constants_e_and_pi():
    assert evaluate("e", 0.0) == np.e
    assert evaluate("pi", 0.0) == np.pi
    np.testing.assert_allclose(evaluate("log(e**t)", T), T, atol=1e-14)
    np.testing.assert_allclose(evaluate("cos(pi*t)", T), (-1.0) ** T, atol=1e-14)


def test_unary_minus_on_t():
    np.testing.assert_array_equal(evaluate("-t", T), -T.astype(float))
    np.testing.assert_array_equal(evaluate("-t**2", T), -(T.astype(float) ** 2))


def test_constant_formula_broadcasts_to_shape_of_t():
    t = np.zeros((3, 4))
    got = evaluate("2", t)
    assert got.shape == (3, 4)
    assert got.dtype == np.float64
    assert np.all(got == 2.0)
    assert evaluate("pi", [1, 2, 3]).tolist() == [np.pi] * 3


def test_scalar_t_gives_0d_array():
    got = evaluate("t**2 + 1", 3)
    assert isinstance(got, np.ndarray)
    assert got.shape == ()
    assert float(got) == 10.0


def test_list_t_and_2d_t():
    np.testing.assert_array_equal(evaluate("t*2", [1, 2.5]), [2.0, 5.0])
    t = np.arange(6.0).reshape(2, 3)
    np.testing.assert_array_equal(evaluate("t + 1", t), t + 1)


def test_whitespace_is_allowed():
    np.testing.assert_array_equal(evaluate("  t +  1 ", T), T + 1.0)


def test_formula_object_api():
    f = Formula("t / 2")
    assert f.text == "t / 2"
    assert repr(f) == "Formula('t / 2')"
    np.testing.assert_array_equal(f(T), T / 2)
    np.testing.assert_array_equal(f(T), T / 2)  # reusable
    assert f == Formula("t / 2") and hash(f) == hash(Formula("t / 2"))
    with pytest.raises(AttributeError):
        f.text = "t"
    with pytest.raises(AttributeError):
        f._text = "t"


def test_int_arithmetic_is_float():
    # Python ints would give an exact huge integer; float64 gives 2**100 rounded.
    assert evaluate("2**100", 0) == 2.0 ** 100
    assert evaluate("7/2", 0) == 3.5


# ------------------------------------------------------------ hostile input

@pytest.mark.parametrize("text, match", [
    ("__import__('os').system('id')", "attribute access is not allowed"),
    ("__import__('os')", "function '__import__' is not allowed"),
    ("().__class__.__bases__", "attribute access is not allowed"),
    ("open('/etc/passwd').read()", "attribute access is not allowed"),
    ("open('/etc/passwd')", "function 'open' is not allowed"),
    ("t.tofile('x')", "attribute access is not allowed"),
    ("[1,2]", "a list is not allowed"),
    ("(1,2)", "a tuple is not allowed"),
    ("{1: 2}", "a dict is not allowed"),
    ("{1}", "a set is not allowed"),
    ("[t for t in (1,)]", "a comprehension is not allowed"),
    ("lambda: 1", "a lambda is not allowed"),
    ("t if t else 1", "a conditional expression is not allowed"),
    ("t < 1", "a comparison is not allowed"),
    ("t and 1", "a boolean operator is not allowed"),
    ("(y := 1)", r"assignment expression \(:=\) is not allowed"),
    ("f'{t}'", "an f-string is not allowed"),
    ("'abc'", "str literal 'abc' is not allowed"),
    ("b'abc'", "bytes literal .* is not allowed"),
    ("True", "bool literal True is not allowed"),
    ("None", "NoneType literal None is not allowed"),
    ("...", "literal Ellipsis is not allowed"),
    ("1j", "complex literal 1j is not allowed"),
    ("x + 1", r"name 'x' is not allowed \(allowed: t, pi, e\)"),
    ("sin + 1", "name 'sin' is not allowed"),
    ("sin(t, t)", "function 'sin' takes exactly one argument"),
    ("sin()", r"takes exactly one argument \(got 0\)"),
    ("sin(x=t)", "function 'sin' takes no keyword arguments"),
    ("sin(*t)", "starred arguments are not allowed"),
    ("t(1)", "function 't' is not allowed"),
    ("sin(t)(t)", "only calls of allowed functions"),
    ("t[0]", "subscripting is not allowed"),
    ("t // 2", "operator '//' is not allowed"),
    ("t % 2", "operator '%' is not allowed"),
    ("t @ t", "operator '@' is not allowed"),
    ("t & 1", "operator '&' is not allowed"),
    ("t << 1", "operator '<<' is not allowed"),
    ("~t", "operator '~' is not allowed"),
    ("not t", "operator 'not' is not allowed"),
    ("t +", "syntax error"),
    ("t = 1", "syntax error"),
    ("import os", "syntax error"),
    ("t\x00", "cannot be parsed|syntax error"),
    ("", "is empty"),
    ("   ", "is empty"),
])
def test_hostile_formulas_refused(text, match):
    with pytest.raises(FormulaError, match=match):
        Formula(text)
    with pytest.raises(FormulaError, match=match):
        evaluate(text, T)


def test_error_message_names_the_formula():
    with pytest.raises(FormulaError, match=r"^formula 'x \+ 1': name 'x'"):
        Formula("x + 1")


def test_formula_error_is_value_error():
    assert issubclass(FormulaError, ValueError)
    with pytest.raises(ValueError):
        Formula("x")


def test_attribute_call_does_not_create_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FormulaError, match="attribute access is not allowed"):
        evaluate("t.tofile('x')", T)
    assert not (tmp_path / "x").exists()
    assert list(tmp_path.iterdir()) == []


def test_power_tower_is_quick_and_refused_as_non_finite():
    start = time.perf_counter()
    with pytest.raises(FormulaError, match=r"non-finite values \(inf\) at t = 0"):
        evaluate("9**9**9**9", T)
    assert time.perf_counter() - start < 1.0


def test_huge_integer_literal_refused_as_non_finite():
    with pytest.raises(FormulaError, match="non-finite"):
        evaluate("1" + "0" * 400, 0)


@pytest.mark.parametrize("text, t, match", [
    ("1/0", T, r"non-finite values \(inf\) at t = 0"),
    ("-1/0", T, r"non-finite values \(-inf\) at t = 0"),
    ("log(0)", T, r"non-finite values \(-inf\) at t = 0"),
    ("sqrt(-1)", T, r"non-finite values \(nan\) at t = 0"),
    ("1/(t - 3)", T, r"non-finite values \(inf\) at t = 3$"),
    ("log(t - 2)", T, r"non-finite values \(nan\) at t = 0"),
    ("sqrt(t - 2.5)", np.arange(5) + 0.5, r"\(nan\) at t = 0.5$"),
    ("exp(t)", [1.0, 1000.0], r"\(inf\) at t = 1000$"),
])
def test_non_finite_results_refused_with_first_t(text, t, match):
    f = Formula(text)  # parses fine; fails only when evaluated
    with pytest.raises(FormulaError, match=match):
        f(t)


def test_too_long_formula_refused():
    text = "+".join(["1"] * 1000)  # 1999 characters
    assert len(text) > 1000
    with pytest.raises(FormulaError, match="too long"):
        Formula(text)
    text = "t" + " " * 1999
    with pytest.raises(FormulaError, match=r"too long \(2000 characters"):
        Formula(text)


def test_deep_parentheses_refused():
    text = "(" * 500 + "t" + ")" * 500
    with pytest.raises(FormulaError):
        Formula(text)


@pytest.mark.parametrize("text", [
    "sin(" * 60 + "t" + ")" * 60,
    "-" * 900 + "t",
    "2**" * 100 + "t",
])
def test_deep_nesting_refused(text):
    with pytest.raises(FormulaError, match="nested too deeply"):
        Formula(text)


def test_moderate_nesting_allowed():
    text = "sin(" * 10 + "t" + ")" * 10
    want = T.astype(float)
    for _ in range(10):
        want = np.sin(want)
    np.testing.assert_allclose(Formula(text)(T), want, rtol=1e-15)


@pytest.mark.parametrize("value", [1.5, 3, None, b"t", ["t"]])
def test_non_string_formula_refused(value):
    with pytest.raises(FormulaError, match="formula must be a string"):
        Formula(value)


@pytest.mark.parametrize("t", ["abc", [1 + 2j], [True, False]])
def test_non_real_t_refused(t):
    with pytest.raises(FormulaError, match="t must be a real number"):
        evaluate("t", t)


# ------------------------------------------------------------ evaluate_entry

def test_entry_number():
    got = evaluate_entry(0.3, T)
    assert got.dtype == np.float64 and got.shape == (5,)
    assert np.all(got == 0.3)
    np.testing.assert_array_equal(evaluate_entry(2, [[0, 1]]), [[2.0, 2.0]])
    np.testing.assert_array_equal(evaluate_entry(np.float32(0.5), T), np.full(5, 0.5))
    assert evaluate_entry(7, 0.0).shape == ()


def test_entry_string():
    np.testing.assert_allclose(evaluate_entry("0.1*t + 1", T), 0.1 * T + 1, rtol=1e-15)


@pytest.mark.parametrize("value, match", [
    (True, "got bool"),
    (np.True_, "got bool"),
    ([1, 2], "got list"),
    (None, "got NoneType"),
    ({"a": 1}, "got dict"),
    (1 + 2j, "got complex"),
])
def test_entry_wrong_type_refused(value, match):
    with pytest.raises(FormulaError, match="^value: expected a number or a formula string, " + match):
        evaluate_entry(value, T)


@pytest.mark.parametrize("value", [float("inf"), float("-inf"), float("nan"), 10 ** 400])
def test_entry_non_finite_number_refused(value):
    with pytest.raises(FormulaError, match="^gain: number .* is not finite"):
        evaluate_entry(value, T, where="gain")


def test_entry_where_prefix_on_formula_errors():
    with pytest.raises(FormulaError, match=r"^scenario\.a\[2\]: formula 'x': name 'x' is not allowed"):
        evaluate_entry("x", T, where="scenario.a[2]")
    with pytest.raises(FormulaError, match=r"^noise: formula 'log\(t\)': gives non-finite values \(-inf\) at t = 0"):
        evaluate_entry("log(t)", T, where="noise")
    with pytest.raises(FormulaError, match=r"^drive: .*attribute access"):
        evaluate_entry("t.tofile('x')", T, where="drive")
