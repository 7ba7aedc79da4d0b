"""The compiled skin loops equal straightforward numpy/scipy references on a small bumpy mesh:
spring energy, forces and Hessian blocks (fem_skin.sliding.spring_kernels) against the closed forms
K = k_n n nᵀ + k_t (I − n nᵀ); the anchor jump metrics against anchor_points and rest_length;
face rings and hop counts against sparse-matrix powers and scipy's shortest paths; face normals,
anchor frames and phi against fem_skin.trimesh.surface and numpy."""
import numpy as np
import pytest
from scipy.sparse import csr_matrix, identity
from scipy.sparse.csgraph import shortest_path

from fem_skin.sliding import spring_kernels as SK
from fem_skin.sliding import frame_kernels as FK
from fem_skin.sliding import metric_kernels as MK
from fem_skin.sliding import metrics as M
from fem_skin.trimesh.barycentric import anchor_points
from fem_skin.trimesh.geometry import unit_face_normals
from fem_skin.trimesh.topology import face_neighbors
from tests.support.surfaces import grid


@pytest.fixture
def bumpy():
    X, F, _ = grid(9, 7, 0.0, 1.0, 0.0, 0.8)
    rng = np.random.default_rng(11)
    X = X + rng.normal(scale=0.02, size=X.shape)
    return X, F, face_neighbors(F)[0], rng


def spring_reference(X, u, stencils, rows, p, n, kn, kt):
    """(energy, forces (nv, 3), dense Hessian) of springs on stencil means, by the closed form."""
    m = stencils.shape[1]
    d = (X[stencils] + u[stencils]).mean(axis=1) - p[rows]
    K = (kn - kt)[rows, None, None] * n[rows, :, None] * n[rows, None, :] + kt[rows, None, None] * np.eye(3)
    f = np.einsum("aij,aj->ai", K, d)
    e = 0.5 * np.einsum("ai,ai->", d, f)
    b = np.zeros_like(X)
    H = np.zeros((3 * len(X),) * 2)
    for a, s in enumerate(stencils):
        for i in s:
            b[i] += f[a] / m
            for j in s:
                H[3 * i:3 * i + 3, 3 * j:3 * j + 3] += K[a] / m ** 2
    return e, b, H


@pytest.mark.parametrize("m", [1, 3])
def test_spring_kernels_equal_the_closed_form(bumpy, m):
    X, F, _, rng = bumpy
    stencils = np.arange(len(X))[:, None] if m == 1 else F.astype(np.int64)
    na = len(stencils) + 5                          # state arrays hold more anchors than are added
    rows = rng.permutation(na)[:len(stencils)]
    p = rng.normal(size=(na, 3))
    n = rng.normal(size=(na, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    kn, kt = rng.uniform(10, 100, na), rng.uniform(0.1, 1.0, na)
    u = rng.normal(scale=0.1, size=X.shape)
    e, b, H = spring_reference(X, u, stencils, rows, p, n, kn, kt)
    assert SK.energy(X, u, stencils, rows, p, n, kn, kt) == pytest.approx(e, rel=1e-13)
    free = np.ones(X.shape, bool)
    free[3] = [True, False, True]                   # a Dirichlet component keeps its row untouched
    got = np.zeros_like(X)
    SK.add_forces(X, u, stencils, rows, p, n, kn, kt, free, got)
    np.testing.assert_allclose(got, b * free, rtol=1e-13, atol=1e-13 * np.abs(b).max())
    pat = SK.BlockPattern(len(X), stencils)
    SK.add_blocks(stencils, rows, pat.pair[0], n, kn, kt, pat.blocks)
    dense = np.zeros_like(H)
    vals = pat.values(free).reshape(len(pat.entry_rows), 3, pat.WIDTH, 3)
    for e_, (r, cols) in enumerate(zip(pat.entry_rows[:, 0], pat.entry_cols)):
        for j, c in enumerate(cols):              # padding adds zeros to a column already present
            dense[3 * r:3 * r + 3, 3 * c:3 * c + 3] += vals[e_, :, j, :]
    mask = free.ravel().astype(float)
    np.testing.assert_allclose(dense, H * mask[:, None] * mask[None, :], atol=1e-12 * np.abs(H).max())


def test_anchor_jumps_equal_anchor_points_and_rest_length(bumpy):
    X0, F, _, rng = bumpy
    X = X0 * [1.3, 0.8, 1.0] + rng.normal(scale=0.01, size=X0.shape)   # a stretched current frame
    X[F[4]] = X[F[4, 0]]                            # one degenerate current face keeps the 3D length
    n_a = 60
    of, nf = rng.integers(0, len(F), n_a), rng.integers(0, len(F), n_a)
    of[:3] = 4
    ob, nb = rng.dirichlet(np.ones(3), n_a), rng.dirichlet(np.ones(3), n_a)
    p = anchor_points(X, F, of, ob)
    nrm = rng.normal(size=(n_a, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    x = p + rng.normal(scale=0.05, size=p.shape)
    h = 0.1
    out = [np.empty(n_a) for _ in range(4)]
    MK.anchor_jumps(X0, X, F.astype(np.int64), of, ob, nf, nb, x, p, nrm, h, *out)
    rest = np.linalg.norm(anchor_points(X0, F, nf, nb) - anchor_points(X0, F, of, ob), axis=1) / h
    d3 = np.linalg.norm(anchor_points(X, F, nf, nb) - p, axis=1) / h
    tang = (x - p) - np.einsum("ij,ij->i", nrm, x - p)[:, None] * nrm
    drive = np.linalg.norm(tang, axis=1) / h
    drive_rest = M.rest_length(X, X0, F, of, tang) / h
    for got, want in zip(out, (rest, d3, drive, drive_rest)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_face_rings_and_hops_equal_sparse_powers_and_shortest_paths(bumpy):
    X, F, N, rng = bumpy
    adj = M.face_adjacency(N)
    start = rng.integers(0, len(F), 25)
    depth = rng.integers(0, 6, 25)
    ptr, faces = M.face_rings(adj, start, depth)
    step = (adj + identity(len(F), format="csr")).astype(bool).astype(int)
    for i, (s, k) in enumerate(zip(start, depth)):
        reach = csr_matrix(([1], ([0], [s])), shape=(1, len(F)))
        for _ in range(k):
            reach = (reach @ step).astype(bool).astype(int)
        np.testing.assert_array_equal(faces[ptr[i]:ptr[i + 1]], np.sort(reach.indices))
    dst = rng.integers(0, len(F), 25)
    d = shortest_path(adj, unweighted=True, indices=start)[np.arange(25), dst]
    got = MK.hops(adj.indptr.astype(np.int64), adj.indices.astype(np.int64), start, dst)
    np.testing.assert_array_equal(got, d.astype(int))


def test_frame_kernels_equal_the_numpy_geometry(bumpy):
    X, F, _, rng = bumpy
    X[F[2]] = X[F[2, 0]]                            # a degenerate face: zero normal
    F = F.astype(np.int64)
    fn = np.empty((len(F), 3))
    FK.unit_face_normals(X, F, fn)
    np.testing.assert_allclose(fn, unit_face_normals(X, F), atol=1e-15)
    face, bary = rng.integers(0, len(F), 40), rng.dirichlet(np.ones(3), 40)
    face[0] = 2
    p, n = np.empty((40, 3)), np.empty((40, 3))
    FK.anchor_frames(X, F, fn, face, bary, p, n)
    np.testing.assert_allclose(p, anchor_points(X, F, face, bary), atol=1e-15)
    np.testing.assert_array_equal(n, fn[face])
    rest = rng.normal(size=(40, 3))
    ref = np.empty((40, 3))
    FK.reference_normals(n, rest, ref)
    np.testing.assert_array_equal(ref, np.where(np.linalg.norm(n, axis=1, keepdims=True) > 0, n, rest))
    u = rng.normal(scale=0.05, size=X.shape)
    cells = F[:40]
    area = rng.uniform(0.5, 2.0, 40)
    phi = np.empty(40)
    FK.signed_area_ratio(X, u, cells, ref, area, phi)
    x = (X + u)[cells]
    want = np.einsum("ij,ij->i", 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), ref) / area
    np.testing.assert_allclose(phi, want, rtol=1e-13, atol=1e-16)
