"""``gravity``: the potential −ρ g·u of a uniform gravitational field."""
from __future__ import annotations

import math

import numpy as np
from dolfinx import fem
from petsc4py import PETSc

from fem_skin.effects.base import Effect
from fem_skin.config.schema import MAX_COEFFICIENT, SceneError, Table, vector
from forms import inertia as inertia_forms


class Gravity(Effect):
    NAME = "gravity"
    SCHEMA = Table({}, {"g": vector(3)})
    ORDER = 50

    @classmethod
    def check(cls, scene, cfg, file):
        """ρ|g| is a coefficient of the energy (at most MAX_COEFFICIENT, as for the moduli)."""
        g = math.hypot(*cfg.get("g", [0.0, 0.0, -9.81]))
        for i, m in enumerate(scene.materials):
            if not m.get("density", 1.0) * g <= MAX_COEFFICIENT:
                raise SceneError(f"{file}: key 'effects.gravity.g': density * |g| = "
                                 f"{m.get('density', 1.0):g} * {g:g} (materials[{i}]) exceeds "
                                 f"{MAX_COEFFICIENT:g}: the energy would overflow")

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        p = ctx.problem
        g = np.array(cfg.get("g", [0.0, 0.0, -9.81]), dtype=PETSc.ScalarType)
        self.g = fem.Constant(p.mesh.msh, g)
        p.add_energy("gravity", inertia_forms.gravity(ctx.density, self.g, p.u) * p.dx)


EFFECT = Gravity
