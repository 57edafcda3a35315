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

A formula may also be given other variables than ``t`` (``Formula(text,
variables=("t", "x1", "u"))``, as the nonlinear agents of scenario files
are): it is then evaluated with :meth:`Formula.evaluate` on a mapping of
arrays, and :meth:`Formula.render` writes it as a Python expression of
whitelisted operations only (for code generation, see
:mod:`masilc.system.nonlinear_formula`).
"""

from __future__ import annotations

import ast
import math
from typing import Callable, Mapping, Sequence

import numpy as np

from masilc.errors import MasilcError

__all__ = ["FormulaError", "Formula", "evaluate", "evaluate_entry", "FUNCTIONS"]

MAX_LENGTH = 1000
MAX_DEPTH = 50

_CONSTANTS = {"pi": np.float64(np.pi), "e": np.float64(np.e)}
_FUNCTIONS = {
    "abs": np.abs, "cos": np.cos, "exp": np.exp, "log": np.log,
    "sin": np.sin, "sqrt": np.sqrt, "tan": np.tan, "tanh": np.tanh,
}
_BINARY = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
    ast.Div: np.true_divide, ast.Pow: np.power,
}
_UNARY = {ast.UAdd: np.positive, ast.USub: np.negative}
_BINARY_SYMBOLS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_UNARY_SYMBOLS = {ast.UAdd: "+", ast.USub: "-"}
#: The function names a formula may call (the keys of the whitelist).
FUNCTIONS = tuple(sorted(_FUNCTIONS))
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

_Node = Callable[[dict], np.ndarray]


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
    """A parsed, validated formula in ``t`` (or in other named variables).

    Immutable; parse once, evaluate many times.

    Parameters
    ----------
    text : str
        The formula, e.g. ``"1.1*sin(pi*t/20) + 0.25*cos(pi*t/20)"``.
    variables : sequence of str, optional
        The names the formula may use besides ``pi`` and ``e`` (default:
        ``t`` alone).  Each must be an identifier other than ``pi``, ``e``
        and the function names.

    Raises
    ------
    FormulaError
        If `text` is not a string, is empty or too long (more than 1000
        characters), does not parse, nests more than 50 levels deep, or uses
        anything outside the allowed grammar (a name not in `variables`
        included).

    Examples
    --------
    >>> import numpy as np
    >>> f = Formula("0.237 - 0.27*exp(-2*t)")
    >>> f(np.arange(3)).round(4)
    array([-0.033 ,  0.2005,  0.2321])
    >>> Formula("2")(np.zeros(2))
    array([2., 2.])
    >>> g = Formula("x1 + 0.5*u", variables=("x1", "u"))
    >>> g.evaluate({"x1": np.array([1.0, 2.0]), "u": 2.0})
    array([2., 3.])
    >>> g.names
    ('x1', 'u')
    """

    __slots__ = ("_text", "_root", "_tree", "_variables", "_names")

    def __init__(self, text: str, variables: Sequence[str] = ("t",)):
        if not isinstance(text, str):
            raise FormulaError(f"formula must be a string, got {type(text).__name__}")
        object.__setattr__(self, "_text", text)
        variables = tuple(variables)
        for v in variables:
            if not isinstance(v, str) or not v.isidentifier() or v in _CONSTANTS or v in _FUNCTIONS:
                raise FormulaError(f"variable name {v!r}: expected an identifier other than "
                                   f"pi, e and {', '.join(FUNCTIONS)}")
        object.__setattr__(self, "_variables", variables)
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
        used: dict[str, None] = {}
        try:
            root = self._build(tree.body, 1, used)
        except RecursionError:
            raise self._error(f"is nested too deeply (more than {MAX_DEPTH} levels)") from None
        object.__setattr__(self, "_root", root)
        object.__setattr__(self, "_tree", tree.body)
        object.__setattr__(self, "_names", tuple(used))

    def __setattr__(self, name, value):
        raise AttributeError("Formula objects are immutable")

    @property
    def text(self) -> str:
        """The formula text as given."""
        return self._text

    @property
    def variables(self) -> tuple[str, ...]:
        """The variables the formula may use."""
        return self._variables

    @property
    def names(self) -> tuple[str, ...]:
        """The variables it does use, in order of first appearance."""
        return self._names

    def _error(self, message: str) -> FormulaError:
        return FormulaError(f"formula {_shorten(self._text)!r}: {message}")

    def _build(self, node: ast.AST, depth: int, used: dict) -> _Node:
        """Check `node` against the whitelist and return a numpy evaluator of an environment dict."""
        if depth > MAX_DEPTH:
            raise self._error(f"is nested too deeply (more than {MAX_DEPTH} levels)")
        if isinstance(node, ast.Constant):
            number = _literal(node, self._error)
            return lambda env: number
        if isinstance(node, ast.Name):
            if node.id in _CONSTANTS:
                constant = _CONSTANTS[node.id]
                return lambda env: constant
            if node.id not in self._variables:
                raise self._error(f"name {node.id!r} is not allowed "
                                  f"(allowed: {', '.join(self._variables + tuple(_CONSTANTS))})")
            name = node.id
            used[name] = None
            return lambda env: env[name]
        if isinstance(node, (ast.BinOp, ast.UnaryOp)) and type(node.op) in _OP_SYMBOLS:
            raise self._error(f"operator {_OP_SYMBOLS[type(node.op)]!r} is not allowed "
                              f"(allowed: + - * / ** and unary + -)")
        if isinstance(node, ast.BinOp):
            op = _BINARY[type(node.op)]
            left = self._build(node.left, depth + 1, used)
            right = self._build(node.right, depth + 1, used)
            return lambda env: op(left(env), right(env))
        if isinstance(node, ast.UnaryOp):
            uop = _UNARY[type(node.op)]
            operand = self._build(node.operand, depth + 1, used)
            return lambda env: uop(operand(env))
        if isinstance(node, ast.Call):
            return self._build_call(node, depth, used)
        what = _NODE_NAMES.get(type(node), f"syntax {type(node).__name__!r}")
        raise self._error(f"{what} is not allowed")

    def _build_call(self, node: ast.Call, depth: int, used: dict) -> _Node:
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
        arg = self._build(node.args[0], depth + 1, used)
        return lambda env: func(arg(env))

    def __call__(self, t) -> np.ndarray:
        """Evaluate at `t` (scalar or array-like); return a float64 array shaped like `t`.

        Only for a formula in ``t`` alone (the default `variables`).

        Raises
        ------
        FormulaError
            If `t` is not real-valued or the formula gives inf or nan anywhere.
        """
        if self._variables != ("t",):
            raise self._error(f"has the variables {', '.join(self._variables)}: evaluate it with evaluate()")
        times = _as_times(t)
        with np.errstate(all="ignore"):
            values = self._root({"t": times})
        result = np.array(np.broadcast_to(values, times.shape), dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(result))
        if bad.size:
            i = bad[0]
            raise self._error(f"gives non-finite values ({result.flat[i]}) "
                              f"at t = {times.flat[i]:.10g}")
        return result

    def evaluate(self, env: Mapping[str, object]) -> np.ndarray:
        """The values for the variables in `env` (numbers or float arrays that broadcast together).

        Floating-point exceptions are silent here (a log of a negative
        number gives nan): the caller checks finiteness where it knows
        what to report.

        Raises
        ------
        FormulaError
            If a variable the formula uses is missing from `env`.
        """
        missing = [v for v in self._names if v not in env]
        if missing:
            raise self._error(f"no value for {', '.join(missing)}")
        with np.errstate(all="ignore"):
            return np.asarray(self._root(env), dtype=np.float64)

    def render(self, names: Mapping[str, str], functions: str = "_f_",
               hoist: Callable[[str, frozenset], str | None] | None = None) -> str:
        """The formula as a fully parenthesised Python expression, for code generation.

        Only what the whitelist allowed appears: float literals
        (``repr`` of a finite float, or the name ``_INF`` for a literal that
        overflows), the target names ``names[v]`` of the variables, the
        constants as float literals, the operators ``+ - * /`` and unary
        ``+ -``, ``**`` as a call of ``{functions}pow(a, b)``, and each
        function ``f`` as a call of ``{functions}f(...)``.

        Parameters
        ----------
        names : mapping of str to str
            The identifier to write for each variable the formula uses.
        functions : str
            Prefix of the function names in the generated expression.
        hoist : callable, optional
            ``hoist(source, uses)`` is offered every largest subexpression
            that calls a function or takes a power, with the set of variables
            it uses; it returns an expression to write instead (e.g. a table
            look-up computed once outside a loop) or None to keep it.

        Examples
        --------
        >>> Formula("x1*exp(-2*t)", variables=("t", "x1")).render({"t": "v_t", "x1": "v_x1"})
        '(v_x1 * _f_exp(((-2.0) * v_t)))'
        """
        for v in self._names:
            target = names.get(v)
            if not isinstance(target, str) or not target.isidentifier():
                raise self._error(f"render: no identifier given for {v!r}")
        return _render(self._tree, names, functions, hoist)

    def __repr__(self) -> str:
        if self._variables == ("t",):
            return f"Formula({self._text!r})"
        return f"Formula({self._text!r}, variables={self._variables!r})"

    def __eq__(self, other):
        if not isinstance(other, Formula):
            return NotImplemented
        return self._text == other._text and self._variables == other._variables

    def __hash__(self):
        return hash((Formula, self._text, self._variables))


def _literal(node: ast.Constant, error) -> np.float64:
    """A whitelisted number literal as float64 (an int too large for a float is inf)."""
    value = node.value
    if type(value) not in (int, float):
        raise error(f"{type(value).__name__} literal {_shorten(repr(value), 20)} is not allowed "
                    f"(only int and float numbers)")
    try:
        return np.float64(value)
    except OverflowError:
        return np.float64(math.inf)


def _uses(node: ast.AST) -> tuple[frozenset, bool]:
    """The variables a checked tree uses, and whether it calls a function or takes a power."""
    if isinstance(node, ast.Name):
        return (frozenset() if node.id in _CONSTANTS else frozenset([node.id])), False
    if isinstance(node, ast.BinOp):
        (a, ca), (b, cb) = _uses(node.left), _uses(node.right)
        return a | b, ca or cb or isinstance(node.op, ast.Pow)
    if isinstance(node, ast.UnaryOp):
        return _uses(node.operand)
    if isinstance(node, ast.Call):
        return _uses(node.args[0])[0], True
    return frozenset(), False


def _render(node: ast.AST, names: Mapping[str, str], prefix: str, hoist=None) -> str:
    """Python source of a tree that :meth:`Formula._build` accepted."""
    if hoist is not None and not isinstance(node, (ast.Constant, ast.Name)):
        uses, costly = _uses(node)
        if costly:
            lifted = hoist(_render(node, names, prefix), uses)
            if lifted is not None:
                return lifted
    if isinstance(node, ast.Constant):
        number = float(_literal(node, FormulaError))
        return "_INF" if math.isinf(number) else repr(number)
    if isinstance(node, ast.Name):
        if node.id in _CONSTANTS:
            return repr(float(_CONSTANTS[node.id]))
        return names[node.id]
    if isinstance(node, ast.BinOp):
        left, right = _render(node.left, names, prefix, hoist), _render(node.right, names, prefix, hoist)
        if isinstance(node.op, ast.Pow):
            return f"{prefix}pow({left}, {right})"
        return f"({left} {_BINARY_SYMBOLS[type(node.op)]} {right})"
    if isinstance(node, ast.UnaryOp):
        return f"({_UNARY_SYMBOLS[type(node.op)]}{_render(node.operand, names, prefix, hoist)})"
    if isinstance(node, ast.Call):
        return f"{prefix}{node.func.id}({_render(node.args[0], names, prefix, hoist)})"
    raise FormulaError(f"cannot render {type(node).__name__}")   # unreachable: the tree was checked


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
