"""Malformed scenes for the bad-input sweep (tests/run/test_fuzz.py, ``make fuzz``).

Each case is a valid base scene with one mutation that makes it nonsense: a key's value replaced
by one its validator must refuse (the wrong type, out of range, not finite, an expression that is
no expression or no finite value, a path that escapes), a required key deleted, an unknown key
added, a table replaced by a value, or the mesh file replaced by a broken one. A clean refusal
is exit 2 with one error line naming the scene file and the mutated key (``Case.key``).

``cases()`` is deterministic. ``extra_cases(n, seed)`` adds ``n`` random pairs of mutations
(``make fuzz``); a pair is nonsense as soon as one of its mutations is.
"""
from __future__ import annotations

import copy
import json
import math
import random
from dataclasses import dataclass, field

import numpy as np

from tests.support.scenes import to_toml  # noqa: F401 - the sweep writes its scenes with it

NAN, INF = math.nan, math.inf
DELETE = object()

BOX = {
    "name": "fz",
    "mesh": {"generator": "grid_box", "params": {"n": [2, 1, 1], "size": [1.0, 1.0, 1.0]}},
    "materials": [{"model": "snh", "youngs_modulus": 10.0, "poisson_ratio": 0.3, "density": 1.0}],
    "solver": {"rtol": 1e-8, "max_iterations": 20, "linear_solver": "auto",
               "projected_newton": "adaptive", "quadrature_degree": 2},
    "time": {"mode": "static", "frames": 2},
    "output": {"xdmf": True, "png_frames": [0, -1], "png_view": [25.0, -60.0],
               "png_field": "displacement", "png_range": [0.0, 1.0]},
    "effects": {"elasticity": {}, "attachments": [
        {"where": "x[0] < 1e-9"},
        {"where": "x[0] > 1 - 1e-9", "components": [0], "displacement": ["0.1 * t"]}]},
}


def _with(base, **effects):
    out = copy.deepcopy(base)
    out["effects"].update(copy.deepcopy(effects))
    return out


DYNAMIC = _with(BOX, inertia={"mass": "lumped", "predictor": "inertial"}, gravity={"g": [0.0, 0.0, -9.81]})
DYNAMIC["time"] = {"mode": "dynamic", "frames": 2, "dt": 0.01, "substeps": 1}
MUSCLE = _with(BOX, activation={"level": 0.2, "mode": "volume_preserving",
                                "fibers": {"source": "axis", "axis": [1.0, 0.0, 0.0]}})
SOFT = _with(BOX, constraints=[{"where": "x[2] > 1 - 1e-9", "stiffness": 10.0, "measure": "area",
                                "rotation": {"axis": [0.0, 0.0, 1.0], "angle": "0.1 * t",
                                             "center": [0.5, 0.5, 0.5]},
                                "displacement": ["0.0", "0.0", "0.01 * t * x[0]"]}])
RETARGET = _with(BOX, retarget={"displacement": ["0.1 * x[0]", "0.0", "0.0"], "amount": 0.5})
SKIN = {
    "name": "fzs",
    "mesh": {"generator": "raccoon_limb", "params": {"n_triangles": 300, "nframes": 3}},
    "materials": [{"model": "snh", "youngs_modulus": 100.0, "poisson_ratio": 0.3, "density": 0.1}],
    "time": {"mode": "dynamic", "frames": 2, "dt": 0.04},
    "output": {"xdmf": False, "png_frames": []},
    "effects": {"elasticity": {}, "inertia": {},
                "skin": {"anchor_update": "raywalk", "normal_stiffness": 1e5,
                         "tangent_stiffness": 10.0, "relax_phi": 0.2, "max_walk_faces": 100}},
}
BASES = {"box": BOX, "dynamic": DYNAMIC, "muscle": MUSCLE, "soft": SOFT, "retarget": RETARGET,
         "skin": SKIN}

# Values each kind of key must refuse.
NOT_NUMBERS = ["1.0", True, [1.0], {"a": 1.0}]
KINDS = {
    "coefficient": [0.0, -1.0, NAN, INF, -INF, 1e151, 10 ** 19, *NOT_NUMBERS],
    "poisson": [0.5, 0.7, -1.0, -3.0, NAN, INF, 10 ** 30, *NOT_NUMBERS],
    "count": [0, -1, 1.5, NAN, INF, 10 ** 19, *NOT_NUMBERS],
    "unit": [0.0, 1.0, 1.5, -1e-3, NAN, *NOT_NUMBERS],
    "fraction": [1.0, 1.5, -0.1, NAN, *NOT_NUMBERS],          # [0, 1)
    "closed_fraction": [1.5, -0.1, NAN, INF, *NOT_NUMBERS],     # [0, 1]
    "open_fraction": [0.0, 1.5, -0.1, NAN, *NOT_NUMBERS],       # (0, 1]
    "choice": ["nonexistent", "", 3, ["snh"], {"a": 1}],
    "where": ["", "x", "x[3]", "y[0] < 1", "open('f')", "__import__('os').system('true')", "x[0] <",
              "0/0", "sqrt(-1.0)", "sqrt(x[0] - 0.5) < 1", "ｘ[0] < 1e-9", "𝐱[0] < 1e-9",
              "(" * 60 + "1" + ")" * 60, " + ".join(["x[0]"] * 1100), "x[0].real", 5, True, [1]],
    "of_t": ["x[0]", "sqrt(-t)", "1 / (t - 1)", "log(t - 2)", "exp(1e6 * t)", "t +", "ｔ", "lambda: 1",
             NAN, INF, True, [1.0]],
    # the last two are refused while running (NaN at frame 0, an overflow at frame 1)
    "of_xt": ["y", "0/0", "x[5]", "t[0]", "ｔ", NAN, True, "sqrt(x[0] - 0.5) * t",
              "exp(1e6 * (t - 0.7) * x[0])"],
    "vector3": [[1.0, 2.0], [NAN, 0.0, 0.0], ["a", 0.0, 0.0], [INF, 0.0, 0.0], [1.0, 2.0, 3.0, 4.0], 5, "x"],
    "vector2": [[1.0], [NAN, 0.0], ["a", 0.0], [INF, 0.0], [1.0, 2.0, 3.0], 5, "x"],
    "axis": [[0.0, 0.0, 0.0], [NAN, 0.0, 1.0], [1.0, 2.0], "z"],
    "components": [[], [3], [-1], [0, 0], [0.5], ["x"], 0, [10 ** 19]],
    "frames": [[1.5], ["0"], 5, [10 ** 19], [NAN], [True]],
    "name": ["../escape", "/tmp/fem-skin-fuzz-escape", "a/b", "", ".", "..", "x" * 200, "ｘ", "a\\b",
             "sub/../../escape", "-rf", 5, True],
    "table": [5, "x", [1, 2], True],
    "grid": [{"n": [0, 1, 1]}, {"n": [1, 1]}, {"n": [1, 1, 1], "size": [1.0, 0.0, 1.0]},
             {"n": [1, 1, 1], "bogus": 1}, {"n": "abc"}, {"n": [10 ** 6, 10 ** 6, 10 ** 6]},
             {"n": [1, 1, 1], "origin": [NAN, 0.0, 0.0]}, {"n": [True, 1, 1]}],
    "surface": [{"n_triangles": 0, "nframes": 3}, {"n_triangles": 300, "nframes": 0},
                {"n_triangles": -5, "nframes": 3}, {"n_triangles": 10 ** 12, "nframes": 3},
                {"n_triangles": 300, "nframes": 3, "bogus": 1}, {"n_triangles": 300, "bend_deg": NAN},
                {"n_triangles": 300, "nframes": 3, "kicks": 1.5}, {"n_triangles": "many"}],
    "stiffness": [-1.0, NAN, INF, "expr:0/0", "expr:sqrt(-1.0)", "expr:y", "expr:", "bogus:1",
                  "file:missing.npy", "point_data:", True, [1.0]],
    "petsc": [{"ksp_rtol": "abc"}, {"ksp_max_it": 2.5}, {"ksp": {"type": "cg"}}, {"ksp_type": ["cg"]},
              {"-ksp_type": "cg"}, {"ksp_type": "nosuchksp"}, {"ksp_rtol": NAN}, {"pc type": "lu"}],
    "mesh_file": ["missing.msh", "/nonexistent/x.msh", "", ".", "a\u0000b.msh", "scene.toml",
                  "garbage.msh", "empty.msh", "dup.msh", "overlap.msh", "shared3.msh", "nanpoint.msh",
                  "flat.msh", "outside.msh", "trunc.obj", "cutface.obj", "folder"],
}

# (base, key path, kind): the keys each base mutates.
MUTATED = [
    ("box", ("name",), "name"),
    ("box", ("mesh", "generator"), "choice"),
    ("box", ("mesh", "params"), "grid"),
    ("box", ("mesh", "file"), "mesh_file"),
    ("box", ("materials", 0, "model"), "choice"),
    ("box", ("materials", 0, "youngs_modulus"), "coefficient"),
    ("box", ("materials", 0, "poisson_ratio"), "poisson"),
    ("box", ("materials", 0, "density"), "coefficient"),
    ("box", ("solver", "rtol"), "unit"),
    ("box", ("solver", "max_iterations"), "count"),
    ("box", ("solver", "linear_solver"), "choice"),
    ("box", ("solver", "projected_newton"), "choice"),
    ("box", ("solver", "petsc_options"), "petsc"),
    ("box", ("time", "frames"), "count"),
    ("box", ("time", "mode"), "choice"),
    ("box", ("output", "png_frames"), "frames"),
    ("box", ("output", "png_field"), "choice"),
    ("box", ("output", "png_view"), "vector2"),
    ("box", ("effects", "attachments", 0, "where"), "where"),
    ("box", ("effects", "attachments", 1, "components"), "components"),
    ("box", ("effects", "attachments", 1, "displacement", 0), "of_t"),
    ("dynamic", ("time", "dt"), "coefficient"),
    ("dynamic", ("time", "substeps"), "count"),
    ("dynamic", ("effects", "gravity", "g"), "vector3"),
    ("dynamic", ("effects", "inertia", "mass"), "choice"),
    ("dynamic", ("effects", "inertia", "predictor"), "choice"),
    ("muscle", ("effects", "activation", "level"), "fraction"),
    ("muscle", ("effects", "activation", "mode"), "choice"),
    ("muscle", ("effects", "activation", "fibers", "source"), "choice"),
    ("muscle", ("effects", "activation", "fibers", "axis"), "axis"),
    ("soft", ("effects", "constraints", 0, "stiffness"), "coefficient"),
    ("soft", ("effects", "constraints", 0, "where"), "where"),
    ("soft", ("effects", "constraints", 0, "measure"), "choice"),
    ("soft", ("effects", "constraints", 0, "rotation", "angle"), "of_t"),
    ("soft", ("effects", "constraints", 0, "rotation", "axis"), "axis"),
    ("soft", ("effects", "constraints", 0, "displacement", 2), "of_xt"),
    ("retarget", ("effects", "retarget", "displacement", 0), "of_xt"),
    ("retarget", ("effects", "retarget", "amount"), "closed_fraction"),
    ("skin", ("mesh", "params"), "surface"),
    ("skin", ("effects", "skin", "anchor_update"), "choice"),
    ("skin", ("effects", "skin", "normal_stiffness"), "stiffness"),
    ("skin", ("effects", "skin", "relax_phi"), "open_fraction"),
    ("skin", ("effects", "skin", "max_walk_faces"), "count"),
]
# Required keys deleted, and tables replaced by plain values.
DELETED = [("box", ("mesh",)), ("box", ("materials",)), ("box", ("materials", 0, "model")),
           ("box", ("materials", 0, "youngs_modulus")), ("box", ("materials", 0, "poisson_ratio")),
           ("box", ("effects", "elasticity")), ("box", ("mesh", "generator")),
           ("soft", ("effects", "constraints", 0, "stiffness")),
           ("soft", ("effects", "constraints", 0, "where")),
           ("muscle", ("effects", "activation", "fibers")), ("muscle", ("effects", "activation", "level")),
           ("muscle", ("effects", "activation", "fibers", "source")),
           ("dynamic", ("effects", "inertia"))]
TABLES = [("box", ("mesh",)), ("box", ("solver",)), ("box", ("time",)), ("box", ("output",)),
          ("box", ("effects",)), ("box", ("effects", "elasticity")), ("box", ("materials", 0)),
          ("box", ("effects", "attachments", 0)), ("muscle", ("effects", "activation", "fibers")),
          ("soft", ("effects", "constraints", 0, "rotation"))]
UNKNOWN = [("box", ()), ("box", ("mesh",)), ("box", ("materials", 0)), ("box", ("solver",)),
           ("box", ("time",)), ("box", ("output",)), ("box", ("effects",)),
           ("box", ("effects", "attachments", 0)), ("dynamic", ("effects", "inertia")),
           ("muscle", ("effects", "activation")), ("muscle", ("effects", "activation", "fibers")),
           ("soft", ("effects", "constraints", 0)), ("skin", ("effects", "skin"))]


@dataclass
class Case:
    id: str
    scene: dict
    key: str                                  # what the error line must name
    files: dict = field(default_factory=dict)  # extra files in the sandbox (name -> bytes)


def dotted(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def _named(path) -> str:
    """The part of the key a message names: the last name in the path."""
    return next(p for p in reversed(path) if isinstance(p, str))


def _set(scene, path, value):
    d = scene
    for p in path[:-1]:
        d = d[p]
    if value is DELETE:
        del d[path[-1]]
    else:
        d[path[-1]] = value


def _mesh_file_case(scene, value):
    """The scene's mesh replaced by the file ``value`` (generated broken files included)."""
    scene["mesh"] = {"file": value}
    files = broken_mesh_files()
    return {value: files[value]} if value in files else {}


def cases() -> list[Case]:
    out = []
    for base, path, kind in MUTATED:
        for i, value in enumerate(KINDS[kind]):
            scene = copy.deepcopy(BASES[base])
            files = {}
            if kind == "mesh_file":
                files = _mesh_file_case(scene, value)
            else:
                _set(scene, path, value)
            out.append(Case(f"{base}:{dotted(path)}={_short(value)}#{i}", scene, _named(path), files))
    for base, path in DELETED:
        scene = copy.deepcopy(BASES[base])
        _set(scene, path, DELETE)
        out.append(Case(f"{base}:-{dotted(path)}", scene, _named(path)))
    for base, path in TABLES:
        for i, value in enumerate(KINDS["table"]):
            scene = copy.deepcopy(BASES[base])
            _set(scene, path, value)
            out.append(Case(f"{base}:{dotted(path)}={_short(value)}#{i}", scene, _named(path)))
    for base, path in UNKNOWN:
        scene = copy.deepcopy(BASES[base])
        d = scene
        for p in path:
            d = d[p]
        d["bogus_key"] = 1.0
        out.append(Case(f"{base}:+{dotted(path + ('bogus_key',))}", scene, "bogus_key"))
    return out


def extra_cases(n: int, seed: int = 0) -> list[Case]:
    """``n`` cases of two mutations each (of different keys of one base)."""
    rng = random.Random(seed)
    out = []
    while len(out) < n:
        base = rng.choice(sorted(BASES))
        keys = [(p, k) for b, p, k in MUTATED if b == base and k != "mesh_file"]
        if len(keys) < 2:
            continue
        (p1, k1), (p2, k2) = rng.sample(keys, 2)
        scene = copy.deepcopy(BASES[base])
        v1, v2 = rng.choice(KINDS[k1]), rng.choice(KINDS[k2])
        try:
            _set(scene, p1, v1)
            _set(scene, p2, v2)
        except (KeyError, IndexError, TypeError):
            continue                          # the second path ran through the first's value
        out.append(Case(f"pair{len(out)}:{base}:{dotted(p1)}={_short(v1)}&{dotted(p2)}={_short(v2)}",
                        scene, f"{_named(p1)}|{_named(p2)}"))
    return out


def _short(v) -> str:
    return json.dumps(v, ensure_ascii=False, default=str)[:24]


# -- broken mesh files ----------------------------------------------------------------------------

def _msh(points, tets) -> bytes:
    """An ASCII gmsh 2.2 file (what meshio writes, without meshio)."""
    lines = ["$MeshFormat", "2.2 0 8", "$EndMeshFormat", "$Nodes", str(len(points))]
    lines += [f"{i + 1} {float(x)!r} {float(y)!r} {float(z)!r}" for i, (x, y, z) in enumerate(points)]
    lines += ["$EndNodes", "$Elements", str(len(tets))]
    lines += [f"{i + 1} 4 2 1 1 " + " ".join(str(int(v) + 1) for v in t) for i, t in enumerate(tets)]
    lines += ["$EndElements", ""]
    return "\n".join(lines).encode()


def _obj(points, tris, cut=None) -> bytes:
    text = "".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in points)
    text += "".join("f " + " ".join(str(int(v) + 1) for v in t) + "\n" for t in tris)
    return (text if cut is None else text[:cut]).encode()


def broken_mesh_files() -> dict:
    from fem_skin.fem.mesh import grid_box, grid_sheet
    g = grid_box((2, 2, 2))
    P, C = g.points, g.cells
    inside = np.vstack([P, P[C[0]].mean(axis=0)])
    s = grid_sheet((4, 4))
    obj = _obj(s.points, s.cells)
    last = obj.decode().rindex("\nf ")
    return {
        "garbage.msh": bytes(range(256)) * 4,
        "empty.msh": b"",
        "dup.msh": _msh(P, np.vstack([C, C[7][[1, 0, 2, 3]]])),
        "overlap.msh": _msh(inside, np.vstack([C, [[*C[0][:3], len(P)]]])),
        "shared3.msh": _msh(inside, np.vstack([C, [[*C[0][[0, 1, 3]], len(P)]], [[*C[0][[0, 2, 3]], len(P)]]])),
        "nanpoint.msh": _msh(np.vstack([P[:-1], [[NAN, 0.0, 0.0]]]), C),
        "flat.msh": _msh(np.vstack([P, [[0.0, 0.25, 0.25]]]), np.vstack([C, [[0, 1, 3, len(P)]]])),
        "outside.msh": _msh(P, np.vstack([C, [[0, 1, 2, len(P) + 5]]])),
        "trunc.obj": _obj(s.points, s.cells[:3]),
        "cutface.obj": obj[:last + 5],
        "folder": None,                                    # a folder of that name
    }


# -- what a clean refusal is ------------------------------------------------------------------------

def problems(result: dict) -> list[str]:
    """What is wrong with one case's result (fuzz_runner's JSON line): anything but exit 2 with
    one error line (warnings aside) naming the scene file and the key, no traceback, nothing
    changed outside --out."""
    out = []
    err = result["stderr"]
    lines = [ln for ln in err.splitlines() if not ln.startswith("fem-skin: warning: ")]
    if result.get("exception"):
        out.append("an exception escaped main: " + result["exception"].strip().splitlines()[-1][:200])
    if result["code"] != 2:
        out.append(f"exit {result['code']}")
    if "Traceback" in err:
        out.append("a traceback on stderr")
    if len(lines) != 1 or not lines[0].startswith("fem-skin: error: "):
        out.append(f"{len(lines)} lines on stderr, not one error line: {err[:300]!r}")
    elif result["scene"] not in lines[0]:
        out.append(f"the error does not name the scene file: {lines[0][:300]!r}")
    elif not any(k in lines[0] for k in result["key"].split("|")):
        out.append(f"the error does not name {result['key']!r}: {lines[0][:300]!r}")
    if result["changed"]:
        out.append(f"files touched outside --out: {result['changed']}")
    return out
