"""Scene expressions: a small arithmetic language over numpy arrays, parsed and checked, never run
as Python.

Scene keys such as ``where = "x[0] < 1e-9"`` or ``displacement = ["0.2 * t"]`` hold expressions of
the names their field documents (``x``: rest positions, ``x[0]`` = X, ``x[1]`` = Y, ``x[2]`` = Z,
an array of points; ``t``: the time or load parameter). The text is parsed with
``ast.parse(text, mode="eval")``, every node is checked against the grammar below, and the tree is
turned into nested closures that call numpy. Nothing reaches ``eval``, ``exec``, attributes or
builtins, so a scene cannot import modules, open files or walk ``__subclasses__``.

Grammar (everything not listed is refused with a `SceneError` naming the key and the column)::

    expr    := expr "if" expr "else" expr          elementwise: numpy.where(cond, a, b)
             | expr ("or" | "and") expr            elementwise logical_or / logical_and
             | "not" expr | "~" expr               elementwise logical_not
             | expr ("&" | "|") expr               elementwise logical_and / logical_or
             | expr CMP expr [CMP expr ...]        chained: a < b < c is (a < b) and (b < c)
             | expr ("+" | "-" | "*" | "/" | "//" | "%" | "**") expr
             | ("+" | "-") expr
             | FUNCTION "(" expr {"," expr} ")"    positional arguments, exact count
             | NAME | VECTOR "[" INDEX "]" | NUMBER | "True" | "False" | "pi" | "e"
             | "(" expr ")"
    CMP     := "<" | "<=" | ">" | ">=" | "==" | "!="
    NAME    := a scalar name the field provides (e.g. t)
    VECTOR  := a vector name the field provides (e.g. x), indexed by INDEX = 0, 1 or 2
    NUMBER  := an int or float literal (evaluated as float64)

Functions (numpy, elementwise, arity checked when the scene is read):

    1 argument:  sin cos tan arcsin arccos arctan sinh cosh tanh exp log log10 sqrt abs
                 floor ceil sign
    2 arguments: arctan2(y, x) hypot(a, b) minimum(a, b) maximum(a, b)
    3 arguments: where(cond, a, b) clip(v, lo, hi) smoothstep(edge0, edge1, v)
                 (smoothstep: s = clip((v - edge0) / (edge1 - edge0), 0, 1), s² (3 − 2 s))

Limits: at most `MAX_LENGTH` characters, brackets and syntax nested at most `MAX_DEPTH` deep,
at most `MAX_NODES` syntax nodes, and ``**`` with a constant exponent |p| ≤ `MAX_EXPONENT`.
Sub-expressions without names are folded when compiling, so ``9**9**9`` or ``1e308 * 10`` are
refused at once instead of being computed. At evaluation, overflow is an error; division by zero
and invalid operations give inf / nan, which the caller checks where it matters; a comparison,
``not`` or choice (``if``/``where``) on a NaN gives NaN, not False, so the undefined stays
visible to the caller (``sqrt(x[0] - 0.5) < 1`` is NaN for x[0] < 0.5); ``and``/``or`` (and
``&``/``|``) are NaN only where the defined operands do not decide them.

API: `compile_expression` (reusable `Expression`), `evaluate` (numbers pass through, strings are
compiled once through a cache and evaluated) and `check` (compile only, for scene validation).
Names are declared as a mapping name -> "scalar" | "vector"; `POSITION`, `TIME` and
`POSITION_TIME` are the declarations the scene fields use.
"""
from __future__ import annotations

import ast
import functools
import types
from typing import Any, Callable, Mapping

import numpy as np

from fem_skin.trimesh.geometry import smoothstep

from fem_skin.config.schema import SceneError

MAX_LENGTH = 2000
MAX_DEPTH = 50
MAX_NODES = 1000
MAX_EXPONENT = 64
VECTOR_LENGTH = 3          # a vector name is a 3D point (array): x[0], x[1], x[2]

POSITION = {"x": "vector"}
TIME = {"t": "scalar"}
POSITION_TIME = {"x": "vector", "t": "scalar"}


def _smoothstep(edge0, edge1, v):
    return smoothstep((v - edge0) / (edge1 - edge0))


def _undefined_on_nan(fn, conditions: int | None = None):
    """``fn`` over conditions (its first ``conditions`` operands, all by default), NaN where
    one of them is NaN: a comparison or a choice on an undefined value is undefined, not false
    (numpy makes NaN < 1 False and NaN true in a logical and, so ``sqrt(x[0] - 0.5) < 1`` would
    select points quietly where it means nothing)."""
    def run(*vs):
        out = fn(*vs)
        tested = vs if conditions is None else vs[:conditions]
        nan = [np.isnan(v) for v in tested if np.asarray(v).dtype.kind == "f"]
        if nan:
            bad = functools.reduce(np.logical_or, nan)
            if np.any(bad):
                return np.where(bad, np.nan, out)
        return out
    return run


def _kleene(fn, decides: bool):
    """A logical and (``decides`` = False) or or (True) over operands that may be NaN: an operand
    equal to ``decides`` settles the result wherever the others are undefined (x[0] > 0.5 and
    sqrt(x[0] - 0.5) > 0 is False, not NaN, for x[0] <= 0.5); otherwise NaN stays NaN."""
    def undefined(v):
        return np.isnan(v) if np.asarray(v).dtype.kind == "f" else np.zeros(np.shape(v), bool)

    def run(*vs):
        out = functools.reduce(fn, vs)
        nan = [undefined(v) for v in vs]
        anywhere = functools.reduce(np.logical_or, nan)
        if not np.any(anywhere):
            return out
        settled = functools.reduce(np.logical_or, [
            ~u & ((np.asarray(v) != 0) == decides) for v, u in zip(vs, nan)])
        return np.where(settled, float(decides), np.where(anywhere, np.nan, out))
    return run


FUNCTIONS: dict[str, tuple[Callable, int]] = {
    **{name: (getattr(np, name), 1) for name in (
        "sin", "cos", "tan", "arcsin", "arccos", "arctan", "sinh", "cosh", "tanh", "exp", "log",
        "log10", "sqrt", "abs", "floor", "ceil", "sign")},
    **{name: (getattr(np, name), 2) for name in ("arctan2", "hypot", "minimum", "maximum")},
    "where": (_undefined_on_nan(np.where, 1), 3), "clip": (np.clip, 3), "smoothstep": (_smoothstep, 3),
}
CONSTANTS = {"pi": np.float64(np.pi), "e": np.float64(np.e)}

_BINARY = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.true_divide,
           ast.FloorDiv: np.floor_divide, ast.Mod: np.mod, ast.Pow: np.power,
           ast.BitAnd: _kleene(np.logical_and, False), ast.BitOr: _kleene(np.logical_or, True)}
_UNARY = {ast.UAdd: np.positive, ast.USub: np.negative, ast.Not: _undefined_on_nan(np.logical_not),
          ast.Invert: _undefined_on_nan(np.logical_not)}
_COMPARE = {ast.Lt: np.less, ast.LtE: np.less_equal, ast.Gt: np.greater,
            ast.GtE: np.greater_equal, ast.Eq: np.equal, ast.NotEq: np.not_equal}
_BOOL = {ast.And: np.logical_and, ast.Or: np.logical_or}

_SYMBOLS = {ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>", ast.BitXor: "^"}
# Words for the constructs that are refused, so the message says what was written.
_REFUSED_WORDS = {
    ast.Attribute: "attribute access", ast.Lambda: "lambda", ast.NamedExpr: "assignment ':='",
    ast.ListComp: "list comprehension", ast.SetComp: "set comprehension",
    ast.DictComp: "dict comprehension", ast.GeneratorExp: "generator expression",
    ast.List: "list", ast.Tuple: "tuple", ast.Set: "set", ast.Dict: "dict",
    ast.JoinedStr: "f-string", ast.FormattedValue: "f-string", ast.Starred: "starred argument",
    ast.Slice: "slice", ast.Await: "await", ast.Yield: "yield", ast.YieldFrom: "yield",
}
# Run-time floating-point policy: overflow is an error, inf / nan from division are returned.
_ERRSTATE = dict(over="raise", divide="ignore", invalid="ignore", under="ignore")


class _Refused(Exception):
    """A construct outside the grammar: message and the node (for its column)."""

    def __init__(self, message: str, node=None):   # node: anything with lineno, col_offset
        super().__init__(message)
        self.node = node


class _Folded:
    """A sub-expression without names, computed when compiling."""
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


def _scalar(v):
    return v[()] if isinstance(v, np.ndarray) and v.ndim == 0 else v


def _names_key(names: Mapping[str, str]) -> tuple[tuple[str, str], ...]:
    for name, kind in names.items():
        if kind not in ("scalar", "vector"):
            raise ValueError(f"name {name!r}: kind must be 'scalar' or 'vector', got {kind!r}")
        if not name.isidentifier() or name in CONSTANTS or name in FUNCTIONS:
            raise ValueError(f"name {name!r} is not an identifier or clashes with a constant or "
                             f"function of scene expressions")
    return tuple(sorted(names.items()))


def _check_size(text: str):
    """Length, characters and bracket nesting before parsing, so the parser never recurses
    deeply and never reads a look-alike: Python folds identifiers by NFKC, so a fullwidth 'ｘ' or
    a bold '𝐱' would silently be the name x."""
    if len(text) > MAX_LENGTH:
        raise _Refused(f"expression is {len(text)} characters long, more than {MAX_LENGTH}")
    other = next((i for i, ch in enumerate(text) if not (ch.isascii() and (ch.isprintable() or ch in "\t\n"))), None)
    if other is not None:
        raise _Refused(f"character {text[other]!r} (U+{ord(text[other]):04X}, col {other + 1}) is "
                       f"not allowed: expressions are printable ASCII")
    depth = 0
    for i, ch in enumerate(text):
        depth += ch in "([{"
        depth -= ch in ")]}"
        if depth > MAX_DEPTH:
            raise _Refused(f"brackets nested more than {MAX_DEPTH} deep (col {i + 1})")


def _check_tree(tree: ast.AST):
    """Node count and nesting depth, walked without recursion. Depth counts the expressions
    (operators, calls, names, numbers) nested in each other, not the parser's bookkeeping nodes
    (load contexts, operator tokens), which carry no position for the message either."""
    stack, count = [(tree.body, 1)], 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if depth > MAX_DEPTH:
            raise _Refused(f"expression nested more than {MAX_DEPTH} deep", node)
        if count > MAX_NODES:
            raise _Refused(f"expression has more than {MAX_NODES} parts", node)
        stack.extend((child, depth + isinstance(child, ast.expr))
                     for child in ast.iter_child_nodes(node) if hasattr(child, "lineno"))


class _Compiler:
    """One pass over a checked tree: each node becomes a _Folded value or a closure env -> value."""

    def __init__(self, text: str, names: dict[str, str]):
        self.text, self.names, self.used = text, names, set()

    def build(self, node: ast.AST):
        method = getattr(self, "_" + type(node).__name__, None)
        if isinstance(node, ast.Attribute):     # point the column at the '.', not at the object
            dot = types.SimpleNamespace(lineno=node.end_lineno,
                                        col_offset=node.end_col_offset - len(node.attr) - 1)
            raise _Refused(f"{self._describe(node)} is not allowed", dot)
        if method is None:
            raise _Refused(f"{self._describe(node)} is not allowed", node)
        return method(node)

    def _describe(self, node) -> str:
        word = _REFUSED_WORDS.get(type(node))
        if isinstance(node, ast.Attribute):
            return f"attribute access '.{node.attr}'"
        if isinstance(node, ast.BinOp):
            word = f"operator '{_SYMBOLS.get(type(node.op), type(node.op).__name__)}'"
        if isinstance(node, ast.Compare):
            word = "comparison 'is'/'in'"
        segment = ast.get_source_segment(self.text, node) or ""
        segment = segment if len(segment) <= 40 else segment[:37] + "..."
        return f"{word or type(node).__name__} {segment!r}"

    # -- leaves --------------------------------------------------------------------------------

    def _Constant(self, node):
        v = node.value
        if isinstance(v, bool):                 # True / False are the numbers 1 and 0
            return _Folded(np.float64(v))
        if isinstance(v, (int, float)):
            try:
                return _Folded(np.float64(v))
            except OverflowError:
                raise _Refused("number literal too large", node) from None
        kind = {str: "string", bytes: "bytes", complex: "complex number"}.get(type(v), repr(v))
        raise _Refused(f"{kind} literal {ast.get_source_segment(self.text, node)!r} is not "
                       f"allowed (numbers only)", node)

    def _Name(self, node):
        name = node.id
        if name in CONSTANTS:
            return _Folded(CONSTANTS[name])
        if name in FUNCTIONS:
            raise _Refused(f"function '{name}' must be called, e.g. {name}(...)", node)
        kind = self.names.get(name)
        if kind is None:
            provided = ", ".join(sorted(self.names)) or "none"
            raise _Refused(f"unknown name '{name}' (names here: {provided}; constants: pi, e)",
                           node)
        if kind == "vector":
            raise _Refused(f"'{name}' is a point: use {name}[0], {name}[1] or {name}[2]", node)
        self.used.add(name)
        return lambda env: env[name]

    def _Subscript(self, node):
        target, index = node.value, node.slice
        if isinstance(target, ast.Name) and target.id not in self.names:
            self.build(target)                # refuses the unknown name with its own message
        if not (isinstance(target, ast.Name) and self.names.get(target.id) == "vector"):
            raise _Refused(f"subscript {ast.get_source_segment(self.text, node)!r} is not "
                           f"allowed (only a point name such as x[0])", node)
        if not (isinstance(index, ast.Constant) and type(index.value) is int
                and 0 <= index.value < VECTOR_LENGTH):
            raise _Refused(f"index {ast.get_source_segment(self.text, index)!r} of "
                           f"'{target.id}' must be 0, 1 or 2", index)
        name, i = target.id, index.value
        self.used.add(name)
        return lambda env: env[name][i]

    # -- operators -----------------------------------------------------------------------------

    def _BinOp(self, node):
        fn = _BINARY.get(type(node.op))
        if fn is None:
            raise _Refused(f"{self._describe(node)} is not allowed", node)
        left, right = self.build(node.left), self.build(node.right)
        if fn is np.power and isinstance(right, _Folded) and not abs(right.value) <= MAX_EXPONENT:
            raise _Refused(f"exponent {right.value:g} is too large (|p| <= {MAX_EXPONENT})",
                           node.right)
        return self._apply(fn, [left, right], node)

    def _UnaryOp(self, node):
        return self._apply(_UNARY[type(node.op)], [self.build(node.operand)], node)

    def _BoolOp(self, node):
        run = _kleene(_BOOL[type(node.op)], isinstance(node.op, ast.Or))
        return self._apply(run, [self.build(v) for v in node.values], node)

    def _Compare(self, node):
        if any(type(op) not in _COMPARE for op in node.ops):
            raise _Refused(f"{self._describe(node)} is not allowed", node)
        ops = [_COMPARE[type(op)] for op in node.ops]

        def chained(*vs):
            pairs = [op(a, b) for op, a, b in zip(ops, vs, vs[1:])]
            return functools.reduce(np.logical_and, pairs)
        return self._apply(_undefined_on_nan(chained),
                           [self.build(v) for v in [node.left, *node.comparators]], node)

    def _IfExp(self, node):
        parts = [self.build(n) for n in (node.test, node.body, node.orelse)]
        return self._apply(_undefined_on_nan(np.where, 1), parts, node)

    def _Call(self, node):
        func = node.func
        if not isinstance(func, ast.Name):
            raise _Refused(f"calling {ast.get_source_segment(self.text, func)!r} is not allowed "
                           f"(only the listed functions, by name)", func)
        if func.id not in FUNCTIONS:
            raise _Refused(f"'{func.id}' is not a function of scene expressions (functions: "
                           f"{', '.join(sorted(FUNCTIONS))})", func)
        for kw in node.keywords:
            shown = f"{kw.arg}=" if kw.arg else "**"
            raise _Refused(f"keyword argument '{shown}' is not allowed in {func.id}()", kw)
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise _Refused(f"starred argument in {func.id}() is not allowed", arg)
        fn, arity = FUNCTIONS[func.id]
        if len(node.args) != arity:
            raise _Refused(f"{func.id}() takes {arity} argument{'s' * (arity > 1)}, "
                           f"got {len(node.args)}", node)
        return self._apply(fn, [self.build(a) for a in node.args], node)

    def _apply(self, fn, parts, node):
        """Fold when every part is constant (errors refuse the text now), else a closure."""
        if all(isinstance(p, _Folded) for p in parts):
            try:
                with np.errstate(**_ERRSTATE):
                    return _Folded(_scalar(fn(*(p.value for p in parts))))
            except FloatingPointError as e:
                raise _Refused(f"constant {ast.get_source_segment(self.text, node)!r} "
                               f"overflows ({e})", node) from None
            except Exception as e:
                raise _Refused(f"constant {ast.get_source_segment(self.text, node)!r} "
                               f"fails: {e}", node) from None
        runs = [(lambda env, v=p.value: v) if isinstance(p, _Folded) else p for p in parts]
        return lambda env: fn(*[run(env) for run in runs])


@functools.lru_cache(maxsize=512)
def _compiled(text: str, names: tuple[tuple[str, str], ...]):
    """(closure or _Folded, used names) for a stripped text; raises _Refused or SyntaxError."""
    tree = ast.parse(text, mode="eval")
    _check_tree(tree)
    compiler = _Compiler(text, dict(names))
    return compiler.build(tree.body), frozenset(compiler.used)


def _column(text: str, node: ast.AST, shift: int) -> str:
    """'col N' (1-based characters; ast gives UTF-8 byte offsets) or 'line L, col N'."""
    line = text.splitlines()[node.lineno - 1] if text else ""
    col = len(line.encode()[:node.col_offset].decode("utf-8", "replace")) + 1
    return f"col {col + shift}" if node.lineno == 1 else f"line {node.lineno}, col {col}"


def _shown(text: str) -> str:
    return repr(text if len(text) <= 80 else text[:77] + "...")


class Expression:
    """A compiled scene expression; call it with the declared names: ``expr(x=X.T, t=0.5)``."""

    def __init__(self, text: str, where: str, names: Mapping[str, str]):
        self.text, self.where, self.names = text, where, dict(names)
        body = text.lstrip(" \t")           # 'expr: 1e3' leaves a leading blank
        shift = len(text) - len(body)
        key = _names_key(self.names)
        try:
            _check_size(text)
            self._run, self.used = _compiled(body, key)
        except _Refused as e:
            col = f" ({_column(body, e.node, shift)})" if e.node is not None else ""
            raise SceneError(f"{where}: {e}{col} in {_shown(text)}") from None
        except SyntaxError as e:
            col = f" (col {e.offset + shift})" if e.offset and (e.lineno or 1) == 1 else ""
            raise SceneError(f"{where}: cannot parse {_shown(text)}: {e.msg}{col}") from None
        except (ValueError, RecursionError, MemoryError) as e:   # null bytes, parser limits
            raise SceneError(f"{where}: cannot parse {_shown(text)}: {e}") from None

    @property
    def constant(self) -> bool:
        """True when the expression uses no name (its value is known without evaluation)."""
        return isinstance(self._run, _Folded)

    def __call__(self, **values: Any):
        undeclared = set(values) - set(self.names)
        if undeclared:
            raise TypeError(f"{self.where}: values {sorted(undeclared)} are not declared names")
        missing = self.used - set(values)
        if missing:
            raise SceneError(f"{self.where}: {_shown(self.text)} uses {', '.join(sorted(missing))}"
                             f", which this field does not provide")
        if self.constant:
            return self._run.value
        env = {k: np.asarray(v, dtype=float) for k, v in values.items()}
        for name, v in env.items():
            if self.names[name] == "vector" and (v.ndim == 0 or v.shape[0] != VECTOR_LENGTH):
                raise SceneError(f"{self.where}: '{name}' must have shape (3, ...) (pass X.T for "
                                 f"points X of shape (n, 3)), got {v.shape}")
        try:
            with np.errstate(**_ERRSTATE):
                return _scalar(self._run(env))
        except Exception as e:
            raise SceneError(f"{self.where}: evaluating {_shown(self.text)} failed: {e}") from None

    def __repr__(self):
        return f"Expression({self.text!r}, names={sorted(self.names)})"


def compile_expression(text: str, where: str, names: Mapping[str, str]) -> Expression:
    """Parse and check `text` against the grammar; `where` prefixes every error message
    (e.g. "scene.toml: key 'effects.attachments[0].where'")."""
    if not isinstance(text, str):
        raise SceneError(f"{where}: expected an expression string, got {text!r}")
    return Expression(text, where, names)


def check(value, where: str, names: Mapping[str, str]) -> None:
    """Scene validation: compile a string (refusals raise SceneError); other values pass."""
    if isinstance(value, str):
        compile_expression(value, where, names)


def evaluate(value, where: str, names: Mapping[str, str], **values):
    """A number unchanged, or the value of the expression string `value` at `values`."""
    if not isinstance(value, str):
        return value
    return compile_expression(value, where, names)(**values)
