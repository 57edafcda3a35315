"""Safe evaluation of formula strings in the sample index ``t``.

Scenario files may give a quantity as a formula such as
``"0.237 - 0.27*exp(-2*t)"``. Such files are untrusted input, so formulas are
never passed to :func:`eval`. Instead the text is parsed with
``ast.parse(text, mode="eval")`` (which does not execute anything) and the tree
is checked against a strict whitelist and turned into numpy operations.

Allowed: numbers (int and float literals), the names ``t``, ``pi`` and ``e``,
binary ``+ - * / **``, unary ``+ -``, parentheses, and one-argument calls of
``abs cos exp log sin sqrt tan tanh``. Everything else is refused with a
:class:`FormulaError`.
"""

from __future__ import annotations

import ast
import math
from typing import Callable

import numpy as np

from masilc.errors import MasilcError

__all__ = ["FormulaError", "Formula", "evaluate", "evaluate_entry"]

MAX_LENGTH = 1000
MAX_DEPTH = 50

_NAMES = {"t": None, "pi": np.float64(np.pi), "e": np.float64(np.e)}
_FUNCTIONS = {
    "abs": np.abs, "cos": np.cos, "exp": np.exp, "log": np.log,
    "sin": np.sin, "sqrt": np.sqrt, "tan": np.tan, "tanh": np.tanh,
}
_BINARY = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
    ast.Div: np.true_divide, ast.Pow: np.power,
}
_UNARY = {ast.UAdd: np.positive, ast.USub: np.negative}
_OP_SYMBOLS = {
    ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<",
    ast.RShift: ">>", ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&",
    ast.Not: "not", ast.Invert: "~",
}
_NODE_NAMES = {
    ast.Attribute: "attribute access", ast.Subscript: "subscripting",
    ast.Tuple: "a tuple", ast.List: "a list", ast.Dict: "a dict",
    ast.Set: "a set", ast.ListComp: "a comprehension",
    ast.SetComp: "a comprehension", ast.DictComp: "a comprehension",
    ast.GeneratorExp: "a comprehension", ast.Lambda: "a lambda",
    ast.Compare: "a comparison", ast.BoolOp: "a boolean operator",
    ast.IfExp: "a conditional expression",
    ast.NamedExpr: "an assignment expression (:=)",
    ast.JoinedStr: "an f-string", ast.Starred: "starred arguments",
}

_Node = Callable[[np.ndarray], np.ndarray]


class FormulaError(MasilcError):
    """A formula is malformed, uses something not allowed, or is not finite."""


def _shorten(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _as_times(t) -> np.ndarray:
    arr = np.asarray(t)
    if arr.dtype.kind not in "iuf":
        raise FormulaError(f"t must be a real number or an array of real numbers, "
                           f"got dtype {arr.dtype}")
    return arr.astype(np.float64)


class Formula:
    """A parsed, validated formula in ``t``.

    Immutable; parse once, evaluate many times.

    Parameters
    ----------
    text : str
        The formula, e.g. ``"1.1*sin(pi*t/20) + 0.25*cos(pi*t/20)"``.

    Raises
    ------
    FormulaError
        If `text` is not a string, is empty or too long (more than 1000
        characters), does not parse, nests more than 50 levels deep, or uses
        anything outside the allowed grammar.

    Examples
    --------
    >>> import numpy as np
    >>> f = Formula("0.237 - 0.27*exp(-2*t)")
    >>> f(np.arange(3)).round(4)
    array([-0.033 ,  0.2005,  0.2321])
    >>> Formula("2")(np.zeros(2))
    array([2., 2.])
    """

    __slots__ = ("_text", "_root")

    def __init__(self, text: str):
        if not isinstance(text, str):
            raise FormulaError(f"formula must be a string, got {type(text).__name__}")
        object.__setattr__(self, "_text", text)
        if not text.strip():
            raise self._error("is empty")
        if len(text) > MAX_LENGTH:
            raise self._error(f"is too long ({len(text)} characters, at most {MAX_LENGTH})")
        try:
            tree = ast.parse(text.strip(), mode="eval")
        except SyntaxError as exc:
            raise self._error(f"syntax error: {exc.msg}") from None
        except (RecursionError, MemoryError, ValueError) as exc:
            raise self._error(f"cannot be parsed ({exc or type(exc).__name__})") from None
        try:
            root = self._build(tree.body, 1)
        except RecursionError:
            raise self._error(f"is nested too deeply (more than {MAX_DEPTH} levels)") from None
        object.__setattr__(self, "_root", root)

    def __setattr__(self, name, value):
        raise AttributeError("Formula objects are immutable")

    @property
    def text(self) -> str:
        """The formula text as given."""
        return self._text

    def _error(self, message: str) -> FormulaError:
        return FormulaError(f"formula {_shorten(self._text)!r}: {message}")

    def _build(self, node: ast.AST, depth: int) -> _Node:
        """Check `node` against the whitelist and return a numpy evaluator."""
        if depth > MAX_DEPTH:
            raise self._error(f"is nested too deeply (more than {MAX_DEPTH} levels)")
        if isinstance(node, ast.Constant):
            value = node.value
            if type(value) not in (int, float):
                raise self._error(f"{type(value).__name__} literal "
                                  f"{_shorten(repr(value), 20)} is not allowed "
                                  f"(only int and float numbers)")
            try:
                number = np.float64(value)
            except OverflowError:
                number = np.float64(math.inf)
            return lambda t: number
        if isinstance(node, ast.Name):
            if node.id not in _NAMES:
                raise self._error(f"name {node.id!r} is not allowed (allowed: t, pi, e)")
            constant = _NAMES[node.id]
            return (lambda t: t) if constant is None else (lambda t: constant)
        if isinstance(node, (ast.BinOp, ast.UnaryOp)) and type(node.op) in _OP_SYMBOLS:
            raise self._error(f"operator {_OP_SYMBOLS[type(node.op)]!r} is not allowed "
                              f"(allowed: + - * / ** and unary + -)")
        if isinstance(node, ast.BinOp):
            op = _BINARY[type(node.op)]
            left = self._build(node.left, depth + 1)
            right = self._build(node.right, depth + 1)
            return lambda t: op(left(t), right(t))
        if isinstance(node, ast.UnaryOp):
            uop = _UNARY[type(node.op)]
            operand = self._build(node.operand, depth + 1)
            return lambda t: uop(operand(t))
        if isinstance(node, ast.Call):
            return self._build_call(node, depth)
        what = _NODE_NAMES.get(type(node), f"syntax {type(node).__name__!r}")
        raise self._error(f"{what} is not allowed")

    def _build_call(self, node: ast.Call, depth: int) -> _Node:
        if isinstance(node.func, ast.Attribute):
            raise self._error("attribute access is not allowed")
        if not isinstance(node.func, ast.Name):
            raise self._error("only calls of allowed functions by name are allowed")
        name = node.func.id
        if name not in _FUNCTIONS:
            raise self._error(f"function {name!r} is not allowed "
                              f"(allowed: {', '.join(sorted(_FUNCTIONS))})")
        if node.keywords:
            raise self._error(f"function {name!r} takes no keyword arguments")
        if any(isinstance(arg, ast.Starred) for arg in node.args):
            raise self._error(f"function {name!r}: starred arguments are not allowed")
        if len(node.args) != 1:
            raise self._error(f"function {name!r} takes exactly one argument "
                              f"(got {len(node.args)})")
        func = _FUNCTIONS[name]
        arg = self._build(node.args[0], depth + 1)
        return lambda t: func(arg(t))

    def __call__(self, t) -> np.ndarray:
        """Evaluate at `t` (scalar or array-like); return a float64 array shaped like `t`.

        Raises
        ------
        FormulaError
            If `t` is not real-valued or the formula gives inf or nan anywhere.
        """
        times = _as_times(t)
        with np.errstate(all="ignore"):
            values = self._root(times)
        result = np.array(np.broadcast_to(values, times.shape), dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(result))
        if bad.size:
            i = bad[0]
            raise self._error(f"gives non-finite values ({result.flat[i]}) "
                              f"at t = {times.flat[i]:.10g}")
        return result

    def __repr__(self) -> str:
        return f"Formula({self._text!r})"

    def __eq__(self, other):
        return self._text == other._text if isinstance(other, Formula) else NotImplemented

    def __hash__(self):
        return hash((Formula, self._text))


def evaluate(text: str, t) -> np.ndarray:
    """Parse `text` as a :class:`Formula` and evaluate it at `t`.

    Examples
    --------
    >>> evaluate("2**3**2", 0)
    array(512.)
    """
    return Formula(text)(t)


def evaluate_entry(value, t, *, where: str = "value") -> np.ndarray:
    """Evaluate a scenario entry that is a number or a formula string.

    Parameters
    ----------
    value : int, float or str
        A finite number (not bool), giving a constant, or a formula in ``t``.
    t : scalar or array-like
        Sample indices.
    where : str, optional
        Where the entry comes from; prefixed to error messages.

    Returns
    -------
    numpy.ndarray
        float64 array shaped like `t`.

    Raises
    ------
    FormulaError
        With message ``f"{where}: ..."`` if `value` has the wrong type, is a
        non-finite number, or is a formula that is refused.

    Examples
    --------
    >>> evaluate_entry(1.5, [0, 1])
    array([1.5, 1.5])
    >>> evaluate_entry("t/2", [0, 1])
    array([0. , 0.5])
    """
    try:
        if isinstance(value, str):
            return Formula(value)(t)
        if isinstance(value, (bool, np.bool_)) or not isinstance(
                value, (int, float, np.integer, np.floating)):
            raise FormulaError(f"expected a number or a formula string, "
                               f"got {type(value).__name__}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise FormulaError(f"number {value!r} is not finite")
        return np.full(_as_times(t).shape, number)
    except FormulaError as exc:
        raise FormulaError(f"{where}: {exc}") from exc
