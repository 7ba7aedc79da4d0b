"""Deformation kinematics shared by every constitutive model.

Two element kinds reach the models through one object:

* tetrahedra: ``F = I + ∇u`` (3×3, ``J = det F`` signed);
* membranes (triangles of a surface in 3D): ``F = P + ∇_s u`` with ``P = I − N⊗N`` the rest
  tangent projector and ``∇_s`` the surface gradient, so ``F N = 0`` and F maps the rest tangent
  plane onto the deformed one. Its area ratio is ``|cof(F + N⊗N) N|``; the sign comes from a
  reference normal (the rest normal, or the kinematic surface normal for skin), because a 3×2 map
  cannot tell an inverted triangle from a flipped one on its own.

Models that need singular values UFL cannot give in closed form read them from signed-SVD frames
``U, V`` that the runtime computes per cell (``σ_i = u_iᵀ F v_i``). With the frames frozen, the
value and the gradient of a rotation-invariant energy are exact (∂σ_i/∂F = u_i v_iᵀ); only the
Hessian loses the terms from rotating frames.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import ufl


@dataclass
class Kinematics:
    F: ufl.core.expr.Expr
    dim: int                      # 3 for tets, 2 for membranes
    N: Optional[ufl.core.expr.Expr] = None          # rest unit normal (membranes)
    reference_normal: Optional[ufl.core.expr.Expr] = None   # sign of J (membranes)
    U: Optional[ufl.core.expr.Expr] = None          # signed-SVD frames, 3×3 cell fields
    V: Optional[ufl.core.expr.Expr] = None
    # σ_i as ufl.variables, so the runtime can take ∂Ψ/∂σ_i for the rotation part of the Hessian.
    sigma_variables: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    # -- construction -------------------------------------------------------------------------
    @staticmethod
    def tet(u, **frames) -> "Kinematics":
        return Kinematics(ufl.Identity(3) + ufl.grad(u), 3, **frames)

    @staticmethod
    def membrane(u, N, reference_normal=None, **frames) -> "Kinematics":
        P = ufl.Identity(3) - ufl.outer(N, N)
        return Kinematics(P + ufl.grad(u), 2, N=N, reference_normal=reference_normal, **frames)

    def with_F(self, F) -> "Kinematics":
        """Same element kind and frames, another F (a ufl.variable for Hessians, F F_a⁻¹ …)."""
        return Kinematics(F, self.dim, self.N, self.reference_normal, self.U, self.V)

    # -- invariants ---------------------------------------------------------------------------
    @property
    def I_C(self):
        """‖F‖_F² = tr(FᵀF); for a membrane this is the trace of the 2×2 tangent C."""
        return ufl.inner(self.F, self.F)

    @property
    def area_vector(self):
        """cof(F + N⊗N) N = (F t₁)×(F t₂): deformed normal scaled by the area ratio."""
        return ufl.cofac(self.F + ufl.outer(self.N, self.N)) * self.N

    @property
    def J(self):
        """Signed volume (tet) or area (membrane) ratio.

        A free membrane (no reference normal) uses sign(a·N)|a| with the rest normal N: exact
        area ratio, invariant under rotations that keep the sheet's side. A membrane with a
        reference normal n (skin on a kinematic surface) uses the projected area ratio a·n: a
        polynomial in F, continuous and smooth through inversion and through tilts past 90°
        (where sign·|a| jumps), equal to the area ratio while the skin lies on the surface.
        """
        if self.dim == 3:
            return ufl.det(self.F)
        a = self.area_vector
        if self.reference_normal is not None:
            return ufl.dot(a, self.reference_normal)
        return ufl.sign(ufl.dot(a, self.N)) * ufl.sqrt(ufl.dot(a, a))

    @property
    def identity(self):
        """Identity of the material tangent space (I, or P = I − N⊗N on a membrane)."""
        if self.dim == 3:
            return ufl.Identity(3)
        return ufl.Identity(3) - ufl.outer(self.N, self.N)

    @property
    def green_strain(self):
        return 0.5 * (self.F.T * self.F - self.identity)

    # -- singular values ----------------------------------------------------------------------
    @property
    def has_frames(self) -> bool:
        return self.U is not None and self.V is not None

    def sigma(self, i: int):
        """Signed singular value i from the frozen frames (smallest one carries the reflection)."""
        if not self.has_frames:
            raise ValueError("this model needs signed-SVD frames U, V (set by the runtime)")
        if i not in self.sigma_variables:
            u = ufl.as_vector([self.U[j, i] for j in range(3)])
            v = ufl.as_vector([self.V[j, i] for j in range(3)])
            self.sigma_variables[i] = ufl.variable(ufl.dot(u, self.F * v))
        return self.sigma_variables[i]

    def sum_sigma(self):
        """σ₀ + … : closed form on membranes, from frames on tets.

        For a 2×2 map (σ₀ + σ₁)² = I_C + 2J with signed J, so the membrane needs no SVD and keeps
        an exact Hessian; in 3D tr(S) of the polar decomposition has no such closed form.
        """
        if self.dim == 2 and not self.has_frames:
            return ufl.sqrt(self.I_C + 2 * self.J)
        return sum(self.sigma(i) for i in range(self.dim))
