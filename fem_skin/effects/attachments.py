"""``attachments``: Dirichlet conditions on chosen displacement components of vertex groups or
of the vertices an expression of x selects, each moving as an expression of t.

Each entry constrains at least one component, and no two entries constrain the same component
of the same vertex (the later one would silently win): both are refused naming the keys."""
from __future__ import annotations

import numpy as np
from dolfinx import fem
from petsc4py import PETSc

from fem_skin.config import fields
from fem_skin.effects.base import Effect
from fem_skin.config.schema import ListOfTables, SceneError, Table, list_of, number, of_type

ATTACHMENT = Table({}, {"group": of_type(str), "where": of_type(str),
                        "components": list_of(number(0, 2, integer=True)),
                        "displacement": list_of(of_type(str, int, float))})


class Attachments(Effect):
    """Handles: ``constants`` — per attachment, the (fem.Constant, expression) of each component."""
    NAME = "attachments"
    SCHEMA = ListOfTables(ATTACHMENT, min_items=1)
    ORDER = 60

    @classmethod
    def check(cls, scene, cfg, file):
        for i, a in enumerate(cfg):
            key = f"{file}: key 'effects.attachments[{i}]"
            if ("group" in a) == ("where" in a):
                raise SceneError(f"{file}: effects.attachments[{i}] needs exactly one of 'group' or 'where'")
            comps = a.get("components", [0, 1, 2])
            if not comps:
                raise SceneError(f"{key}.components': an empty list constrains nothing (give 0, 1 "
                                 f"and/or 2, or leave the key out for all three)")
            if len(set(comps)) != len(comps):
                raise SceneError(f"{key}.components': repeated component in {comps}")
            if "displacement" in a and len(a["displacement"]) != len(comps):
                raise SceneError(f"{key}.displacement' needs one entry per component ({len(comps)})")
            for j, expr in enumerate(a.get("displacement", [])):
                fields.check_of_time(expr, f"{key}.displacement[{j}]'", scene.time)
            if "where" in a:
                fields.check(a["where"], f"{key}.where'", fields.OF_X)

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        p, mesh = ctx.problem, ctx.mesh
        self.constants = []
        owner = np.full((mesh.num_dofs, 3), -1)       # which attachment holds each component
        for i, a in enumerate(cfg):
            where = f"{ctx.scene.path}: key 'effects.attachments[{i}]"
            if "group" in a:
                ids = fields.group_vertices(mesh, a["group"], where + ".group'")
                blocks = mesh.dofs_of_input_vertices(ids)
            else:
                mask = fields.on_every_rank(mesh.comm, fields.at_points, a["where"],
                                            where + ".where'", mesh.X, dtype=bool)
                blocks = np.flatnonzero(mask).astype(np.int32)
            if mesh.comm.allreduce(len(blocks)) == 0:
                raise SceneError(f"{where}': selects no vertices")
            comps = a.get("components", [0, 1, 2])
            fields.on_every_rank(mesh.comm, _claim, owner, blocks, comps, i, mesh, ctx.scene.path)
            consts = []
            for c, expr in zip(comps, a.get("displacement", [0.0] * len(comps))):
                const = fem.Constant(mesh.msh, PETSc.ScalarType(0.0))
                p.add_dirichlet_component(c, blocks, const)
                consts.append((const, expr, f"{where}.displacement'"))
            self.constants.append(consts)

    def before_solve(self, t):
        for consts in self.constants:
            for const, expr, where in consts:
                const.value = fields.of_time(expr, where, t)


def _claim(owner, blocks, comps, i, mesh, file):
    """Mark the components ``comps`` of ``blocks`` as attachment ``i``'s; one another attachment
    holds already is a SceneError naming both and the vertex."""
    for c in comps:
        taken = blocks[owner[blocks, c] >= 0]
        if len(taken):
            b = taken[np.argmin(mesh.dof_input[taken])]
            raise SceneError(f"{file}: effects.attachments[{i}] and effects.attachments"
                             f"[{owner[b, c]}] both set component {c} of vertex "
                             f"{int(mesh.dof_input[b])} (at {mesh.X[b].tolist()}): the later one "
                             f"would silently win")
        owner[blocks, c] = i


EFFECT = Attachments
