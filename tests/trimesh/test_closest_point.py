"""Closest point on a triangle mesh (fem_skin.trimesh.closest_point) against an independent brute force."""

import numpy as np
import pytest

from fem_skin.trimesh import closest_point as cp

BACKENDS = ["kdtree"] + (["igl"] if cp.has_igl() else [])


def bumpy_sphere(n_theta=14, n_phi=24, seed=0):
    """Closed, irregular triangle mesh: a UV sphere with radial noise."""
    rng = np.random.default_rng(seed)
    th = np.linspace(0, np.pi, n_theta + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_phi, endpoint=False)
    V = [[0, 0, 1.0]] + [[np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)] for t in th for p in ph]
    V += [[0, 0, -1.0]]
    V = np.array(V) * (1 + 0.15 * rng.uniform(-1, 1, (len(V), 1)))
    F = []
    ring = lambda i, j: 1 + i * n_phi + (j % n_phi)
    for j in range(n_phi):
        F.append([0, ring(0, j), ring(0, j + 1)])
        F.append([len(V) - 1, ring(n_theta - 2, j + 1), ring(n_theta - 2, j)])
    for i in range(n_theta - 2):
        for j in range(n_phi):
            F += [[ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)], [ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]]
    return V, np.array(F)


def brute_force_closest(V, F, P):
    """Per point and face: the in-plane projection if it falls inside, else the best of the three edges."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    best_d = np.full(len(P), np.inf)
    best_x = np.zeros_like(P)
    for k, p in enumerate(P):
        e1, e2 = B - A, C - A
        n = np.cross(e1, e2)
        n2 = np.einsum("ij,ij->i", n, n)
        w = p - A
        # barycentrics of the plane projection (Cramer's rule on the normal equations)
        g11, g12, g22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        r1, r2 = (w * e1).sum(1), (w * e2).sum(1)
        det = g11 * g22 - g12 * g12
        b1 = (g22 * r1 - g12 * r2) / det
        b2 = (g11 * r2 - g12 * r1) / det
        inside = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (n2 > 0)
        cands = [np.where(inside[:, None], A + b1[:, None] * e1 + b2[:, None] * e2, np.inf)]
        for s, t in ((A, B), (B, C), (C, A)):
            d = t - s
            u = np.clip(((p - s) * d).sum(1) / (d * d).sum(1), 0, 1)
            cands.append(s + u[:, None] * d)
        X = np.stack(cands)  # (4, nf, 3)
        dist = np.linalg.norm(X - p, axis=-1)
        i, j = np.unravel_index(np.nanargmin(dist), dist.shape)
        best_d[k], best_x[k] = dist[i, j], X[i, j]
    return best_d, best_x


@pytest.mark.parametrize("backend", BACKENDS)
def test_closest_point_distance_and_foot_point_match_brute_force(backend):
    V, F = bumpy_sphere()
    rng = np.random.default_rng(3)
    P = np.concatenate([rng.normal(0, 0.8, (150, 3)), rng.normal(0, 3.0, (50, 3))])
    res = cp.closest_point(V, F, P, backend=backend)
    d_ref, x_ref = brute_force_closest(V, F, P)
    np.testing.assert_allclose(res.distance, d_ref, atol=1e-12)
    np.testing.assert_allclose(res.point, x_ref, atol=1e-10)
    assert np.all(res.bary >= 0) and np.allclose(res.bary.sum(axis=1), 1.0)
    foot = np.einsum("ni,nij->nj", res.bary, V[F[res.face]])
    np.testing.assert_allclose(foot, res.point, atol=1e-14)


@pytest.mark.parametrize("backend", BACKENDS)
def test_closest_point_of_points_on_the_surface_is_the_point_itself(backend):
    V, F = bumpy_sphere(seed=4)
    rng = np.random.default_rng(5)
    f = rng.integers(0, len(F), 300)
    b = rng.dirichlet([1, 1, 1], 300)
    P = np.einsum("ni,nij->nj", b, V[F[f]])
    res = cp.closest_point(V, F, P, backend=backend)
    assert res.distance.max() < 1e-12
    np.testing.assert_array_equal(res.face, f)
    np.testing.assert_allclose(res.bary, b, atol=1e-10)


def test_closest_point_on_zero_area_face_uses_its_edges_without_nan():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])  # face 0 is collinear (zero area)
    res = cp.closest_point(V, F, [[1.0, -0.5, 0.3]], backend="kdtree")
    assert np.isfinite(res.bary).all()
    np.testing.assert_allclose(res.point, [[1.0, 0.0, 0.0]], atol=1e-14)
    np.testing.assert_allclose(res.distance, [np.hypot(0.5, 0.3)], atol=1e-14)
