"""Scene-file validation primitives: each validator returns the cleaned value or raises, and a
``Table`` turns the first problem into a ``SceneError`` naming the file and the dotted key.
Effects declare their schemas with these; nothing here knows any effect."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable


class SceneError(ValueError):
    pass


# -- schema helpers: each validator returns the cleaned value or raises ValueError -----------------

def number(lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, integer=False):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
            raise ValueError(f"expected {'an integer' if integer else 'a number'}, got {v!r}")
        if not math.isfinite(v):
            raise ValueError(f"must be finite, got {v!r}")
        if v < lo or (lo_open and v == lo) or v > hi or (hi_open and v == hi):
            lb = "(" if lo_open else "["
            rb = ")" if hi_open else "]"
            raise ValueError(f"must lie in {lb}{lo}, {hi}{rb}, got {v!r}")
        return v if integer else float(v)
    return check


def choice(*options):
    def check(v):
        if not any(v is o or (type(v) is type(o) and v == o) for o in options):
            raise ValueError(f"must be one of {', '.join(map(repr, options))}, got {v!r}")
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
            raise ValueError(f"expected {' or '.join(t.__name__ for t in types)}, got {v!r}")
        return v
    return check


def vector(n=3):
    def check(v):
        if not isinstance(v, list) or len(v) != n:
            raise ValueError(f"expected a list of {n} numbers, got {v!r}")
        return [number()(x) for x in v]
    return check


def list_of(item):
    def check(v):
        if not isinstance(v, list):
            raise ValueError(f"expected a list, got {v!r}")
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
            raise SceneError(f"{file}: [{where}] must be a table, got {v!r}")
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

    def __call__(self, v, where, file):
        if isinstance(v, dict):
            v = [v]
        if not isinstance(v, list):
            raise SceneError(f"{file}: '{where}' must be an array of tables")
        return [self.table(item, f"{where}[{i}]", file) for i, item in enumerate(v)]


def _join(a, b):
    return f"{a}.{b}" if a else b
