"""``elasticity``: the hyperelastic energy of every material over its region.

Built after the rest-state maps (retargeting, activation), which it composes into one
J_r Ψ(F F_r⁻¹), and after the skin, whose anchor normals sign J on membranes.

It also writes, per frame, the cell fields a ParaView user looks at (P1 displacement: constant per
cell): ``J`` (volume or area ratio), ``energy_density`` (J_r Ψ per rest volume; models with a
rest energy, such as SNH's μ²/2λ, show it at rest) and, on tets, ``von_mises`` (of the Cauchy stress σ = P_e F_eᵀ / J_e of the
elastic part F_e = F F_r⁻¹).
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem

from fem_skin.fem import compat
from fem_skin.effects.base import Effect
from fem_skin.config.schema import Table
from forms import models


def compose_rest_maps(maps):
    """F_r = M_k ⋯ M_1 for maps appended in build order (later maps act on earlier rest states)."""
    total = None
    for m in maps:
        total = m if total is None else m * total
    return total


def von_mises(sigma):
    s = sigma - ufl.tr(sigma) / 3 * ufl.Identity(3)
    return ufl.sqrt(1.5 * ufl.inner(s, s))


class Elasticity(Effect):
    """Handles: ``fields`` (name → DG0 Function: J, energy_density, von_mises on tets), built
    the first time they are written or read."""
    NAME = "elasticity"
    SCHEMA = Table({}, {})
    ORDER = 30

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        p = self.problem = ctx.problem
        rest_map = compose_rest_maps(ctx.rest_maps)
        p.add_elasticity(ctx.materials, rest_map=rest_map, reference_normal=ctx.reference_normal)
        self.mesh, self._ctx, self._rest_map = ctx.mesh, ctx, rest_map
        self._fields = None            # built when first written: a run without XDMF compiles none

    @property
    def fields(self) -> dict:
        """name → DG0 Function, evaluated at the current state (built on first use)."""
        if self._fields is None:
            self._build_fields()
            self.after_frame(-1)
        return self._fields

    def _build_fields(self):
        ctx, mesh, rest_map = self._ctx, self.mesh, self._rest_map
        W = compat.function_space(mesh.msh, "DG", 0)
        self._dofs = compat.cell_dofs(W)[:, 0]
        names = ["J", "energy_density"] + (["von_mises"] if mesh.dim == 3 else [])
        self._fields = {n: fem.Function(W, name=n) for n in names}
        self._exprs = []           # (cells, {name: fem.Expression}) per material
        for mat in ctx.materials:
            model = models.get(mat.model)
            k = self.problem.kinematics(model.needs_svd(mesh.dim), ctx.reference_normal)
            par = mat.parameters(mesh.dim)
            Fr = rest_map if rest_map is not None else ufl.Identity(3)
            Jr = ufl.det(Fr) if rest_map is not None else 1.0
            Fe = ufl.variable(k.F * ufl.inv(Fr)) if rest_map is not None else ufl.variable(k.F)
            psi = model.psi(k.with_F(Fe), par)
            exprs = {"J": k.J, "energy_density": Jr * psi}
            if mesh.dim == 3:
                P = ufl.diff(psi, Fe)
                exprs["von_mises"] = von_mises(P * Fe.T / ufl.det(Fe))
            cells = mesh.region_cells(mat.region)
            self._exprs.append((cells, {n: compat.expression(e, W) for n, e in exprs.items()}))

    def after_frame(self, frame):
        if self._fields is None:
            return
        for cells, exprs in self._exprs:
            if len(cells) == 0:
                continue
            for name, expr in exprs.items():
                vals = compat.eval_expression(expr, self.mesh.msh, cells).reshape(len(cells), -1)[:, 0]
                self._fields[name].x.array[self._dofs[cells]] = vals
        for f in self._fields.values():
            f.x.scatter_forward()

    def output_fields(self):
        return list(self.fields.values())


EFFECT = Elasticity
