"""Scenes written from Python dicts, the way a user writes a TOML file.

``make_scene(tmp_path, {...})`` fills what a test does not care about (a small grid box, one SNH
material, the elasticity effect), so tests state only the keys they are about and scenes go
through the same loader as a user's file.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

DEFAULTS = {
    "mesh": {"generator": "grid_box", "params": {"n": [2, 2, 2]}},
    "materials": [{"model": "snh", "youngs_modulus": 1.0, "poisson_ratio": 0.3}],
    "effects": {"elasticity": {}},
}


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)      # TOML takes any character, escapes like JSON
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML for {v!r}")


def _key(k: str) -> str:
    """A bare key, or a quoted one where TOML needs it (a test may name any key)."""
    return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else json.dumps(k)


INLINE = ("params", "surface", "fibers", "rotation", "regions", "petsc_options")


def to_toml(data: dict, prefix: str = "") -> str:
    """TOML text of nested dicts: plain keys first, then [tables] and [[arrays of tables]];
    dicts under the INLINE keys ("params", "surface", "fibers", …) stay inline."""
    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict) and k not in INLINE:
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{_key(k)} = {_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{_key(k)}"
        if isinstance(v, list):
            for item in v:
                out += f"[[{name}]]\n" + to_toml(item, name + ".")
        else:
            out += f"[{name}]\n" + to_toml(v, name + ".")
    return out


def make_scene(tmp_path: Path, scene: dict, name: str = "scene", defaults: bool = True) -> Path:
    data = copy.deepcopy(DEFAULTS) if defaults else {}
    for k, v in scene.items():
        if k == "effects" and defaults:
            data["effects"].update(v)
        else:
            data[k] = v
    data.setdefault("name", name)
    path = Path(tmp_path) / f"{name}.toml"
    path.write_text(to_toml({"name": data.pop("name"), **data}))
    return path
