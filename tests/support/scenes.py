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
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML for {v!r}")


def to_toml(data: dict, prefix: str = "") -> str:
    """TOML text of nested dicts: plain keys first, then [tables] and [[arrays of tables]];
    dicts under "params", "surface", "fibers" and "rotation" stay inline."""
    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict) and k not in ("params", "surface", "fibers", "rotation", "regions"):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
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


# Scene texts more than one test file runs (the durable runs and their USD export).
# A box swinging under gravity from a shaken attachment: inertia carries velocity across frames.
SWINGING_BOX = """
name = "box"
[mesh]
generator = "grid_box"
params = { n = [6, 3, 3] }
[[materials]]
model = "snh"
youngs_modulus = 200.0
poisson_ratio = 0.3
density = 2.0
[time]
mode = "dynamic"
frames = 60
dt = 0.05
substeps = 2
[effects.elasticity]
[effects.inertia]
[effects.gravity]
g = [0.0, 0.0, -9.81]
[[effects.attachments]]
where = "x[0] < 1e-9"
displacement = ["0.0", "0.0", "0.2 * sin(3 * t)"]
[output]
png_frames = []
"""

# Static stretch whose load jumps at frame 3 (t = 0.8): frames 0-2 converge in 3 Newton
# iterations, frame 3 needs more than the 4 allowed.
FAILS_AT_3 = """
name = "fail"
[mesh]
generator = "grid_box"
params = { n = [3, 2, 2] }
[[materials]]
model = "snh"
youngs_modulus = 10.0
poisson_ratio = 0.3
[solver]
max_iterations = 4
[time]
frames = 5
[effects.elasticity]
[[effects.attachments]]
where = "x[0] < 1e-9"
[[effects.attachments]]
where = "x[0] > 1 - 1e-9"
components = [0]
displacement = ["0.05 * t + 1.5 * (t > 0.7)"]
"""
