"""``gravity``: the potential −ρ g·u of a uniform gravitational field."""
from __future__ import annotations

import numpy as np
from dolfinx import fem
from petsc4py import PETSc

from fem_skin.effects.base import Effect
from fem_skin.config.schema import Table, vector
from forms import inertia as inertia_forms


class Gravity(Effect):
    NAME = "gravity"
    SCHEMA = Table({}, {"g": vector(3)})
    ORDER = 50

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        p = ctx.problem
        g = np.array(cfg.get("g", [0.0, 0.0, -9.81]), dtype=PETSc.ScalarType)
        self.g = fem.Constant(p.mesh.msh, g)
        p.add_energy("gravity", inertia_forms.gravity(ctx.density, self.g, p.u) * p.dx)


EFFECT = Gravity
