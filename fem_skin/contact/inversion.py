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


def _dets(X: np.ndarray, u: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """det of each tet's edge matrix at X + u (6 × its signed volume)."""
    return _triple(*_edges((X + u)[cells]))


class InversionGuard:
    """The line search's endpoint check (``admits``, fem_skin.solver.newton "Line-search
    filters"): a trial state is refused when a tet that is not inverted now has det F ≤ 0 there.
    It limits nothing along the way (``(u, du) -> 1``), so unlike InversionFilter's slack it
    lets a tet come as close to flat as the energy takes it. Why contact needs it: the barrier
    pushes the belly's boundary vertices, and a full Newton step of an inversion-tolerant model
    (snh) can carry one through its tet's opposite face, into a basin of equilibria with that
    tet inside out (bicep_bone, time.frames = 2: a full step after the bones reached their pose
    inverted 5 belly tets at the insertion junction, and Newton converged with 1 inverted,
    J = −0.018, where the scene without contact keeps J ≥ 0.052)."""

    def __init__(self, mesh):
        self.cells = mesh.cell_dofs[: mesh.num_cells_owned]
        self.X = mesh.X
        self.time = 0.0
        self.refused = 0                    # trial states refused (over the frame)
        self.last = None                    # (cells, their least J now) of the last refusal

    def failure_report(self):
        """(message part, failure-record fields) naming the tets the last refused trial would
        have inverted (this rank's owned cells), or None when it refused none this solve."""
        if self.last is None:
            return None
        cells, j = self.last
        shown = ", ".join(map(str, cells[:10])) + (f" … ({len(cells)} in all)" if len(cells) > 10 else "")
        return (f"the last step refused would have inverted tets {shown} (J ≥ {j:.3g} now): the "
                f"energy's descent turns them inside out",
                {"inverted_cells": [int(c) for c in cells], "min_jacobian": j})

    def __call__(self, u_flat: np.ndarray, du_flat: np.ndarray) -> float:
        return 1.0

    def admits(self, u_flat: np.ndarray, trial_flat: np.ndarray) -> bool:
        t0 = time.perf_counter()
        n = len(self.X)
        u, v = np.reshape(u_flat, (-1, 3))[:n], np.reshape(trial_flat, (-1, 3))[:n]
        now = _dets(self.X, u, self.cells)
        flipped = np.flatnonzero((now > 0) & (_dets(self.X, v, self.cells) <= 0))
        ok = len(flipped) == 0
        if not ok:
            self.refused += 1
            self.last = (flipped, float((now[flipped] / _dets(self.X, 0 * u, self.cells)[flipped]).min()))
        self.time += time.perf_counter() - t0
        return ok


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
