"""Compiled loops of the projection springs (``fem_skin.sliding.springs``): energy, force and Hessian
blocks of zero-length anisotropic springs on the mean of a stencil of m skin points (m = 1: a
vertex anchor, m = 3: a face anchor).

Why compiled: the springs are evaluated at every Newton iteration and line-search trial on
every anchor (28.5k on the raccoon skin); numpy needs a (n, m, 3) gather and several (n, 3)
temporaries per call, a loop needs none. Each function takes ``stencils`` (n, m) of local dof
blocks and ``rows`` (n,), the anchor index of each stencil into the per-anchor state arrays.
"""
from __future__ import annotations

import numba
import numpy as np

import fem_skin.trimesh.numba_cache  # noqa: F401 - cache=True keyed on the sources inlined


@numba.njit(cache=True, inline="always")
def _offset(X, u, stencils, r, p, a):
    """δ = mean over stencil r of (X + u) − p[a], as three scalars (no array temporaries)."""
    m = stencils.shape[1]
    w = 1.0 / m
    d0 = d1 = d2 = 0.0
    for i in range(m):
        s = stencils[r, i]
        d0 += X[s, 0] + u[s, 0]
        d1 += X[s, 1] + u[s, 1]
        d2 += X[s, 2] + u[s, 2]
    return d0 * w - p[a, 0], d1 * w - p[a, 1], d2 * w - p[a, 2]


@numba.njit(cache=True)
def offsets(X, u, stencils, rows, point, out):
    """out[r] = δ of stencil r against its anchor point[rows[r]]."""
    for r in range(stencils.shape[0]):
        out[r, 0], out[r, 1], out[r, 2] = _offset(X, u, stencils, r, point, rows[r])


@numba.njit(cache=True)
def energy(X, u, stencils, rows, point, normal, k_normal, k_tangent):
    """Σ ½ k_n (n·δ)² + ½ k_t (|δ|² − (n·δ)²) over the stencils."""
    e = 0.0
    for r in range(stencils.shape[0]):
        a = rows[r]
        d0, d1, d2 = _offset(X, u, stencils, r, point, a)
        dn = normal[a, 0] * d0 + normal[a, 1] * d1 + normal[a, 2] * d2
        dd = d0 * d0 + d1 * d1 + d2 * d2
        e += 0.5 * (k_normal[a] * dn * dn + k_tangent[a] * (dd - dn * dn))
    return e


@numba.njit(cache=True)
def add_forces(X, u, stencils, rows, point, normal, k_normal, k_tangent, free, b):
    """b[s_i] += K δ / m on each free component of each stencil node (∂x_a/∂x_i = I/m),
    K δ = k_t δ + (k_n − k_t)(n·δ) n."""
    m = stencils.shape[1]
    inv = 1.0 / m
    for r in range(stencils.shape[0]):
        a = rows[r]
        d0, d1, d2 = _offset(X, u, stencils, r, point, a)
        n0, n1, n2 = normal[a, 0], normal[a, 1], normal[a, 2]
        kt = k_tangent[a]
        w = (k_normal[a] - kt) * (n0 * d0 + n1 * d1 + n2 * d2)
        f0, f1, f2 = (kt * d0 + w * n0) * inv, (kt * d1 + w * n1) * inv, (kt * d2 + w * n2) * inv
        for i in range(m):
            s = stencils[r, i]
            if free[s, 0]:
                b[s, 0] += f0
            if free[s, 1]:
                b[s, 1] += f1
            if free[s, 2]:
                b[s, 2] += f2


@numba.njit(cache=True)
def add_blocks(stencils, rows, pair, normal, k_normal, k_tangent, blocks):
    """blocks[pair[r, i, j]] += K_a / m² for every node pair (i, j) of stencil r: the Hessian of
    a spring on the mean of m points puts K / m² on every block of its stencil."""
    m = stencils.shape[1]
    for r in range(stencils.shape[0]):
        a = rows[r]
        kn, kt = k_normal[a] / (m * m), k_tangent[a] / (m * m)
        for i in range(m):
            for j in range(m):
                k = pair[r, i, j]
                for p in range(3):
                    for q in range(3):
                        blocks[k, p, q] += (kn - kt) * normal[a, p] * normal[a, q]
                    blocks[k, p, p] += kt


@numba.njit(cache=True)
def row_entries(blocks, entry, slot, row, col, free, values):
    """values[entry[k], p, slot[k], q] = blocks[k, p, q], zero on Dirichlet rows and columns
    (free[row[k], p], free[col[k], q] false): the blocks laid out as padded block rows."""
    for k in range(blocks.shape[0]):
        e, j, r, c = entry[k], slot[k], row[k], col[k]
        for p in range(3):
            for q in range(3):
                values[e, p, j, q] = blocks[k, p, q] if (free[r, p] and free[c, q]) else 0.0


class BlockPattern:
    """The distinct (row block, column block) pairs that a set of stencils touches, found once
    (the skin's topology is fixed), so each new spring state is one accumulation into these
    3×3 blocks and one PETSc insertion, not one 9m² insertion per anchor. The insertion takes
    the pairs as block rows of at most ``WIDTH`` columns (one PETSc call per padded row; padding
    repeats the entry's last column with zero values, so columns stay sorted for PETSc's search)."""

    WIDTH = 8

    def __init__(self, n_blocks: int, *stencils: np.ndarray):
        keys = [(s[:, :, None] * n_blocks + s[:, None, :]).ravel() for s in stencils]
        uniq, inv = np.unique(np.concatenate(keys), return_inverse=True)   # sorted: grouped by row
        self.pair, start = [], 0
        for s, k in zip(stencils, keys):
            self.pair.append(inv[start:start + k.size].reshape(s.shape[0], s.shape[1], s.shape[1]))
            start += k.size
        self.row, self.col = uniq // n_blocks, uniq % n_blocks
        self.blocks = np.zeros((len(uniq), 3, 3))
        # Padded block rows: pair k is slot j % WIDTH of entry (first entry of its row) + j // WIDTH,
        # j its place in its row.
        first = np.searchsorted(self.row, self.row, side="left")
        j = np.arange(len(uniq)) - first
        new_entry = (j % self.WIDTH) == 0
        self.entry = np.cumsum(new_entry) - 1
        self.slot = j % self.WIDTH
        heads = np.flatnonzero(new_entry)
        self.entry_rows = np.ascontiguousarray(self.row[heads, None], np.int32)
        last = np.append(heads[1:], len(uniq)) - 1
        cols = np.repeat(self.col[last, None], self.WIDTH, axis=1)
        cols[self.entry, self.slot] = self.col
        self.entry_cols = np.ascontiguousarray(cols, np.int32)
        self._values = np.zeros((len(heads), 3, self.WIDTH, 3))

    def values(self, free: np.ndarray) -> np.ndarray:
        """The accumulated blocks with Dirichlet rows and columns zeroed, per padded row."""
        row_entries(self.blocks, self.entry, self.slot, self.row, self.col, free, self._values)
        return self._values.reshape(len(self._values), -1)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel for the types the springs pass, so the
    cost is set-up time, not the first frame's."""
    X, v, i = np.zeros((1, 3)), np.zeros(1), np.zeros(1, np.int64)
    st = np.zeros((1, 1), np.int64)
    free = np.ones((1, 3), bool)
    offsets(X, X, st, i, X, np.zeros((1, 3)))
    energy(X, X, st, i, X, X, v, v)
    add_forces(X, X, st, i, X, X, v, v, free, np.zeros((1, 3)))
    add_blocks(st, i, np.zeros((1, 1, 1), np.int64), X, v, v, np.zeros((1, 3, 3)))
    row_entries(np.zeros((1, 3, 3)), i, i, i, i, free, np.zeros((1, 3, 1, 3)))
