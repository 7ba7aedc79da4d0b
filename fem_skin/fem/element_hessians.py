"""Element Hessians of the elastic energy in numpy: exact, or projected to positive semi-definite.

For P1 elements ∂²Ψ/∂F² is constant per cell. UFL evaluates it per cell (a compiled
``fem.Expression``); this module completes it with the rotation terms of SVD-frame models
(co-rotated, ARAP, biphasic: with frozen frames UFL misses Σ ψ_i ∂²σ_i/∂F²), maps it to the
element stiffness Bᵀ H B and, for projected Newton, filters its eigenvalues. The global
tangent assembles from these when the elastic Hessian must be projected or completed; the plain
exact tangent of invariant models comes from the compiled UFL Jacobian instead (faster).

Projection is per element and only changes elements whose Hessian is indefinite (a PSD
matrix is its own projection), so "projected" tangents differ from the exact one only where the
exact one would not give a descent direction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem_skin.fem import compat
from fem_skin.fem.cellkin import CellKinematics


@dataclass
class ElasticBlock:
    """One material's cells (owned, local indices) with its compiled Hessian expressions."""
    cells: np.ndarray
    hessian: object                 # fem.Expression of ∂²Ψ/∂F² (3,3,3,3) per cell
    sigma_channel: object | None    # fem.Expression of (ψ_i, ∂²Ψ/∂σ_i∂σ_j) for SVD models

    def __iter__(self):             # (cells, hessian, sigma_channel), as the tests unpack it
        return iter((self.cells, self.hessian, self.sigma_channel))


class ElasticHessians:
    """The element-Hessian machinery of one problem: signed-SVD frames and per-cell tangents."""

    def __init__(self, msh, cell_dofs: np.ndarray, cellkin: CellKinematics):
        self.msh = msh
        self.cell_dofs = cell_dofs
        self.cellkin = cellkin
        self.blocks: list[ElasticBlock] = []
        self.svd = None                 # latest (U, V, σ) per local cell, set by the frame updater
        self.projection = "abs"         # "abs" (|λ|) or "clamp" (max(λ, 0)): see cellkin.clamp

    def add(self, cells, hessian, sigma_channel=None):
        self.blocks.append(ElasticBlock(np.asarray(cells), hessian, sigma_channel))

    @property
    def needs_rotation_terms(self) -> bool:
        return any(b.sigma_channel is not None for b in self.blocks)

    def element_hessians(self, cells: np.ndarray, expr, sigma_channel=None,
                         project: bool = False) -> np.ndarray:
        """Per-cell Hessian w.r.t. the tangent F, (n, 3·dim, 3·dim): UFL's ∂²Ψ/∂F², plus the
        rotation terms of SVD models, optionally projected to positive semi-definite."""
        ck = self.cellkin
        vals = compat.eval_expression(expr, self.msh, cells)
        H = vals.reshape(len(cells), -1, 81)[:, 0].reshape(-1, 3, 3, 3, 3)
        Hr = ck.restrict(H, cells)
        if sigma_channel is not None:
            d = ck.dim
            sc = compat.eval_expression(sigma_channel, self.msh, cells)
            sc = sc.reshape(len(cells), -1, d + d * d)[:, 0]
            U, V, sig = (a[cells] for a in self.svd)
            Hr = Hr + ck.rotation_hessian(U, V, sig, sc[:, :d], sc[:, d:].reshape(-1, d, d), cells)
        return project_indefinite(Hr, self.projection) if project else Hr

    def add_to(self, problem, A, project: bool) -> None:
        """A += Σ_e Bᵀ H_e B |e| over every material block (Dirichlet rows/columns untouched)."""
        ck = self.cellkin
        for block in self.blocks:
            if len(block.cells) == 0:
                continue
            Hr = self.element_hessians(block.cells, block.hessian, block.sigma_channel, project)
            problem.add_element_matrices(A, self.cell_dofs[block.cells],
                                         ck.element_matrices(Hr, block.cells))


def project_indefinite(Hr: np.ndarray, mode: str) -> np.ndarray:
    """Eigenvalue filter (|λ| or max(λ, 0), see CellKinematics.clamp) of the indefinite element
    Hessians only; positive semi-definite ones are kept as they are."""
    Hs = 0.5 * (Hr + np.swapaxes(Hr, 1, 2))
    w, Q = np.linalg.eigh(Hs)
    neg = w[:, 0] < 0.0
    if neg.any():
        wn = np.abs(w[neg]) if mode == "abs" else np.maximum(w[neg], 0.0)
        Hs[neg] = (Q[neg] * wn[:, None, :]) @ np.swapaxes(Q[neg], 1, 2)
    return Hs
