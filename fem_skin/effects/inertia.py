"""``inertia``: backward-Euler incremental potential ½ρ|u − u_n − h v_n|²/h² (forms/inertia.py)."""
from __future__ import annotations

from dolfinx import fem

from fem_skin.effects.base import Effect
from fem_skin.schema import Table, choice
from forms import inertia as inertia_forms


class Inertia(Effect):
    """Handles: ``u_prev`` (displacement at the last step), ``velocity`` (v_n)."""
    NAME = "inertia"
    SCHEMA = Table({}, {"mass": choice("lumped", "consistent")})
    ORDER = 40

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        p = self.problem = ctx.problem
        self.dt = ctx.dt
        self.u_prev = fem.Function(p.V, name="u_prev")
        self.velocity = fem.Function(p.V, name="velocity")
        # Lumped mass = vertex quadrature on P1 (exactly diagonal); consistent = degree-2 rule.
        dx = p.dx_vertex if cfg.get("mass", "lumped") == "lumped" else p.dx
        p.add_energy("inertia", inertia_forms.incremental_inertia(
            ctx.density, p.u, self.u_prev, self.velocity, ctx.dt) * dx)

    def before_solve(self, t):
        # Start Newton from the inertial prediction u_n + h v_n (the minimiser without forces).
        self.problem.u.x.array[:] = self.u_prev.x.array + self.dt.value * self.velocity.x.array

    def after_solve(self, t):
        u = self.problem.u.x.array
        self.velocity.x.array[:] = (u - self.u_prev.x.array) / self.dt.value
        self.u_prev.x.array[:] = u

    def output_fields(self):
        return [self.velocity]

    def checkpoint(self):
        return {"vertex/u_prev": self.u_prev.x.array.reshape(-1, 3).copy(),
                "vertex/velocity": self.velocity.x.array.reshape(-1, 3).copy()}

    def restore(self, state):
        self.u_prev.x.array[:] = state["vertex/u_prev"].ravel()
        self.velocity.x.array[:] = state["vertex/velocity"].ravel()

EFFECT = Inertia
