"""Homogeneous patch tests of every constitutive model on tets and on triangles in 3D, assembled by
dolfinx and compared with closed forms (constitutive-models.md §5)."""
import numpy as np
import pytest

from tests.support.elastic import (KINDS, MODELS, homogeneous_energy, lame, make_problem, psi_sigma,
                           solve_uniaxial, uniaxial_closed_form)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", MODELS)
def test_uniaxial_stretch_lateral_stretch_and_P11_match_closed_form(model, kind):
    s = 1.3          # above the biphasic threshold 1.2: the stiff phase is active along x
    t, J, P11 = solve_uniaxial(model, kind, s)
    t_ref, P_ref = uniaxial_closed_form(model, 3 if kind == "tet" else 2, s, 1.0, 0.3)
    assert t == pytest.approx(t_ref, rel=1e-8, abs=1e-9)
    assert P11 == pytest.approx(P_ref, rel=1e-6)
    assert J == pytest.approx(s * t_ref ** (2 if kind == "tet" else 1), rel=1e-8)


@pytest.mark.parametrize("s,t_formula", [
    (1.5, lambda s, mu, lam: np.sqrt((lam * s + mu * (s - 1)) / (lam * s ** 2))),
])
def test_snh_lateral_stretch_matches_reference_formula(s, t_formula):
    """t² = (λ's + μ(s−1))/(λ's²) with λ' = λ + μ (reference §5.1)."""
    mu, lam = lame(1.0, 0.3, 3)
    t, J, P11 = solve_uniaxial("snh", "tet", s)
    t_ref = t_formula(s, mu, lam + mu)
    assert t == pytest.approx(t_ref, rel=1e-9)
    assert P11 == pytest.approx(mu * (s - J / s ** 2), rel=1e-7)


@pytest.mark.parametrize("kind", KINDS)
def test_corotated_lateral_stretch_is_one_minus_nu_strain_and_P11_is_E_strain(kind):
    s, nu = 1.4, 0.3
    t, J, P11 = solve_uniaxial("corotated", kind, s, nu=nu)
    assert t == pytest.approx(1 - nu * (s - 1), rel=1e-10)
    assert P11 == pytest.approx(1.0 * (s - 1), rel=1e-8)


def test_arap_has_no_lateral_contraction_and_stvk_matches_its_formula():
    s, nu = 1.4, 0.3
    t, _, P11 = solve_uniaxial("arap", "tet", s, nu=nu)
    mu, _ = lame(1.0, nu, 3)
    assert t == pytest.approx(1.0, abs=1e-10)
    assert P11 == pytest.approx(2 * mu * (s - 1), rel=1e-8)
    t, _, P11 = solve_uniaxial("stvk", "tet", s, nu=nu)
    assert t == pytest.approx(np.sqrt(1 - nu * (s ** 2 - 1)), rel=1e-9)
    assert P11 == pytest.approx(0.5 * s * (s ** 2 - 1), rel=1e-7)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", [m for m in MODELS if m != "arap"])
def test_small_strain_recovers_youngs_modulus_and_poisson_ratio(model, kind):
    """Each model's own parameter map must reproduce linear elasticity at small strain."""
    E, nu, eps = 2.0, 0.3, 1e-4
    t, _, P11 = solve_uniaxial(model, kind, 1 + eps, E=E, nu=nu)
    assert (1 - t) / eps == pytest.approx(nu, rel=2e-3)
    assert P11 / eps == pytest.approx(E, rel=2e-3)


# J at uniaxial stretch s (reference §5.2, μ = 1; SNH uses λ' = λ + μ).
VOLUME_TABLE = [
    (0.30, 1.5, {"snh": 1.1333, "neohookean": 1.1621, "corotated": 1.0837, "stvk": 0.9375}),
    (0.45, 1.5, {"snh": 1.0333, "neohookean": 1.0350, "corotated": 0.9009, "stvk": 0.6562}),
    (0.49, 1.5, {"snh": 1.0067, "neohookean": 1.0067, "corotated": 0.8550, "stvk": 0.5812}),
    (0.49, 0.7, {"snh": 0.9914, "neohookean": 0.9915, "corotated": 0.9209, "stvk": 0.8749}),
    (0.499, 2.0, {"snh": 1.0010, "neohookean": 1.0010, "corotated": 0.5020}),
]


@pytest.mark.parametrize("nu,s,expected", VOLUME_TABLE)
def test_volume_preservation_table(nu, s, expected):
    E = 2 * (1 + nu)           # μ = 1
    measured = {}
    for model, J_ref in expected.items():
        _, measured[model], _ = solve_uniaxial(model, "tet", s, E=E, nu=nu)
        assert measured[model] == pytest.approx(J_ref, abs=6e-5), model
    # SNH and NH converge to |J − 1| → 0 as ν → ½; co-rotated does not (measured, not the table).
    if nu >= 0.49:
        assert abs(measured["snh"] - 1) < 0.01 and abs(measured["neohookean"] - 1) < 0.01
        assert abs(measured["corotated"] - 1) > 0.07


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", ["snh", "neohookean", "snh_log"])
def test_simple_shear_stress_is_mu_gamma_independent_of_lambda(model, kind):
    """F = I + γ e₀e₁ᵀ (J = 1): Ψ − Ψ(I) = μγ²/2 and P₀₁ = μγ for SNH and NH (§5.3)."""
    gamma, E, nu = 0.3, 1.0, 0.4
    mu, _ = lame(E, nu, 3 if kind == "tet" else 2)
    p = make_problem(model, kind, E, nu)
    area = 1.0
    psi0 = homogeneous_energy(p, np.eye(3)) / area
    F = np.eye(3)
    F[0, 1] = gamma
    dpsi = homogeneous_energy(p, F) / area - psi0
    h = 1e-6
    Fp, Fm = F.copy(), F.copy()
    Fp[0, 1] += h
    Fm[0, 1] -= h
    P01 = (homogeneous_energy(p, Fp) - homogeneous_energy(p, Fm)) / (2 * h) / area
    if model == "snh_log":
        # The log term adds −μ'/2 log(I_C+1) whose shear response differs; check it against
        # the numpy statement instead.
        d = 3 if kind == "tet" else 2
        C = F[:d, :d].T @ F[:d, :d]
        sig = np.sqrt(np.linalg.eigvalsh(C))
        ref = psi_sigma(model, sig, E, nu) - psi_sigma(model, np.ones(d), E, nu)
        assert dpsi == pytest.approx(ref, rel=1e-9)
        return
    assert dpsi == pytest.approx(mu * gamma ** 2 / 2, rel=1e-9)
    assert P01 == pytest.approx(mu * gamma, rel=1e-7)


@pytest.mark.parametrize("model", ["snh", "neohookean", "corotated", "stvk", "snh_log"])
def test_hydrostatic_curvature_is_nine_times_bulk_modulus(model):
    """d²Ψ/ds² at s = 1 for F = sI equals 9K, K = λ + 2μ/3 (§5.4)."""
    E, nu = 1.0, 0.3
    mu, lam = lame(E, nu, 3)
    p = make_problem(model, "tet", E, nu)
    h = 1e-4
    e = [homogeneous_energy(p, (1 + k * h) * np.eye(3)) for k in (-1, 0, 1)]
    curv = (e[0] - 2 * e[1] + e[2]) / h ** 2
    assert curv == pytest.approx(9 * (lam + 2 * mu / 3), rel=1e-6)


@pytest.mark.parametrize("method,linear_solver,projected", [
    ("newtonls", "mumps", False), ("newtonls", "mumps", True), ("newtonls", "mumps", "adaptive"),
    ("newtonls", "cg-gamg", True), ("newtonls", "cg-hypre", True), ("newtontr", "mumps", "adaptive"),
])
def test_every_solver_variant_reaches_the_closed_form(method, linear_solver, projected):
    """Trust region, line search, direct and AMG-preconditioned CG, exact/projected/adaptive
    tangents all converge to the same SNH uniaxial state."""
    from fem_skin.solver.newton import Solver
    from fem_skin.solver.options import SolverOptions
    from fem_skin.solver.snes import start_on_boundary_values
    from tests.support.elastic import make_problem, roller_bcs
    s = 1.35
    p = make_problem("snh", "tet", n=(3, 2, 2))
    roller_bcs(p, "tet", s - 1)
    p.compile(projected_newton=projected)
    start_on_boundary_values(p)   # a feasible start, as SNES takes
    Solver(p, SolverOptions(method=method, linear_solver=linear_solver, projected_newton=projected,
                            rtol=1e-11, atol=1e-12, max_iterations=80)).solve(0)
    X, U = p.mesh.X, p.u_blocks
    t = 1 + U[X[:, 1] > 1 - 1e-9, 1].mean()
    t_ref, _ = uniaxial_closed_form("snh", 3, s, 1.0, 0.3)
    assert t == pytest.approx(t_ref, rel=1e-8)
