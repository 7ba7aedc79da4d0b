"""Scenes written from Python dicts, the way a user writes a TOML file.

``make_scene(tmp_path, {...})`` fills what a test does not care about (a small grid box, one SNH
material, the elasticity effect), so tests state only the keys they are about and scenes go
through the same loader as a user's file. The pieces many scenes share (a grid box, an SNH
material, a bar's supports, quiet output) are written once here; ``edited`` changes one key of a
scene, for the tests that refuse one bad value.
"""
from __future__ import annotations

import copy
import json
import re
from pathlib import Path


def grid_mesh(n, **params) -> dict:
    """[mesh] of the grid_box generator: ``n`` cells per axis, then size, origin ..."""
    return {"generator": "grid_box", "params": {"n": n, **params}}


def snh(youngs_modulus, poisson_ratio=0.3, **keys) -> dict:
    """One [[materials]] element of the stable neo-Hookean model (density, region ... in ``keys``)."""
    return {"model": "snh", "youngs_modulus": youngs_modulus, "poisson_ratio": poisson_ratio, **keys}


# Roller supports on the three coordinate planes through the origin: they remove the rigid modes
# and let every homogeneous diagonal stretch happen without a reaction.
ROLLERS = [{"where": f"x[{i}] < 1e-9", "components": [i]} for i in range(3)]

# Muscle fibers along x.
X_FIBERS = {"source": "axis", "axis": [1.0, 0.0, 0.0]}


def contraction(peak=0.3) -> dict:
    """[effects.activation] of fibers along x activated from 0 at t = 0 to ``peak`` at t = 1."""
    return {"fibers": X_FIBERS, "curve": [[0.0, 0.0], [1.0, peak]]}


# [output] of a run that writes no XDMF and no PNG.
NO_FILES = {"xdmf": False, "png_frames": []}


def pulled_face(displacement, length=1) -> dict:
    """The attachment moving the face x[0] = ``length`` along x by ``displacement`` (an expression
    of t, or a number)."""
    return {"where": f"x[0] > {length} - 1e-9", "components": [0], "displacement": [displacement]}


def stretch(displacement, length=1) -> list[dict]:
    """[[effects.attachments]] of a bar stretched along x: the face x[0] = 0 held, the face
    x[0] = ``length`` pulled by ``displacement``."""
    return [{"where": "x[0] < 1e-9"}, pulled_face(displacement, length)]


def roller_stretch(displacement, length=1) -> list[dict]:
    """[[effects.attachments]] of a uniaxial stretch along x: ROLLERS, and the face x[0] = ``length``
    pulled by ``displacement``."""
    return [*ROLLERS, pulled_face(displacement, length)]


DEFAULTS = {
    "mesh": grid_mesh([2, 2, 2]),
    "materials": [snh(1.0)],
    "effects": {"elasticity": {}},
}

# Tables written inline (``key = { ... }``) rather than as [sections]: the same TOML either way.
INLINE = ("params", "surface", "fibers", "rotation", "regions", "capsule", "motion", "petsc_options")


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


def two_box_mesh(path, gap):
    """A 1×1×0.5 box and a 0.6×0.6×0.5 box centred above it, ``gap`` apart (tags 1 and 2), written
    to ``path`` (one mesh, two bodies: self-contact between them)."""
    import meshio
    import numpy as np
    from fem_skin.fem.mesh import grid_box
    a = grid_box((4, 4, 2), (1.0, 1.0, 0.5))
    b = grid_box((3, 3, 2), (0.6, 0.6, 0.5), (0.2, 0.2, 0.5 + gap))
    P = np.vstack([a.points, b.points])
    C = np.vstack([a.cells, b.cells + len(a.points)])
    tags = np.r_[np.ones(len(a.cells), int), 2 * np.ones(len(b.cells), int)]
    meshio.write(path, meshio.Mesh(P, [("tetra", C)], cell_data={"tag": [tags]}))
    return path


def scene_text(scene: dict, name: str = "scene", defaults: bool = True) -> str:
    """The TOML text of ``scene`` (over DEFAULTS unless ``defaults`` is false; its effects join
    elasticity): the name first, the effects last, as a user writes a scene."""
    data = copy.deepcopy(DEFAULTS) if defaults else {}
    for k, v in copy.deepcopy(scene).items():
        if k == "effects" and defaults:
            data["effects"].update(v)
        else:
            data[k] = v
    data = {"name": data.pop("name", name), **data}
    if "effects" in data:
        data["effects"] = data.pop("effects")
    return to_toml(data)


def make_scene(tmp_path: Path, scene: dict, name: str = "scene", defaults: bool = True) -> Path:
    """``scene_text(scene)`` written to ``tmp_path/NAME.toml``."""
    path = Path(tmp_path) / f"{name}.toml"
    path.write_text(scene_text(scene, name, defaults))
    return path


_INDEXED = re.compile(r"(?P<key>[^\[\]]+)\[(?P<index>\d+)\]")


def edited(scene: dict, changes: dict) -> dict:
    """A copy of ``scene`` with each dotted key of ``changes`` set to its value, or removed where
    the value is None: ``edited(s, {"materials[0].poisson_ratio": 0.5, "mesh.generator": None})``.
    Tables on the way are made where missing."""
    out = copy.deepcopy(scene)
    for dotted, value in changes.items():
        *path, last = dotted.split(".")
        node = out
        for part in path:
            m = _INDEXED.fullmatch(part)
            node = node[m["key"]][int(m["index"])] if m else node.setdefault(part, {})
        if value is None:
            del node[last]
        else:
            node[last] = copy.deepcopy(value)
    return out


def with_effects(scene: dict, **effects) -> dict:
    """A copy of ``scene`` with ``effects`` added after its elasticity and ahead of its other
    effects, where a scene file lists the effects that shape the problem."""
    out = copy.deepcopy(scene)
    own = out.get("effects", {})
    out["effects"] = {"elasticity": own.get("elasticity", {}), **copy.deepcopy(effects),
                      **{k: v for k, v in own.items() if k != "elasticity"}}
    return out


# Scenes more than one test file runs.
# A bar held at x = 0 and pulled along x at x = 1 by 0.2 t over two frames: the good scene whose
# keys the scene tests edit one at a time.
PULLED_BAR = {"name": "t", "mesh": grid_mesh([2, 1, 1]), "materials": [snh(10.0)], "time": {"frames": 2},
              "effects": {"attachments": stretch("0.2 * t")}}
# One cell, one frame, no files: the good scene the bad-input tests spoil one key of.
ONE_CELL_BAR = edited(PULLED_BAR, {"mesh.params.n": [1, 1, 1], "time.frames": 1, "output": NO_FILES,
                                   "effects.attachments[1].displacement": ["0.1 * t"]})

# The durable runs and their USD export.
# A box swinging under gravity from a shaken attachment: inertia carries velocity across frames.
SWINGING_BOX = {"name": "box", "mesh": grid_mesh([6, 3, 3]), "materials": [snh(200.0, density=2.0)],
                "time": {"mode": "dynamic", "frames": 60, "dt": 0.05, "substeps": 2},
                "output": {"png_frames": []},
                "effects": {"inertia": {}, "gravity": {"g": [0.0, 0.0, -9.81]},
                            "attachments": [{"where": "x[0] < 1e-9",
                                             "displacement": ["0.0", "0.0", "0.2 * sin(3 * t)"]}]}}

# Static stretch whose load jumps at frame 3 (t = 0.8): frames 0-2 converge in 3 Newton
# iterations, frame 3 needs more than the 4 allowed.
FAILS_AT_3 = {"name": "fail", "mesh": grid_mesh([3, 2, 2]), "materials": [snh(10.0)],
              "solver": {"max_iterations": 4}, "time": {"frames": 5},
              "effects": {"attachments": stretch("0.05 * t + 1.5 * (t > 0.7)")}}
