"""``inertia``: backward-Euler incremental potential ½ρ|u − u_n − h v_n|²/h² (forms/inertia.py).

Scene keys (``[effects.inertia]``)::

    mass = "lumped"          # or "consistent"
    predictor = "inertial"   # Newton's first iterate: "inertial" u_n + h v_n (the minimiser
                             # without forces), "previous" u_n, "extrapolate" u_n + h (2 v_n − v_{n−1})
                             # (quadratic through the last three states), or "surface" u_n + the
                             # motion of the kinematic surface under each vertex's anchor (an effect
                             # built before this one that drives the mesh, e.g. skin)

The predictor only changes where Newton starts, never the solution it converges to (up to the
solver's tolerance). Measured 2026-12-18, Newton iterations of a whole run, with the solver of
commit 0f9dcad (and of b66be4f): the raccoon skin, 36 frames: inertial 118 (115), previous 100 (84),
surface 117 (79); a clamped SNH bar swinging under gravity, 24 frames: inertial 72 (64), previous
(72), extrapolate 72 (52). The ranking moves with the solver's stopping rule; measure per scene.
"""
from __future__ import annotations

from dolfinx import fem

from fem_skin.effects.base import Effect
from fem_skin.config.schema import MAX_COEFFICIENT, SceneError, Table, choice
from forms import inertia as inertia_forms

PREDICTORS = ("inertial", "previous", "extrapolate", "surface")


class Inertia(Effect):
    """Handles: ``u_prev`` (displacement at the last step), ``velocity`` (v_n), ``velocity_prev``
    (v_{n−1}, for extrapolation), ``drivers`` (effects whose ``predicted_motion()`` the surface
    predictor adds)."""
    NAME = "inertia"
    SCHEMA = Table({}, {"mass": choice("lumped", "consistent"), "predictor": choice(*PREDICTORS)})
    ORDER = 40

    @classmethod
    def check(cls, scene, cfg, file):
        """Inertia is the backward-Euler step of a dynamic scene; in a static scene (t a load
        parameter, dt meaningless) it changed the answer (a box's u_y -0.446 instead of the
        static -0.170), so it is refused. Its coefficient ρ/h² must stay finite with room for
        the energy's products (MAX_COEFFICIENT): dt = 1e-300 or density = 1e308 are refused here,
        naming the key, instead of reaching the solver as a residual of [nan]."""
        t = scene.time
        if t["mode"] != "dynamic":
            raise SceneError(f"{file}: [effects.inertia] needs time.mode = 'dynamic' (a static "
                             f"scene has no time step: its t is a load parameter)")
        h = t["dt"] / t["substeps"]
        for i, m in enumerate(scene.materials):
            rho = m.get("density", 1.0)
            if not rho / h / h <= MAX_COEFFICIENT:
                raise SceneError(f"{file}: key 'time.dt': density / (dt / substeps)^2 = "
                                 f"{rho:g} / {h:g}^2 (materials[{i}]) exceeds {MAX_COEFFICIENT:g}: "
                                 f"the inertia energy would overflow")

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        p = self.problem = ctx.problem
        self.dt = ctx.dt
        self.u_prev = fem.Function(p.V, name="u_prev")
        self.velocity = fem.Function(p.V, name="velocity")
        self.velocity_prev = fem.Function(p.V, name="velocity_prev")
        self.predictor = cfg.get("predictor", "inertial")
        self.drivers = [e for e in ctx.effects.values() if hasattr(e, "predicted_motion")]
        if self.predictor == "surface" and not self.drivers:
            raise SceneError(f"{ctx.where('effects.inertia.predictor')}: 'surface' needs an effect that "
                             f"drives the mesh along a kinematic surface (e.g. [effects.skin])")
        # Lumped mass = vertex quadrature on P1 (exactly diagonal); consistent = degree-2 rule.
        dx = p.dx_vertex if cfg.get("mass", "lumped") == "lumped" else p.dx
        p.add_energy("inertia", inertia_forms.incremental_inertia(
            ctx.density, p.u, self.u_prev, self.velocity, ctx.dt) * dx)

    def before_solve(self, t):
        # Newton's first iterate (the drivers' before_solve hooks ran first: lower ORDER).
        u, un, v, h = self.problem.u.x.array, self.u_prev.x.array, self.velocity.x.array, self.dt.value
        if self.predictor == "inertial":
            u[:] = un + h * v
        elif self.predictor == "extrapolate":
            u[:] = un + h * (2.0 * v - self.velocity_prev.x.array)
        else:
            u[:] = un
            if self.predictor == "surface":
                for d in self.drivers:
                    u += d.predicted_motion().ravel()

    def after_solve(self, t):
        u = self.problem.u.x.array
        self.velocity_prev.x.array[:] = self.velocity.x.array
        self.velocity.x.array[:] = (u - self.u_prev.x.array) / self.dt.value
        self.u_prev.x.array[:] = u

    def output_fields(self):
        return [self.velocity]

    def checkpoint(self):
        return {"vertex/u_prev": self.u_prev.x.array.reshape(-1, 3).copy(),
                "vertex/velocity": self.velocity.x.array.reshape(-1, 3).copy(),
                "vertex/velocity_prev": self.velocity_prev.x.array.reshape(-1, 3).copy()}

    def restore(self, state):
        self.u_prev.x.array[:] = state["vertex/u_prev"].ravel()
        self.velocity.x.array[:] = state["vertex/velocity"].ravel()
        # checkpoints written before extrapolation existed: v_{n−1} = v_n (a linear start)
        self.velocity_prev.x.array[:] = state.get("vertex/velocity_prev", state["vertex/velocity"]).ravel()

EFFECT = Inertia
