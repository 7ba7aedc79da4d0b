"""Single-tet inversion recovery (constitutive-models.md §5.4 item 5): vertices 0–2 fixed, vertex 3
reflected through the opposite face, so F = diag(1, 1, z) with z < 0."""
import numpy as np
import pytest

from fem_skin.fem.mesh import MeshData, SimMesh
from fem_skin.fem.problem import Material, Problem
from fem_skin.solver.newton import Solver
from fem_skin.solver.options import SolverError, SolverOptions

TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)


def _single_tet(model, z0, projected_newton=True):
    m = SimMesh(MeshData(TET, np.array([[0, 1, 2, 3]]), np.array([1], np.int32)))
    p = Problem(m)
    extra = dict(stiff_youngs_modulus=5.0, stretch_threshold=1.2) if model == "biphasic" else {}
    p.add_elasticity([Material(model, 1.0, 0.3, extra=extra)])
    fixed = np.flatnonzero(m.X[:, 2] < 0.5).astype(np.int32)
    p.add_dirichlet(fixed, np.zeros(3))
    p.compile(projected_newton=projected_newton)
    top = int(np.flatnonzero(m.X[:, 2] > 0.5)[0])
    p.u.x.array.reshape(-1, 3)[top, 2] = z0 - 1.0      # z = z0 < 0: inverted
    p.u.x.scatter_forward()
    return p, top


@pytest.mark.parametrize("model", ["snh", "snh_log", "corotated", "arap", "biphasic"])
@pytest.mark.parametrize("projected_newton", [True, False])
def test_invertible_models_recover_from_inversion(model, projected_newton):
    p, top = _single_tet(model, -0.5, projected_newton)
    Solver(p, SolverOptions(rtol=1e-10, atol=1e-12, max_iterations=100,
                            projected_newton=projected_newton)).solve("inverted tet")
    assert np.allclose(p.u_blocks[top], 0.0, atol=1e-7)   # back at rest, z = 1


def test_stvk_stays_inverted_at_its_mirror_minimum():
    """StVK depends on FᵀF only: z = −1 is a second stress-free equilibrium."""
    p, top = _single_tet("stvk", -0.5)
    Solver(p, SolverOptions(rtol=1e-10, atol=1e-12)).solve("inverted tet")
    z = 1.0 + p.u_blocks[top, 2]
    assert z == pytest.approx(-1.0, abs=1e-7)
    assert np.allclose(p.u_blocks[top, :2], 0.0, atol=1e-7)


def test_classical_neohookean_refuses_an_inverted_start_with_a_clear_error():
    p, top = _single_tet("neohookean", -0.5)
    before = p.u.x.array.copy()
    with pytest.raises(SolverError, match=r"not finite.*cells 0.*J <= 0"):
        Solver(p).solve("inverted tet")
    assert np.array_equal(p.u.x.array, before)          # state untouched, no NaN written
    assert np.all(np.isfinite(p.u.x.array))


def test_classical_neohookean_never_steps_into_inversion():
    """From a valid state, a load that would invert under a full Newton step is handled by
    rejecting non-finite energies: the result is finite with J > 0."""
    p, top = _single_tet("neohookean", 1.0)
    p.u.x.array.reshape(-1, 3)[top, 2] = -0.95         # z = 0.05: nearly flat, Newton overshoots
    p.u.x.scatter_forward()
    Solver(p, SolverOptions(max_iterations=100)).solve("compressed tet")
    assert 1.0 + p.u_blocks[top, 2] == pytest.approx(1.0, abs=1e-7)


def _inverted_batch(model, n=1000, seed=7):
    """n disjoint unit tets, each with its base face fixed and its apex started at a random point
    on the wrong side of the base plane (J < 0): x, y in [−0.5, 1.5], z in [−1.5, −0.05]."""
    rng = np.random.default_rng(seed)
    offsets = np.stack([3.0 * (np.arange(n) % 10), 3.0 * (np.arange(n) // 10 % 10),
                        3.0 * (np.arange(n) // 100)], axis=1)
    pts = (TET[None] + offsets[:, None]).reshape(-1, 3)
    cells = np.arange(4 * n).reshape(n, 4)
    m = SimMesh(MeshData(pts, cells, np.ones(n, np.int32)))
    p = Problem(m)
    extra = dict(stiff_youngs_modulus=5.0, stretch_threshold=1.2) if model == "biphasic" else {}
    p.add_elasticity([Material(model, 1.0, 0.3, extra=extra)])
    local = m.X - offsets[m.dof_input // 4]
    p.add_dirichlet(np.flatnonzero(local[:, 2] < 0.5).astype(np.int32), np.zeros(3))
    p.compile(projected_newton="adaptive")
    apex = np.flatnonzero(local[:, 2] > 0.5)
    start = np.column_stack([rng.uniform(-0.5, 1.5, n), rng.uniform(-0.5, 1.5, n),
                             rng.uniform(-1.5, -0.05, n)])[m.dof_input[apex] // 4]
    p.u.x.array.reshape(-1, 3)[apex] = start - local[apex]
    p.u.x.scatter_forward()
    return p, apex, local


@pytest.mark.parametrize("model", ["snh", "snh_log", "corotated", "arap", "biphasic"])
def test_a_thousand_random_inverted_tets_all_recover(model):
    p, apex, local = _inverted_batch(model)
    st = Solver(p, SolverOptions(rtol=1e-10, atol=1e-12, max_iterations=200)).solve("1000 inverted tets")
    assert st.converged
    end = local[apex] + p.u_blocks[apex]
    assert np.abs(end - [0.0, 0.0, 1.0]).max() < 1e-6      # every apex back at rest: recovered


def test_a_thousand_random_inverted_stvk_tets_stay_inverted():
    """StVK depends on FᵀF only: the reflection through the base maps its energy onto itself, so
    an apex settles at the mirror rest point (0, 0, −1), still inverted, unless a Newton step
    carries it across the base plane (z = 0 is no barrier for StVK), or it stops on the plane
    itself, where the reflection symmetry makes the normal force vanish (a collapsed equilibrium):
    every apex ends in one of those three states, and most stay inverted (992 of 1000 measured)."""
    p, apex, local = _inverted_batch("stvk")
    Solver(p, SolverOptions(rtol=1e-10, atol=1e-12, max_iterations=200)).solve("1000 inverted tets")
    end = local[apex] + p.u_blocks[apex]
    inverted = np.abs(end - [0.0, 0.0, -1.0]).max(axis=1) < 1e-6
    righted = np.abs(end - [0.0, 0.0, 1.0]).max(axis=1) < 1e-6
    collapsed = np.abs(end[:, 2]) < 1e-9
    assert np.all(inverted | righted | collapsed)
    assert inverted.sum() > 900, inverted.sum()


def test_a_thousand_random_inverted_neohookean_tets_are_refused_naming_cells():
    p, apex, _ = _inverted_batch("neohookean")
    with pytest.raises(SolverError, match=r"not finite.*1000 in all"):
        Solver(p).solve("1000 inverted tets")
