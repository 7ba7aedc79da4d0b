"""Scene files (TOML): what to simulate, validated before any work.

A scene names the mesh, the materials per region, the solver settings, the frames, and the
effects it calls for. Only listed effects are built. Every key is checked against a schema:
unknown keys, wrong types, missing files and out-of-range values stop with a `SceneError` that
names the file and the dotted key.
"""
from __future__ import annotations

import logging
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from fem_skin.config.schema import (MAX_COEFFICIENT, ListOfTables, SceneError, Table, apply_check,  # noqa: F401
                                    choice, coefficient, finite, key_of, list_of, number, of_type,
                                    plain_name, shown, vector)
from fem_skin.io.png import FIELDS as RENDER_FIELDS
from fem_skin.solver import options as solver_options
from forms import models as model_registry


# -- the scene schema ------------------------------------------------------------------------------

# Upper bounds that catch typos (frames = 1e9 would run for ever before anyone noticed).
MAX_FRAMES = 100_000
MAX_SUBSTEPS = 1_000
# TOML integers are 64-bit (the spec: one that cannot be held losslessly is an error).
INT64 = (-2 ** 63, 2 ** 63 - 1)
# No scene key nests deeper than a few tables and arrays; tomllib and json recurse.
MAX_NESTING = 16
log = logging.getLogger(__name__)
_PETSC_NAME = re.compile(r"-?[A-Za-z][A-Za-z0-9_]*")


# PETSc reads an option only when the object it belongs to asks for it: a direct solve never
# reads -ksp_rtol, so ksp_rtol = "abc" passed unseen. Options of these endings take numbers
# (integers for the counts) and are checked here, whatever reads them.
PETSC_REALS = ("_rtol", "_atol", "_divtol", "_dtol", "_stol", "_threshold", "_shift_amount",
               "_fill", "_damping", "_omega", "_tol", "_eps")
PETSC_INTS = ("_max_it", "_max_its", "_restart", "_levels", "_max_funcs", "_nlevels",
              "_max_levels", "_lag_jacobian", "_lag_preconditioner", "_coarse_eq_limit")
# Tolerances only an iterative solve reads (a factorisation ends in one step).
KRYLOV_ONLY = ("ksp_rtol", "ksp_atol", "ksp_divtol", "ksp_max_it", "ksp_gmres_restart")


def _petsc_number(name: str, val):
    """The number an option of a numeric ending holds (PETSc also takes numbers as strings)."""
    want_int = name.endswith(PETSC_INTS)
    if not name.endswith(PETSC_INTS + PETSC_REALS):
        return
    x = val
    if isinstance(val, str):
        try:
            x = int(val) if want_int else float(val)
        except ValueError:
            x = None
    if (isinstance(x, bool) or not isinstance(x, (int, float)) or not finite(x)
            or (want_int and not float(x).is_integer())):
        raise ValueError(f"option {name!r} takes {'an integer' if want_int else 'a number'}, "
                         f"got {shown(val)}")


def petsc_options(v):
    """A flat table of PETSc options: name → string, number or boolean (PETSc has no nesting)."""
    if not isinstance(v, dict):
        raise ValueError(f"expected a table of PETSc options, got {shown(v)}")
    for name, val in v.items():
        _petsc_number(name, val)
        if not _PETSC_NAME.fullmatch(name):
            raise ValueError(f"option {name!r} is not a PETSc option name")
        if isinstance(val, dict) or isinstance(val, list):
            raise ValueError(f"option {name!r} is a {'table' if isinstance(val, dict) else 'list'}; "
                             f"values must be strings, numbers or booleans (write {name}_sub_option = ...)")
        if not isinstance(val, (str, int, float, bool)):
            raise ValueError(f"option {name!r}: expected a string, number or boolean, got {val!r}")
        if isinstance(val, float) and not math.isfinite(val):
            raise ValueError(f"option {name!r} must be finite, got {val!r}")
    return dict(v)


MATERIAL = Table(
    required={"model": key_of(model_registry.MODELS),
              "youngs_modulus": coefficient(),
              "poisson_ratio": number(-1, 0.5, lo_open=True, hi_open=True)},
    optional={"region": of_type(str, int), "density": coefficient()},
    # A model's own keys (biphasic's stiff phase …) are declared by the model: _check_material.
    open_keys=lambda where, v: v)

# The choices are fem_skin.solver.options' lists (no PETSc import behind them).
SOLVER = Table(required={}, optional={
    "method": choice(*solver_options.METHODS), "line_search": choice(*solver_options.LINE_SEARCHES),
    "linear_solver": choice(*solver_options.LINEAR_SOLVERS),
    "rtol": number(0, 1, lo_open=True, hi_open=True), "atol": number(0), "stol": number(0),
    "update_rtol": number(0, 1, lo_open=True, hi_open=True),
    "max_iterations": number(1, integer=True),
    "projected_newton": choice(*solver_options.PROJECTED_NEWTON),
    "hessian_projection": choice(*solver_options.HESSIAN_PROJECTIONS),
    "petsc_options": petsc_options, "quadrature_degree": number(1, 8, integer=True)})

TIME = Table(required={}, optional={
    "mode": choice("static", "dynamic"), "frames": number(1, MAX_FRAMES, integer=True),
    "dt": coefficient(), "substeps": number(1, MAX_SUBSTEPS, integer=True)})

MESH = Table(required={}, optional={
    "generator": of_type(str), "params": of_type(dict), "file": of_type(str),
    # a USD Mesh (skin rest) or TetMesh: fem_skin.usd.keys
    "usd": of_type(str), "prim": of_type(str), "rest": of_type(int, float, str)})
MESH_SOURCES = ("generator", "file", "usd")

# Fields a render can be coloured by: the keys of fem_skin.io.png.FIELDS (which says where each
# comes from).
PNG_FIELDS = tuple(RENDER_FIELDS)


def value_range(v):
    lo, hi = vector(2)(v)
    if not hi > lo:
        raise ValueError(f"expected [lo, hi] with lo < hi, got {v!r}")
    return [lo, hi]


OUTPUT = Table(required={}, optional={
    "xdmf": of_type(bool), "usd": of_type(bool), "png_frames": list_of(number(integer=True)),
    "png_view": vector(2), "png_field": choice(*PNG_FIELDS), "png_range": value_range})


def scene_schema(effect_names, file: str) -> Table:
    """The schema of a scene that names ``effect_names``: built per scene from the effects
    registry (only the named effects' modules are imported), never a mutated global."""
    from fem_skin.effects.registry import effect_class
    from fem_skin.effects.registry import effect_names as known
    for n in effect_names:
        if n not in known():
            raise SceneError(f"{file}: unknown key 'effects.{n}' (known keys: {', '.join(known())})")
    effects = Table({}, {n: effect_class(n).SCHEMA for n in effect_names})
    return Table(required={"mesh": MESH, "materials": ListOfTables(MATERIAL, min_items=1)},
                 optional={"name": plain_name, "description": of_type(str), "solver": SOLVER,
                           "time": TIME, "effects": effects, "output": OUTPUT})


@dataclass
class Scene:
    path: Path
    name: str
    raw: dict

    @property
    def mesh(self) -> dict:
        return self.raw["mesh"]

    @property
    def materials(self) -> list[dict]:
        return self.raw["materials"]

    @property
    def solver(self) -> dict:
        return self.raw.get("solver", {})

    @property
    def time(self) -> dict:
        t = {"mode": "static", "frames": 1, "dt": 1.0 / 24.0, "substeps": 1}
        t.update(self.raw.get("time", {}))
        return t

    @property
    def effects(self) -> dict:
        return self.raw.get("effects", {})

    @property
    def output(self) -> dict:
        return {"xdmf": True, "usd": False, "png_frames": [0, -1], **self.raw.get("output", {})}

    def inputs(self) -> list[Path]:
        """The files a run reads that it must never overwrite: the scene file, its mesh file."""
        return [self.path] + ([self.resolve(self.mesh["file"])] if "file" in self.mesh else [])

    def resolve(self, relative: str) -> Path:
        """Paths in a scene are relative to the scene file."""
        p = Path(relative)
        return p if p.is_absolute() else (self.path.parent / p)


def load_scene(path: str | Path, overrides: dict | None = None) -> Scene:
    """Read, override (``overrides``: nested keys, ``name[i]`` picks an array element) and
    validate a scene file; every problem is a SceneError naming the file and the key."""
    path = Path(path)
    raw = _read_toml(path)
    apply_overrides(raw, overrides or {}, str(path))
    file = str(path)
    check_values(raw, file)
    names = list(raw.get("effects", {})) if isinstance(raw.get("effects"), dict) else []
    clean = scene_schema(names, file)(raw, "", file)
    if "name" not in clean:
        try:
            plain_name(path.stem)
        except ValueError as e:
            raise SceneError(f"{file}: the run is named after the scene file when 'name' is not "
                             f"set, and {e}; set name = \"...\" in the scene") from None
    scene = Scene(path, clean.get("name", path.stem), clean)
    _check_consistency(scene, file)
    return scene


def check_values(raw: dict, file: str) -> None:
    """What no key may hold, whatever its schema: integers outside TOML's 64 bits, nesting deeper
    than MAX_NESTING, NUL characters (no file name or expression holds one). Walked without
    recursion (a value of 3,000 nested arrays must not exhaust the stack)."""
    stack = [("", raw, 0)]
    while stack:
        where, v, depth = stack.pop()
        key = where or "the scene"
        if depth > MAX_NESTING:
            raise SceneError(f"{file}: key '{key}': tables and arrays nested more than "
                             f"{MAX_NESTING} deep")
        if isinstance(v, int) and not isinstance(v, bool) and not INT64[0] <= v <= INT64[1]:
            raise SceneError(f"{file}: key '{key}': integer {shown(v)} is outside TOML's 64-bit range")
        if isinstance(v, str) and "\0" in v:
            raise SceneError(f"{file}: key '{key}': the string holds a NUL character")
        if isinstance(v, dict):
            stack.extend((f"{where}.{k}" if where else str(k), x, depth + 1) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((f"{where}[{i}]", x, depth + 1) for i, x in enumerate(v))


def _read_toml(path: Path) -> dict:
    if not path.exists():
        raise SceneError(f"scene file {path} does not exist")
    if path.is_dir():
        raise SceneError(f"scene file {path} is a folder, not a TOML file")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        line = path.read_bytes()[:e.start].count(b"\n") + 1
        raise SceneError(f"{path}: not UTF-8 text (byte {e.start}, line {line}); TOML files are UTF-8") from None
    except OSError as e:
        raise SceneError(f"scene file {path}: cannot read: {e.strerror}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:
        raise SceneError(f"{path}: not readable TOML: arrays or tables nested too deeply") from None
    except ValueError as e:          # an integer of more than 4300 digits
        raise SceneError(f"{path}: not readable TOML: {e}") from None


_INDEXED = re.compile(r"(?P<key>[^\[\]]+)\[(?P<index>\d+)\]")


def apply_overrides(raw: dict, overrides: dict, file: str, where: str = "") -> None:
    """Deep-merge ``overrides`` into ``raw``. A key ``name[i]`` merges into element i of the
    array of tables ``name``; a table merged onto an array of tables without an index is
    refused (it would silently replace every element)."""
    for key, value in overrides.items():
        m = _INDEXED.fullmatch(key)
        name = m["key"] if m else key
        dotted = f"{where}.{key}" if where else key
        target = raw.get(name)
        if m:
            i = int(m["index"])
            if not isinstance(target, list):
                raise SceneError(f"{file}: override '{dotted}': '{name}' is not an array in the scene")
            if i >= len(target):
                raise SceneError(f"{file}: override '{dotted}': '{name}' has {len(target)} element(s), "
                                 f"indices 0..{len(target) - 1}")
            if isinstance(value, dict) and isinstance(target[i], dict):
                apply_overrides(target[i], value, file, dotted)
            else:
                target[i] = value
        elif isinstance(value, dict) and isinstance(target, list) and all(isinstance(t, dict) for t in target):
            sub = next(iter(value), "KEY")
            raise SceneError(f"{file}: override '{dotted}.{sub}': '{dotted}' is an array of "
                             f"{len(target)} tables; name one, e.g. '{dotted}[0].{sub}'")
        elif isinstance(value, dict) and isinstance(target, dict):
            apply_overrides(target, value, file, dotted)
        else:
            raw[name] = value


def _check_consistency(scene: Scene, file: str):
    mesh = scene.mesh
    if sum(k in mesh for k in MESH_SOURCES) != 1:
        raise SceneError(f"{file}: [mesh] needs exactly one of 'mesh.generator', 'mesh.file' or 'mesh.usd'")
    if "usd" in mesh:
        from fem_skin.usd.keys import check_usd_keys
        check_usd_keys(mesh, "mesh", file, scene.resolve)
    else:
        extra = sorted(k for k in ("prim", "rest") if k in mesh)
        if extra:
            raise SceneError(f"{file}: key 'mesh.{extra[0]}' goes with 'mesh.usd'")
    if "file" in mesh and not scene.resolve(mesh["file"]).exists():
        raise SceneError(f"{file}: key 'mesh.file': file {scene.resolve(mesh['file'])} does not exist")
    if "generator" in mesh:
        from fem_skin.io.meshing import generator_names, is_generator
        if not is_generator(mesh["generator"]):
            raise SceneError(f"{file}: key 'mesh.generator': unknown generator {mesh['generator']!r} "
                             f"(known: {', '.join(generator_names())})")
    for i, m in enumerate(scene.materials):
        _check_material(m, f"materials[{i}]", file)
    frames = scene.time["frames"]
    past = [f for f in scene.output["png_frames"] if not -frames <= f < frames]
    if past:
        # a shortened run (--set time.frames=8) keeps its scene's png_frames: said, not refused
        log.warning("%s: key 'output.png_frames': frame%s %s past the last frame (%d) of the run: "
                    "not drawn", file, "s" * (len(past) > 1), ", ".join(map(str, past)), frames - 1)
    direct = scene.solver.get("linear_solver") in ("mumps", "mumps-cholesky") or \
        scene.solver.get("petsc_options", {}).get("ksp_type") == "preonly"
    unread = [k for k in scene.solver.get("petsc_options", {}) if k in KRYLOV_ONLY]
    if direct and unread:
        log.warning("%s: key 'solver.petsc_options': %s %s not read by a direct solve "
                    "(linear_solver %r)", file, ", ".join(unread), "is" if len(unread) == 1 else "are",
                    scene.solver.get("linear_solver", "auto"))
    if scene.time["mode"] == "dynamic" and "inertia" not in scene.effects:
        raise SceneError(f"{file}: time.mode = 'dynamic' needs [effects.inertia]")
    if "elasticity" not in scene.effects:
        raise SceneError(f"{file}: [effects] must list 'elasticity' (the scene has materials)")
    from fem_skin.effects.registry import effect_class
    for name, cfg in scene.effects.items():
        effect_class(name).check(scene, cfg, file)


def _check_material(m: dict, where: str, file: str):
    """The model's own keys (forms/models.py PARAMETERS): known, typed, required ones present,
    and accepted by the model's parameter map."""
    declared = model_registry.extra_parameters(m["model"])
    for key, val in m.items():
        if key in MATERIAL.required or key in MATERIAL.optional:
            continue
        spec = declared.get(key)
        if spec is None:
            known = ", ".join(sorted({*MATERIAL.required, *MATERIAL.optional, *declared}))
            raise SceneError(f"{file}: unknown key '{where}.{key}' for model {m['model']!r} "
                             f"(known keys: {known})")
        check = choice(*spec.choices) if spec.choices else number(
            spec.low if spec.low is not None else -math.inf, lo_open=spec.low is not None)
        m[key] = apply_check(check, val, f"{where}.{key}", file)
    for key, spec in declared.items():
        if spec.required and key not in m:
            raise SceneError(f"{file}: missing required key '{where}.{key}' for the {m['model']} model "
                             f"({spec.doc})")
    extra = {k: v for k, v in m.items() if k in declared}
    for dim in (3, 2):
        try:
            params = model_registry.get(m["model"]).parameters(m["youngs_modulus"], m["poisson_ratio"],
                                                               dim, **extra)
        except (ValueError, OverflowError, ZeroDivisionError) as e:
            raise SceneError(f"{file}: [{where}]: {e}") from None
        for name, val in params.items():
            if isinstance(val, (int, float)) and not (finite(val) and abs(val) <= MAX_COEFFICIENT):
                raise SceneError(f"{file}: [{where}]: the {m['model']} model's {name} = {val:g} "
                                 f"(from youngs_modulus = {m['youngs_modulus']:g}, poisson_ratio = "
                                 f"{m['poisson_ratio']:g}) is not finite or above {MAX_COEFFICIENT:g}: "
                                 f"the energy would overflow")

