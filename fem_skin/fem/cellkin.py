"""Per-cell P1 kinematics in numpy: the part of the math UFL cannot do in closed form.

For P1 elements F is constant per cell, so the runtime can evaluate it from nodal positions,
take signed SVDs (frames for co-rotated/ARAP/biphasic in 3D), and project element Hessians to
positive semi-definite for projected Newton — all vectorised over cells.

Membranes work in each cell's rest tangent basis T = [t₁, t₂] (t₁ × t₂ = N, the dolfinx
CellNormal of the cell's vertex order), where F restricted to the surface is a 3×2 matrix.
"""
from __future__ import annotations

import numpy as np

# Denominators σ_i ± σ_j (and σ_i on membranes) smaller than this are held at ±this, so a
# collapsed cell's rotation terms stay finite.
COLLAPSE_EPS = 1e-12
# σ_i and σ_j closer than this (relative) are equal: the flip eigenvalue takes its limit there.
EQUAL_SIGMA_REL = 1e-8


def _normalize(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


class CellKinematics:
    def __init__(self, X_cells: np.ndarray, dim: int):
        """X_cells: (ncells, nodes, 3) rest positions in the cell's dof order."""
        self.dim = dim
        E = X_cells[:, 1:] - X_cells[:, :1]                      # (n, dim, 3) rest edges
        if dim == 3:
            self.T = np.broadcast_to(np.eye(3), (len(E), 3, 3)).copy()
            self.N = None
        else:
            self.N = _normalize(np.cross(E[:, 0], E[:, 1]))
            t1 = _normalize(E[:, 0])
            self.T = np.stack([t1, np.cross(self.N, t1)], axis=2)  # (n, 3, 2)
        Dm = np.einsum("nkp,nik->npi", self.T, E)                 # (n, dim, dim): Dm[:, :, i] = Tᵀ e_i
        Dm_inv = np.linalg.inv(Dm)
        # Gradients of the P1 shape functions in tangent coordinates: rows of Dm⁻¹, node 0 = −sum.
        G = np.empty((len(E), dim + 1, dim))
        G[:, 1:] = Dm_inv
        G[:, 0] = -Dm_inv.sum(axis=1)
        self.G = G
        # B maps nodal displacements (a, l) to tangent-F entries (k, p): δ_kl G[a, p].
        nodes = dim + 1
        B = np.zeros((len(E), 3, dim, nodes, 3))
        for k in range(3):
            B[:, k, :, :, k] = np.swapaxes(G, 1, 2)
        self.B = B.reshape(len(E), 3 * dim, 3 * nodes)
        self.measure = np.abs(np.linalg.det(Dm)) / (6.0 if dim == 3 else 2.0)

    def F_tangent(self, x_cells: np.ndarray) -> np.ndarray:
        """(n, 3, dim) deformation gradient from the rest tangent space: Σ_a x_a ⊗ G_a."""
        return np.einsum("nai,naj->nij", x_cells, self.G)

    def F_full(self, x_cells: np.ndarray) -> np.ndarray:
        """(n, 3, 3) F as UFL sees it (F N = 0 on membranes)."""
        return np.einsum("nij,nkj->nik", self.F_tangent(x_cells), self.T)

    # -- signed SVD (Irving et al. 2004 convention) --------------------------------------------
    def signed_svd(self, x_cells: np.ndarray, reference_normals: np.ndarray | None = None):
        """Frames U, V (n, 3, 3) and signed σ (n, dim) with U, V rotations (3D) and the
        reflection carried by the smallest σ. For membranes, U = [u₀, u₁, u₀×u₁] and
        V = [T v₀, T v₁, N]; σ₁ < 0 when the deformed triangle faces against the reference normal.
        """
        Ft = self.F_tangent(x_cells)
        U, s, Vt = np.linalg.svd(Ft, full_matrices=(self.dim == 3))
        V = np.swapaxes(Vt, 1, 2)
        if self.dim == 3:
            # Push reflections out of U and V into the last (smallest) singular value.
            fix_u = np.linalg.det(U) < 0
            U[fix_u, :, 2] *= -1
            s[fix_u, 2] *= -1
            fix_v = np.linalg.det(V) < 0
            V[fix_v, :, 2] *= -1
            s[fix_v, 2] *= -1
            return U, V, s
        # Membrane: make V a rotation of the tangent plane, then sign σ₁ by the reference normal.
        fix_v = np.linalg.det(V) < 0
        V[fix_v, :, 1] *= -1
        U[fix_v, :, 1] *= -1
        n_ref = self.N if reference_normals is None else reference_normals
        area_vec = np.cross(Ft[:, :, 0], Ft[:, :, 1])
        flip = np.einsum("ni,ni->n", area_vec, n_ref) < 0
        U[flip, :, 1] *= -1
        s[flip, 1] *= -1
        U3 = np.concatenate([U, np.cross(U[:, :, 0], U[:, :, 1])[:, :, None]], axis=2)
        V3 = np.concatenate([np.einsum("nij,njk->nik", self.T, V), self.N[:, :, None]], axis=2)
        return U3, V3, s

    # -- projected Newton ----------------------------------------------------------------------
    def restrict(self, H: np.ndarray, cells: np.ndarray | slice = slice(None)) -> np.ndarray:
        """∂²Ψ/∂F² (n,3,3,3,3) of `cells` → Hessian w.r.t. the 3×dim tangent F, (n, 3·dim, 3·dim).

        On a membrane this drops the directions F N ≠ 0 that P1 displacements cannot reach, so
        clamping does not remove curvature the element never sees."""
        if self.dim == 3:
            return H.reshape(len(H), 9, 9)
        T = self.T[cells]
        Hr = np.einsum("nkjlm,njp,nmq->nkplq", H, T, T, optimize=True)
        return Hr.reshape(len(H), 6, 6)

    @staticmethod
    def clamp(Hr: np.ndarray, mode: str = "clamp") -> np.ndarray:
        """Project to positive semi-definite: eigenvalues clamped at 0 (Teran et al. 2005 /
        Smith et al. 2019), or mirrored (|λ|, "abs": Chen et al. 2024), which keeps the
        curvature magnitude of compressed elements and avoids a singular global tangent."""
        Hs = 0.5 * (Hr + np.swapaxes(Hr, 1, 2))
        w, Q = np.linalg.eigh(Hs)
        w = np.abs(w) if mode == "abs" else np.maximum(w, 0.0)
        return (Q * w[:, None, :]) @ np.swapaxes(Q, 1, 2)

    def element_matrices(self, Hr: np.ndarray, cells: np.ndarray | slice = slice(None)) -> np.ndarray:
        """(n, 3·nodes, 3·nodes) element stiffness measure · Bᵀ H B in node-major (a, k) order."""
        B = self.B[cells]
        return np.swapaxes(B, 1, 2) @ Hr @ B * self.measure[cells][:, None, None]

    # -- rotation part of the Hessian of SVD-based energies -------------------------------------
    def rotation_hessian(self, U, V, sig, dpsi, d2psi, cells) -> np.ndarray:
        """Σ_i ψ_i ∂²σ_i/∂F² in the tangent-F basis [Smith, de Goes, Kim 2019, §4–5]:
        twist (ψ_i+ψ_j)/(σ_i+σ_j) and flip (ψ_i−ψ_j)/(σ_i−σ_j) modes per pair, and on a
        membrane the two out-of-plane modes ψ_i/σ_i (3×2 eigensystem). The flip quotient uses its
        limit ½(A_ii + A_jj) − A_ij when σ_i ≈ σ_j."""
        n, d = len(sig), self.dim
        if d == 3:
            Vt = V                                      # columns v_i in 3D
        else:
            Vt = np.einsum("njp,nji->npi", self.T[cells], V[:, :, :2])   # 2×2 in tangent coords
        out = np.zeros((n, 3 * d, 3 * d))

        def add(vec, lam):
            v = vec.reshape(n, -1)
            out[:] += lam[:, None, None] * v[:, :, None] * v[:, None, :]

        for i in range(d):
            for j in range(i + 1, d):
                ui, uj, vi, vj = U[:, :, i], U[:, :, j], Vt[:, :, i], Vt[:, :, j]
                outer = lambda a, b: a[:, :, None] * b[:, None, :]
                twist = (outer(ui, vj) - outer(uj, vi)) / np.sqrt(2.0)
                flip = (outer(ui, vj) + outer(uj, vi)) / np.sqrt(2.0)
                ssum, sdiff = sig[:, i] + sig[:, j], sig[:, i] - sig[:, j]
                lam_t = (dpsi[:, i] + dpsi[:, j]) / _safe(ssum)
                limit = 0.5 * (d2psi[:, i, i] + d2psi[:, j, j]) - d2psi[:, i, j]
                close = np.abs(sdiff) < EQUAL_SIGMA_REL * np.maximum(1.0, np.abs(sig[:, i]))
                lam_f = np.where(close, limit, (dpsi[:, i] - dpsi[:, j]) / _safe(sdiff))
                add(twist, lam_t)
                add(flip, lam_f)
        if d == 2:
            normal = U[:, :, 2]
            for i in range(2):
                o = normal[:, :, None] * Vt[:, None, :, i]
                add(o, dpsi[:, i] / _safe(sig[:, i]))
        return out


def _safe(x, eps=COLLAPSE_EPS):
    return np.where(np.abs(x) < eps, np.where(x < 0, -eps, eps), x)
