"""A line-search filter that keeps tets from inverting (IPC's injective step, ipc-sim/IPC
Energy::filterStepSize): the largest fraction of the step for which no tet that is not
inverted now has det F ≤ 0 along the straight line, times a slack of 0.8 (the first root of
det(x + α dx) = 0 from its cubic in α). Rigid bones can crush flesh that has nowhere to go; with
an inversion-tolerant model (snh) the crushed elements would otherwise turn inside out and an
impossible push would look like a solved one."""
from __future__ import annotations

import time

import numpy as np

SLACK = 0.8


def _edges(x):
    return x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]


def _triple(a, b, c):
    return np.einsum("ij,ij->i", a, np.cross(b, c))


def first_inversion(x: np.ndarray, dx: np.ndarray, limit: float) -> np.ndarray:
    """Per tet (n, 4, 3) positions and step: the first α in (0, limit] with det = 0, else inf."""
    a1, a2, a3 = _edges(x)
    b1, b2, b3 = _edges(dx)
    c0 = _triple(a1, a2, a3)
    c1 = _triple(b1, a2, a3) + _triple(a1, b2, a3) + _triple(a1, a2, b3)
    c2 = _triple(a1, b2, b3) + _triple(b1, a2, b3) + _triple(b1, b2, a3)
    c3 = _triple(b1, b2, b3)
    out = np.full(len(x), np.inf)
    # Only tets positive now whose det can reach 0 by α = limit need a root.
    bound = np.abs(c1) * limit + np.abs(c2) * limit ** 2 + np.abs(c3) * limit ** 3
    for i in np.flatnonzero((c0 > 0) & (bound >= c0)):
        r = np.roots([c3[i], c2[i], c1[i], c0[i]])
        r = r[(np.abs(r.imag) <= 1e-12 * max(1.0, np.abs(r).max())) & (r.real > 0)].real
        r = r[r <= limit]
        if len(r):
            out[i] = r.min()
    return out


class InversionFilter:
    """``(u, du) -> α``: SLACK × the first inversion along du (1 when none within 1/SLACK)."""

    def __init__(self, mesh):
        self.cells = mesh.cell_dofs[: mesh.num_cells_owned]
        self.X = mesh.X
        self.time = 0.0
        self.min_step = 1.0

    def __call__(self, u_flat: np.ndarray, du_flat: np.ndarray) -> float:
        t0 = time.perf_counter()
        u, du = np.reshape(u_flat, (-1, 3)), np.reshape(du_flat, (-1, 3))
        n = len(self.X)
        x = (self.X + u[:n])[self.cells]
        root = first_inversion(x, du[:n][self.cells], 1.0 / SLACK)
        alpha = float(min(1.0, SLACK * root.min())) if len(root) else 1.0
        self.min_step = min(self.min_step, alpha)
        self.time += time.perf_counter() - t0
        return alpha
