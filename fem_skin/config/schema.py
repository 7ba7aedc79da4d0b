"""Scene-file validation primitives: each validator returns the cleaned value or raises, and a
``Table`` turns the first problem into a ``SceneError`` naming the file and the dotted key.
Effects declare their schemas with these; nothing here knows any effect."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable


class SceneError(ValueError):
    pass


# The largest coefficient an energy may multiply (a modulus, a density over the time step squared,
# a stiffness): element Hessians and rest energies multiply two of them (SNH's μ²/2λ), so each
# must leave its square finite. Measured: every model runs at E = 1e150 and E = 1e-300; at 1e200
# co-rotated and ARAP overflow in their SVD terms, at 1e308 the generated C holds inf.
MAX_COEFFICIENT = 1e150


def shown(v, limit: int = 60) -> str:
    """repr of a scene value, cut to ``limit`` characters (a 400-digit number stays one line)."""
    text = repr(v)
    return text if len(text) <= limit else f"{text[:limit - 3]}... ({len(text)} characters)"


# -- schema helpers: each validator returns the cleaned value or raises ValueError -----------------

def number(lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, integer=False):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
            raise ValueError(f"expected {'an integer' if integer else 'a number'}, got {shown(v)}")
        if not finite(v):
            raise ValueError(f"must be finite, got {shown(v)}")
        if v < lo or (lo_open and v == lo) or v > hi or (hi_open and v == hi):
            lb = "(" if lo_open else "["
            rb = ")" if hi_open else "]"
            raise ValueError(f"must lie in {lb}{lo:g}, {hi:g}{rb}, got {shown(v)}")
        return v if integer else float(v)
    return check


def finite(v) -> bool:
    """A finite number that a float64 holds (a Python int past 1.8e308 is not)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def coefficient():
    """A positive coefficient of an energy, at most MAX_COEFFICIENT."""
    return number(0, MAX_COEFFICIENT, lo_open=True)


# A run's name becomes file names inside --out (NAME.xdmf, NAME.h5, NAME_frame0000.png): a plain
# name, never a path (no '/', '..' or leading '.') and nothing a shell or file system mangles.
PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,99}")


def plain_name(v):
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {shown(v)}")
    if not PLAIN_NAME.fullmatch(v) or ".." in v:
        raise ValueError(f"{shown(v)} is not a plain file name (1 to 100 of the ASCII letters, "
                         f"digits and _ . + -, not starting with '.' or '-', no '..'): the "
                         f"outputs are named after it inside --out")
    return v


def choice(*options):
    def check(v):
        if not any(v is o or (type(v) is type(o) and v == o) for o in options):
            raise ValueError(f"must be one of {', '.join(map(repr, options))}, got {shown(v)}")
        return v
    return check


def key_of(registry):
    """``choice`` over the keys of ``registry`` (sorted) as they are when a scene is checked, so an
    entry registered after import (a model, an anchor updater) is accepted too."""
    def check(v):
        return choice(*sorted(registry))(v)
    return check


def of_type(*types):
    def check(v):
        if not isinstance(v, types) or isinstance(v, bool) and bool not in types:
            raise ValueError(f"expected {' or '.join(t.__name__ for t in types)}, got {shown(v)}")
        return v
    return check


def vector(n=3):
    def check(v):
        if not isinstance(v, list) or len(v) != n:
            raise ValueError(f"expected a list of {n} numbers, got {shown(v)}")
        return [number()(x) for x in v]
    return check


def list_of(item):
    def check(v):
        if not isinstance(v, list):
            raise ValueError(f"expected a list, got {shown(v)}")
        return [item(x) for x in v]
    return check


@dataclass
class Table:
    """A TOML table: required and optional keys with validators (or nested Tables)."""
    required: dict
    optional: dict
    open_keys: Callable[[str, Any], Any] | None = None   # validator for keys not listed

    def __call__(self, v, where: str, file: str):
        if not isinstance(v, dict):
            raise SceneError(f"{file}: [{where}] must be a table, got {shown(v)}")
        out = {}
        for key in v:
            if key not in self.required and key not in self.optional and self.open_keys is None:
                known = ", ".join(sorted({**self.required, **self.optional}))
                raise SceneError(f"{file}: unknown key '{_join(where, key)}' (known keys: {known})")
        for key, check in self.required.items():
            if key not in v:
                raise SceneError(f"{file}: missing required key '{_join(where, key)}'")
        for key, val in v.items():
            check = self.required.get(key) or self.optional.get(key)
            if check is None:
                out[key] = self.open_keys(_join(where, key), val)
            else:
                out[key] = apply_check(check, val, _join(where, key), file)
        return out


def apply_check(check, val, where, file):
    if isinstance(check, Table):
        return check(val, where, file)
    if isinstance(check, ListOfTables):
        return check(val, where, file)
    try:
        return check(val)
    except ValueError as e:
        raise SceneError(f"{file}: key '{where}': {e}") from None


@dataclass
class ListOfTables:
    table: Table
    min_items: int = 0          # 1: an empty array is a no-op the user did not mean

    def __call__(self, v, where, file):
        if isinstance(v, dict):
            v = [v]
        if not isinstance(v, list):
            raise SceneError(f"{file}: '{where}' must be an array of tables")
        if len(v) < self.min_items:
            raise SceneError(f"{file}: '{where}' needs at least {self.min_items} table"
                             f"{'s' * (self.min_items > 1)}, got an empty array")
        return [self.table(item, f"{where}[{i}]", file) for i, item in enumerate(v)]


def _join(a, b):
    return f"{a}.{b}" if a else b
