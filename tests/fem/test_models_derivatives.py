"""Derivative consistency, rest-state facts, invariance and the projected-Newton eigensystem, on
assembled dolfinx forms (HOBAK protocol, constitutive-models.md §2.3 and §5.4)."""
import numpy as np
import pytest
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.compat import fpetsc
from tests.support.elastic import (KINDS, MODELS, homogeneous_energy, lame, make_problem, random_rotation,
                           set_homogeneous)


def _perturbed(p, rng, scale, invert_one=False):
    """Random nodal displacement; optionally push one node through its opposite face."""
    X = p.mesh.X
    U = scale * rng.standard_normal(X.shape)
    if p.mesh.dim == 2:
        U[:, 2] *= 0.3
    if invert_one:
        c = p.mesh.cell_dofs[0]
        xc = X[c] + U[c]
        # reflect the last node of cell 0 through the plane (line) of the others
        if p.mesh.dim == 3:
            n = np.cross(xc[1] - xc[0], xc[2] - xc[0])
            n /= np.linalg.norm(n)
            U[c[3]] -= 2 * np.dot(xc[3] - xc[0], n) * n
        else:
            e = xc[1] - xc[0]
            e /= np.linalg.norm(e)
            r = xc[2] - xc[0]
            perp = r - np.dot(r, e) * e
            U[c[2]] -= 2 * perp
    return U


def _state(p, U):
    p.u.x.array[:] = U.ravel()
    p.u.x.scatter_forward()
    p.refresh_fields()


def _residual(p):
    x = compat.petsc_vec(p.u)
    p.assemble_residual(x, p.b)
    return p.b.getArray().copy()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("inverted", [False, True])
def test_assembled_residual_and_jacobian_match_finite_differences_of_energy(model, kind, inverted):
    if model == "neohookean" and inverted:
        pytest.skip("Bonet-Wood NH is undefined for J <= 0 (tested in test_inversion)")
    rng = np.random.default_rng(7)
    p = make_problem(model, kind, E=3.0, nu=0.35, n=(2, 2, 1) if kind == "tet" else (2, 2))
    p.compile(projected_newton=False)
    U = _perturbed(p, rng, 0.08, invert_one=inverted)
    if inverted:
        c = p.mesh.cell_dofs[0]
        _state(p, U)
        assert np.linalg.det(p.cellkin.F_tangent(p.current_cell_positions()[[0]])[0][:2, :2]
                             if kind == "membrane" else
                             p.cellkin.F_full(p.current_cell_positions()[[0]])[0]) < 0
    _state(p, U)
    R = _residual(p)
    d = rng.standard_normal(U.shape).ravel()
    h = 1e-6
    _state(p, U + h * d.reshape(U.shape)); ep = p.energy(); Rp = _residual(p)
    _state(p, U - h * d.reshape(U.shape)); em = p.energy(); Rm = _residual(p)
    fd_grad = (ep - em) / (2 * h)
    assert R @ d == pytest.approx(fd_grad, rel=1e-6, abs=1e-9)
    _state(p, U)
    p.assemble_jacobian(p.A)
    Jd = p.A.createVecLeft()
    v = p.A.createVecRight()
    v.setArray(d)
    p.A.mult(v, Jd)
    fd = (Rp - Rm) / (2 * h)
    assert np.linalg.norm(Jd.getArray() - fd) <= 1e-5 * np.linalg.norm(fd) + 1e-9


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", MODELS)
def test_rest_state_is_stress_free_with_linear_rest_hessian(model, kind):
    """P(I) = 0; rest Hessian eigenvalues [0,0,0, 2μ×5, 2μ+3λ] (tets) or, for the 3×2 membrane F,
    [0 (rotation), 0, 0 (out of plane), 2μ, 2μ, 2μ+2λ_2D] (§5.4 item 2)."""
    E, nu = 2.0, 0.3
    dim = 3 if kind == "tet" else 2
    mu, lam = lame(E, nu, dim)
    if model == "arap":
        lam = 0.0
    p = make_problem(model, kind, E, nu)
    p.compile(projected_newton=False)
    set_homogeneous(p, np.eye(3))
    assert np.abs(_residual(p)).max() < 1e-12
    cells = np.array([0], np.int32)
    for c, expr, sc in p._elastic_hessians:
        H = p.element_hessians(cells, expr, sc)[0]
    w = np.sort(np.linalg.eigvalsh(0.5 * (H + H.T)))
    if dim == 3:
        ref = [0, 0, 0] + [2 * mu] * 5 + [2 * mu + 3 * lam]
    else:
        ref = [0, 0, 0, 2 * mu, 2 * mu, 2 * mu + 2 * lam]
    assert w == pytest.approx(np.sort(ref), abs=1e-9)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", MODELS)
def test_energy_is_rotation_invariant_and_stress_rotates(model, kind):
    rng = np.random.default_rng(11)
    p = make_problem(model, kind, E=1.0, nu=0.3)
    F = np.eye(3) + 0.25 * rng.standard_normal((3, 3))
    if kind == "membrane":
        F[:, 2] = 0.0
        F[2, 2] = 0.0
        F[:2, :2] = np.eye(2) + 0.25 * rng.standard_normal((2, 2))
        F[2, :2] = 0.1 * rng.standard_normal(2)
    if model == "neohookean" and np.linalg.det(F[:2, :2] if kind == "membrane" else F) <= 0:
        F = F.T @ F if kind == "tet" else F
    R = random_rotation(rng)
    if kind == "membrane":
        # A membrane's J is signed by the rest normal, so invariance holds for rotations that
        # keep the deformed normal on the same side (the skin's reference normal rotates with it).
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        K = np.cross(np.eye(3), axis)
        R = np.eye(3) + np.sin(0.6) * K + (1 - np.cos(0.6)) * K @ K
    e1 = homogeneous_energy(p, F)
    e2 = homogeneous_energy(p, R @ F)
    assert e2 == pytest.approx(e1, rel=1e-11, abs=1e-13)
    # Mesh forces of a rotated, non-homogeneous state rotate with it; they sum to zero.
    U = 0.05 * rng.standard_normal(p.mesh.X.shape)
    x = p.mesh.X + U
    p.u.x.array[:] = U.ravel(); p.u.x.scatter_forward(); p.refresh_fields()
    f1 = _residual(p).reshape(-1, 3)
    Ur = (R @ x.T).T - p.mesh.X
    p.u.x.array[:] = Ur.ravel(); p.u.x.scatter_forward(); p.refresh_fields()
    f2 = _residual(p).reshape(-1, 3)
    assert np.abs(f2 - (R @ f1.T).T).max() <= 1e-9 * max(1.0, np.abs(f1).max())
    assert np.abs(f1.sum(axis=0)).max() < 1e-10
    assert np.abs(np.cross(x, f1).sum(axis=0)).max() < 1e-10


def _snh_closed_form_eigenvalues_3d(F, mu, lam):
    """Twist, flip and scaling eigenvalues of simple SNH (reference §1.4)."""
    U, s, Vt = np.linalg.svd(F)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        s[2] = -s[2]
    J = np.prod(s)
    alpha = 1 + mu / lam
    out = []
    for k in range(3):
        out += [mu + lam * (J - alpha) * s[k], mu - lam * (J - alpha) * s[k]]
    A = np.empty((3, 3))
    for i in range(3):
        j, k = [m for m in range(3) if m != i]
        A[i, i] = mu + lam * (s[j] * s[k]) ** 2
    for i in range(3):
        for j in range(3):
            if i != j:
                k = 3 - i - j
                A[i, j] = s[k] * lam * (2 * J - alpha)
    out += list(np.linalg.eigvalsh(A))
    return np.sort(out)


def _snh_closed_form_eigenvalues_membrane(Ft, mu, lam):
    """3×2 membrane SNH: twist, flip, two out-of-plane and two scaling modes (§1.5)."""
    _, s, _ = np.linalg.svd(Ft)
    J = s[0] * s[1]
    alpha = 1 + mu / lam
    twist, flip = mu + lam * (J - alpha), mu - lam * (J - alpha)
    out_of_plane = [mu + lam * (J - alpha) * s[1] / s[0], mu + lam * (J - alpha) * s[0] / s[1]]
    A = np.array([[mu + lam * s[1] ** 2, lam * (2 * J - alpha)], [lam * (2 * J - alpha), mu + lam * s[0] ** 2]])
    return np.sort([twist, flip] + out_of_plane + list(np.linalg.eigvalsh(A)))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", range(4))
def test_projected_newton_eigenvalues_match_snh_closed_form(kind, seed):
    """The element Hessian's eigenvalues equal the analytic SNH eigensystem, inverted F included,
    and the projected Hessian's are exactly max(λ, 0) (clamp) or |λ| (abs)."""
    rng = np.random.default_rng(seed)
    E, nu = 1.0, 0.4
    dim = 3 if kind == "tet" else 2
    mu, lam = lame(E, nu, dim)
    p = make_problem("snh", kind, E, nu)
    p.compile()
    if kind == "tet":
        F = rng.uniform(-1.5, 1.5, (3, 3))
    else:
        F = np.zeros((3, 3))
        F[:, :2] = rng.uniform(-1.5, 1.5, (3, 2))
    set_homogeneous(p, F)
    cells = np.array([0], np.int32)
    (_, expr, sc), = p._elastic_hessians
    H = p.element_hessians(cells, expr, sc)[0]
    Ft = p.cellkin.F_tangent(p.current_cell_positions()[cells])[0]
    if kind == "tet":
        ref = _snh_closed_form_eigenvalues_3d(Ft, mu, lam + mu)
    else:
        # the membrane sign of J follows the rest normal, as Kinematics does
        ref = _snh_closed_form_eigenvalues_membrane(Ft, mu, lam + mu)
        if np.cross(Ft[:, 0], Ft[:, 1])[2] < 0:
            pytest.skip("membrane reference eigensystem is stated for unsigned J")
    w = np.sort(np.linalg.eigvalsh(0.5 * (H + H.T)))
    assert w == pytest.approx(ref, rel=1e-9, abs=1e-9)
    for mode, filtered in (("clamp", np.maximum(ref, 0)), ("abs", np.abs(ref))):
        p.set_hessian_projection(mode)
        Hc = p.element_hessians(cells, expr, sc, clamp=True)[0]
        assert np.sort(np.linalg.eigvalsh(Hc)) == pytest.approx(np.sort(filtered), rel=1e-9, abs=1e-9)
