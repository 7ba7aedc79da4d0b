"""Scene files (TOML): what to simulate, validated before any work.

A scene names the mesh, the materials per region, the solver settings, the frames, and the
effects it calls for. Only listed effects are built. Every key is checked against a schema:
unknown keys, wrong types, missing files and out-of-range values stop with a `SceneError` that
names the file and the dotted key.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from fem_skin.schema import (ListOfTables, SceneError, Table, apply_check, choice, list_of,  # noqa: F401
                             number, of_type, vector)
from forms import models as model_registry


# -- the scene schema ------------------------------------------------------------------------------

MATERIAL = Table(
    required={"model": choice(*sorted(model_registry.MODELS)),
              "youngs_modulus": number(0, lo_open=True),
              "poisson_ratio": number(-1, 0.5, lo_open=True, hi_open=True)},
    optional={"region": of_type(str, int), "density": number(0, lo_open=True)},
    # A model's own keys (biphasic's stiff phase …) are declared by the model: _check_material.
    open_keys=lambda where, v: v)

SOLVER = Table(required={}, optional={
    "method": choice("newtonls", "newtontr"), "line_search": choice("backtracking", "bt", "l2", "cp", "basic"),
    "linear_solver": choice("mumps", "cg-gamg", "cg-hypre", "gmres-ilu"),
    "rtol": number(0, 1, lo_open=True), "atol": number(0), "stol": number(0),
    "max_iterations": number(1, integer=True),
    "projected_newton": choice(True, False, "adaptive"),
    "hessian_projection": choice("clamp", "abs"),
    "petsc_options": of_type(dict), "quadrature_degree": number(1, 8, integer=True)})

TIME = Table(required={}, optional={
    "mode": choice("static", "dynamic"), "frames": number(1, integer=True),
    "dt": number(0, lo_open=True), "substeps": number(1, integer=True)})

MESH = Table(required={}, optional={
    "generator": of_type(str), "params": of_type(dict), "file": of_type(str)})

OUTPUT = Table(required={}, optional={
    "xdmf": of_type(bool), "png_frames": list_of(number(integer=True)),
    "png_view": vector(2)})

def scene_schema(effect_names, file: str) -> Table:
    """The schema of a scene that names ``effect_names``: built per scene from the effects
    registry (only the named effects' modules are imported), never a mutated global."""
    from fem_skin.effects.registry import EFFECTS, effect_class
    for n in effect_names:
        if n not in EFFECTS:
            raise SceneError(f"{file}: unknown key 'effects.{n}' (known keys: {', '.join(sorted(EFFECTS))})")
    effects = Table({}, {n: effect_class(n).SCHEMA for n in effect_names})
    return Table(required={"mesh": MESH, "materials": ListOfTables(MATERIAL)},
                 optional={"name": of_type(str), "description": of_type(str), "solver": SOLVER,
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
        return {"xdmf": True, "png_frames": [0, -1], **self.raw.get("output", {})}

    def resolve(self, relative: str) -> Path:
        """Paths in a scene are relative to the scene file."""
        p = Path(relative)
        return p if p.is_absolute() else (self.path.parent / p)


def load_scene(path: str | Path, overrides: dict | None = None) -> Scene:
    path = Path(path)
    if not path.exists():
        raise SceneError(f"scene file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None
    _deep_update(raw, overrides or {})
    file = str(path)
    names = list(raw.get("effects", {})) if isinstance(raw.get("effects"), dict) else []
    clean = scene_schema(names, file)(raw, "", file)
    scene = Scene(path, clean.get("name", path.stem), clean)
    _check_consistency(scene, file)
    return scene


def _deep_update(d, u):
    for k, v in u.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            _deep_update(d[k], v)
        else:
            d[k] = v


def _check_consistency(scene: Scene, file: str):
    mesh = scene.mesh
    if ("generator" in mesh) == ("file" in mesh):
        raise SceneError(f"{file}: [mesh] needs exactly one of 'mesh.generator' or 'mesh.file'")
    if "file" in mesh and not scene.resolve(mesh["file"]).exists():
        raise SceneError(f"{file}: key 'mesh.file': file {scene.resolve(mesh['file'])} does not exist")
    if "generator" in mesh:
        from fem_skin.meshing import generator_names, is_generator
        if not is_generator(mesh["generator"]):
            raise SceneError(f"{file}: key 'mesh.generator': unknown generator {mesh['generator']!r} "
                             f"(known: {', '.join(generator_names())})")
    for i, m in enumerate(scene.materials):
        _check_material(m, f"materials[{i}]", file)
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
    try:
        model_registry.get(m["model"]).parameters(m["youngs_modulus"], m["poisson_ratio"], 3, **extra)
    except ValueError as e:
        raise SceneError(f"{file}: [{where}]: {e}") from None

