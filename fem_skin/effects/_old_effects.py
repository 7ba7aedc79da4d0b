"""Effects: every physical effect a scene can name is an energy built only when named.

Each effect has a schema (validated with the scene, before any work) and a builder that adds
its energy to the problem and registers what must happen around each solve. A new effect
(skin springs, activation, contact) registers itself here with `@effect(name, schema)`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from fem_skin.scene import Table, ListOfTables, SceneError, choice, number, of_type, vector, list_of
from forms import inertia as inertia_forms


@dataclass
class Context:
    """What builders share: the problem, the scene, time, and the hooks around each solve."""
    scene: object
    problem: object
    mesh: object
    materials: list
    dt: fem.Constant
    time: fem.Constant
    before_solve: list = field(default_factory=list)     # f(t) — move targets, anchors
    after_solve: list = field(default_factory=list)      # f(t) — velocities, anchor updates
    output_fields: list = field(default_factory=list)    # dolfinx Functions written per frame
    frame_stats: list = field(default_factory=list)      # f() -> dict merged into stats.json
    density: object = None                               # DG0 field of material densities
    reference_normal: object = None                      # membranes: UFL normal signing J (skin sets it)
    rest_maps: list = field(default_factory=list)        # 3×3 UFL rest maps (activation, retarget)
    finish: list = field(default_factory=list)           # f(staged_output, frames_done) at the end


@dataclass
class Effect:
    name: str
    schema: Table
    build: Callable
    check: Callable = lambda scene, cfg, file: None


EFFECTS: dict[str, Effect] = {}


def effect(name: str, schema: Table, check=None):
    def register(build):
        EFFECTS[name] = Effect(name, schema, build, check or (lambda s, c, f: None))
        return build
    return register


# -- elasticity ------------------------------------------------------------------------------------

@effect("elasticity", Table({}, {}))
def build_elasticity(ctx: Context, cfg: dict):
    from fem_skin.muscle import compose_rest_maps
    ctx.problem.add_elasticity(ctx.materials, rest_map=compose_rest_maps(ctx.rest_maps),
                               reference_normal=ctx.reference_normal)


# -- inertia: backward Euler incremental potential ----------------------------------------------------

@effect("inertia", Table({}, {"mass": choice("lumped", "consistent")}))
def build_inertia(ctx: Context, cfg: dict):
    p = ctx.problem
    u_prev = fem.Function(p.V, name="u_prev")
    v_prev = fem.Function(p.V, name="velocity")
    # Lumped mass = vertex quadrature on P1 (exactly diagonal); consistent = degree-2 rule.
    dx = p.dx_vertex if cfg.get("mass", "lumped") == "lumped" else p.dx
    p.add_energy("inertia", inertia_forms.incremental_inertia(ctx.density, p.u, u_prev, v_prev, ctx.dt) * dx)

    def advance(t):
        v_prev.x.array[:] = (p.u.x.array - u_prev.x.array) / ctx.dt.value
        u_prev.x.array[:] = p.u.x.array

    def predict(t):
        # Start Newton from the inertial prediction u_n + h v_n (the minimiser without forces).
        p.u.x.array[:] = u_prev.x.array + ctx.dt.value * v_prev.x.array

    ctx.before_solve.append(predict)
    ctx.after_solve.append(advance)
    ctx.output_fields.append(v_prev)


# -- gravity ------------------------------------------------------------------------------------------

@effect("gravity", Table({}, {"g": vector(3)}))
def build_gravity(ctx: Context, cfg: dict):
    p = ctx.problem
    g = fem.Constant(p.mesh.msh, np.array(cfg.get("g", [0.0, 0.0, -9.81]), dtype=PETSc.ScalarType))
    p.add_energy("gravity", inertia_forms.gravity(ctx.density, g, p.u) * p.dx)


# -- Dirichlet attachments ----------------------------------------------------------------------------

ATTACHMENT = Table({}, {"group": of_type(str), "where": of_type(str),
                        "components": list_of(number(0, 2, integer=True)),
                        "displacement": list_of(of_type(str, int, float))})


def _check_attachments(scene, cfg, file):
    for i, a in enumerate(cfg):
        if ("group" in a) == ("where" in a):
            raise SceneError(f"{file}: effects.attachments[{i}] needs exactly one of 'group' or 'where'")
        comps = a.get("components", [0, 1, 2])
        if "displacement" in a and len(a["displacement"]) != len(comps):
            raise SceneError(f"{file}: key 'effects.attachments[{i}].displacement' needs one entry "
                             f"per component ({len(comps)})")
        for expr in a.get("displacement", []):
            if isinstance(expr, str):
                _compile_expr(expr, f"{file}: key 'effects.attachments[{i}].displacement'")
        if "where" in a:
            _compile_expr(a["where"], f"{file}: key 'effects.attachments[{i}].where'")


EFFECTS_NS = {"np": np, "pi": np.pi, "sin": np.sin, "cos": np.cos, "exp": np.exp, "sqrt": np.sqrt,
              "abs": np.abs, "minimum": np.minimum, "maximum": np.maximum, "where": np.where}


def _compile_expr(expr: str, where: str):
    try:
        return compile(expr, where, "eval")
    except SyntaxError as e:
        raise SceneError(f"{where}: cannot parse {expr!r}: {e.msg}") from None


def evaluate(expr, where: str, **names):
    """A scene expression of x (rest positions, x[0] = X …) and t, with numpy functions."""
    if not isinstance(expr, str):
        return expr
    code = _compile_expr(expr, where)
    try:
        return eval(code, {"__builtins__": {}}, {**EFFECTS_NS, **names})
    except Exception as e:
        raise SceneError(f"{where}: evaluating {expr!r} failed: {e}") from None


@effect("attachments", ListOfTables(ATTACHMENT), check=_check_attachments)
def build_attachments(ctx: Context, cfg: list):
    p, mesh = ctx.problem, ctx.mesh
    file = str(ctx.scene.path)
    for i, a in enumerate(cfg):
        where = f"{file}: effects.attachments[{i}]"
        if "group" in a:
            try:
                ids = mesh.data.group_vertices(a["group"]) if mesh.comm.rank == 0 else None
            except KeyError as e:
                raise SceneError(f"{where}.group: {e.args[0]}") from None
            blocks = mesh.dofs_of_input_vertices(mesh.comm.bcast(ids, root=0))
        else:
            mask = np.asarray(evaluate(a["where"], where + ".where", x=mesh.X.T), bool)
            blocks = np.flatnonzero(np.broadcast_to(mask, (mesh.num_dofs,))).astype(np.int32)
        if mesh.comm.allreduce(len(blocks)) == 0:
            raise SceneError(f"{where}: selects no vertices")
        comps = a.get("components", [0, 1, 2])
        disp = a.get("displacement", [0.0] * len(comps))
        consts = []
        for c, expr in zip(comps, disp):
            const = fem.Constant(mesh.msh, PETSc.ScalarType(0.0))
            p.add_dirichlet_component(c, blocks, const)
            consts.append((const, expr))

        def move(t, consts=consts, where=where):
            for const, expr in consts:
                const.value = float(evaluate(expr, where + ".displacement", t=t))

        ctx.before_solve.append(move)


# Effects defined in their own modules register on import (after the helpers above exist).
from fem_skin import layering, muscle  # noqa: E402,F401
from fem_skin import skin  # noqa: E402,F401  (projection springs + anchors, [effects.skin])
