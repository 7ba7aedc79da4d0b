"""The Newton solver's line search, directions, boundary increments and option checks.

Each line-search test uses one free dof whose energy is a Python term with a known 1-D answer, so
it fails when the rule it is about is removed: the Armijo test (a convex energy whose full
Newton step raises the energy), the non-descent handling (a double well started where the
curvature is negative), the rejection of non-finite energies (a log barrier crossed by the
linearised step of a boundary increment), and the filters (a step cap).
"""

import numpy as np
import pytest
import ufl
from dolfinx import fem

from studies.bench.bench import LENGTH, LOAD_STEPS, STRETCH, _fem_skin_box, _lateral_error
from fem_skin.fem import compat
from fem_skin.fem.mesh import MeshData, SimMesh, grid_box
from studies.bench.plain_dolfinx import solve_snh_stretch
from fem_skin.fem.problem import Material, Problem
from fem_skin.solver.newton import Solver
from fem_skin.solver.options import SolverError, SolverOptions
from fem_skin.solver.snes import start_on_boundary_values

TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)


class ScalarTerm:
    """E = f(s) + ½ k u_a², s = 1 + u_a − u_b (u_a, u_b: x components of blocks a and b)."""
    name = "scalar"

    def __init__(self, f, df, d2f, a, b=None, k=0.0):
        self.f, self.df, self.d2f, self.a, self.b, self.k = f, df, d2f, a, b, k

    def _s(self, u):
        return 1.0 + u[self.a, 0] - (u[self.b, 0] if self.b is not None else 0.0)

    def energy(self, u):
        with np.errstate(invalid="ignore", divide="ignore"):
            return float(self.f(self._s(u)) + 0.5 * self.k * u[self.a, 0] ** 2)

    def add_residual(self, problem, u, b):
        g = self.df(self._s(u))
        force = np.zeros((1, 1, 3))
        force[0, 0, 0] = g + self.k * u[self.a, 0]
        problem.add_stencil_forces(b, np.array([[self.a]]), force)
        if self.b is not None:
            force[0, 0, 0] = -g
            problem.add_stencil_forces(b, np.array([[self.b]]), force)

    def add_jacobian(self, problem, u, A):
        h = self.d2f(self._s(u))
        blocks = [self.a] if self.b is None else [self.a, self.b]
        K = np.zeros((1, 3 * len(blocks), 3 * len(blocks)))
        K[0, 0, 0] = h + self.k
        if self.b is not None:
            K[0, 3, 3], K[0, 0, 3], K[0, 3, 0] = h, -h, -h
        problem.add_element_matrices(A, np.array([blocks]), K)


def one_dof_problem(term_factory, start=0.0, boundary_value=None):
    """A single tet with only vertex `a`'s x free; vertex `b` (x) optionally moved to a
    boundary value the solve must apply."""
    m = SimMesh(MeshData(TET, np.array([[0, 1, 2, 3]]), np.array([1], np.int32)))
    p = Problem(m)
    p.add_energy("none", fem.Constant(m.msh, 0.0) * ufl.inner(p.u, p.u) * p.dx)
    a = int(np.flatnonzero(m.X[:, 0] > 0.5)[0])
    b = int(np.flatnonzero(m.X[:, 2] > 0.5)[0])
    others = np.array([i for i in range(4) if i not in (a, b)], np.int32)
    p.add_dirichlet(others, np.zeros(3))
    for c in (1, 2):
        p.add_dirichlet_component(c, np.array([a, b]), 0.0)
    p.add_dirichlet_component(0, np.array([b]), 0.0 if boundary_value is None else boundary_value)
    term = term_factory(a, b)
    p.add_python_term(term)
    p.compile()
    p.u.x.array.reshape(-1, 3)[a, 0] = start
    p.u.x.scatter_forward()
    return p, a, b


def energies_during(solver):
    """Record the energy at every accepted state (via the problem's residual assembly)."""
    p, seen = solver.problem, []
    orig = p.assemble_residual

    def spy(x, b, lifting=True):
        seen.append(p.energy())
        orig(x, b, lifting)
    p.assemble_residual = spy
    return seen


def test_armijo_rejects_a_full_step_that_raises_the_energy():
    """E = sqrt(1 + u²) from u = 2: the Newton step u → −u³ is finite but raises E (and diverges);
    only a sufficient-decrease line search reaches the minimum u = 0 with E falling throughout."""
    p, a, _ = one_dof_problem(lambda a, b: ScalarTerm(
        lambda s: np.sqrt(1 + (s - 1) ** 2), lambda s: (s - 1) / np.sqrt(1 + (s - 1) ** 2),
        lambda s: (1 + (s - 1) ** 2) ** -1.5, a), start=2.0)
    solver = Solver(p, SolverOptions(rtol=1e-12, atol=1e-14, max_iterations=60))
    seen = energies_during(solver)
    solver.solve("sqrt")
    assert abs(p.u_blocks[a, 0]) < 1e-8
    assert all(e1 <= e0 + 1e-15 for e0, e1 in zip(seen, seen[1:]))


def test_a_non_descent_newton_direction_is_not_followed_uphill():
    """E = (u² − 1)² from u = 0.3, where E'' < 0: the Newton step points to the maximum at 0.
    The solver must instead descend to the minimum u = 1 (E' < 0 at 0.3)."""
    p, a, _ = one_dof_problem(lambda a, b: ScalarTerm(
        lambda s: ((s - 1) ** 2 - 1) ** 2, lambda s: 4 * (s - 1) * ((s - 1) ** 2 - 1),
        lambda s: 12 * (s - 1) ** 2 - 4, a), start=0.3)
    solver = Solver(p, SolverOptions(rtol=1e-12, atol=1e-14, projected_newton=False))
    seen = energies_during(solver)
    solver.solve("double well")
    assert p.u_blocks[a, 0] == pytest.approx(1.0, abs=1e-9)
    assert all(e1 <= e0 + 1e-15 for e0, e1 in zip(seen, seen[1:]))


def test_the_boundary_increment_step_never_accepts_a_non_finite_energy():
    """E = s − log s (s = 1 + u_a) from s = 3 while another dof is moved to a boundary value: the
    state is infeasible during the first step, so only the finiteness test guards it. The full
    Newton step lands on s = −3 (log undefined) and half of it on s = 0 (E = ∞); a quarter is
    finite, and the solve reaches the minimum s = 1 with everything finite."""
    p, a, b = one_dof_problem(lambda a, b: ScalarTerm(
        lambda s: s - np.log(s), lambda s: 1 - 1 / s, lambda s: 1 / s ** 2, a),
        start=2.0, boundary_value=0.1)
    st = Solver(p, SolverOptions(rtol=1e-12, atol=1e-14)).solve("barrier")
    assert np.all(np.isfinite(p.u.x.array))
    assert p.u_blocks[b, 0] == 0.1
    assert p.u_blocks[a, 0] == pytest.approx(0.0, abs=1e-10)
    assert st.line_search_cuts >= 2


def test_line_search_filters_cap_every_step():
    """E = ½ (u − 1)² from 0: one Newton step, unless a filter admits half of each step; then
    u_k = 1 − 2⁻ᵏ exactly, and the filter saw every full step du = 1 − u."""
    p, a, _ = one_dof_problem(lambda a, b: ScalarTerm(
        lambda s: 0.5 * (s - 2) ** 2, lambda s: s - 2, lambda s: 1.0 + 0 * s, a), start=0.0)
    calls = []

    def half(u, du):
        calls.append((u.reshape(-1, 3)[a, 0], du.reshape(-1, 3)[a, 0]))
        return 0.5
    solver = Solver(p, SolverOptions(rtol=1e-6, atol=1e-14))
    solver.add_line_search_filter(half)
    st = solver.solve("capped")
    assert st.iterations == 20                     # 2⁻²⁰ < 1e-6
    for k, (u, du) in enumerate(calls):
        assert u == pytest.approx(1 - 0.5 ** k, abs=1e-14)
        assert du == pytest.approx(1 - u, abs=1e-12)


def test_an_indefinite_exact_tangent_switches_that_iteration_to_the_projected_one():
    """An inverted SNH box with the exact tangent: where the exact step is no descent direction
    the iteration uses the projected tangent (counted), and the box recovers its rest shape."""
    m = SimMesh(grid_box((3, 3, 3)))
    p = Problem(m)
    p.add_elasticity([Material("snh", 1.0, 0.3)])
    p.add_dirichlet(np.flatnonzero(m.X[:, 2] < 1e-9).astype(np.int32), np.zeros(3))
    p.compile(projected_newton=False)
    p.u.x.array.reshape(-1, 3)[:, 2] = -2 * m.X[:, 2]         # z → −z: every tet inverted
    p.u.x.scatter_forward()
    st = Solver(p, SolverOptions(projected_newton=False, rtol=1e-10, atol=1e-12,
                                 linear_solver="mumps")).solve("inverted")
    assert st.projected_iterations >= 1
    assert np.abs(p.u_blocks).max() < 1e-7


def _exact_stretch(mesh):
    """The homogeneous closed-form displacement of the stretched box (P1 holds it exactly)."""
    from forms.lame import lame
    mu, lam = lame(1.0, 0.45, 3)
    lam = lam + mu
    t = np.sqrt((lam * STRETCH + mu * (STRETCH - 1)) / (lam * STRETCH ** 2))
    return mesh.X * np.array([STRETCH - 1.0, t - 1.0, t - 1.0])


def _stretch_box(mesh, **options):
    p, end = _fem_skin_box(mesh)
    solver = Solver(p, SolverOptions(**options))
    stats = []
    for k in range(1, LOAD_STEPS + 1):
        end.value = LENGTH * (STRETCH - 1) * k / LOAD_STEPS
        stats.append(solver.solve(k))
    return p, stats


def test_boundary_increment_through_the_linearised_step_matches_plain_newton():
    """The SNH box stretched in 3 load steps: fem_skin's defaults (boundary values applied by
    its Newton steps, nothing moved beforehand) reach the closed-form lateral stretch in no more
    Newton iterations than dolfinx's NewtonSolver on the same mesh."""
    mesh = SimMesh(grid_box((6, 3, 3), (LENGTH, 1.0, 1.0)))
    plain = solve_snh_stretch(mesh, 1.0, 0.45, LENGTH, STRETCH, LOAD_STEPS)
    p, stats = _stretch_box(mesh)
    assert sum(st.iterations for st in stats) <= sum(plain["iterations"])
    assert _lateral_error(mesh, p.u_blocks) < 1e-8
    assert _lateral_error(mesh, plain["u"]) < 1e-8


def test_the_update_criterion_stops_within_its_tolerance_of_the_closed_form():
    """The "update" criterion (residual within update_rtol of the load and the predicted next
    Newton update within update_rtol of ‖u‖) leaves the box that close to the exact homogeneous
    stretch, and stops the last load step at its third iterate (residual 1.2e-8 of the load,
    2.2e-9 off), one solve before the residual criterion could. rtol 1e-14 and atol 0 keep the
    residual criterion out of the way."""
    mesh = SimMesh(grid_box((6, 3, 3), (LENGTH, 1.0, 1.0)))
    update_rtol = 2e-8
    p, stats = _stretch_box(mesh, rtol=1e-14, atol=0.0, update_rtol=update_rtol,
                            linear_solver="mumps")
    err = np.linalg.norm(p.u_blocks - _exact_stretch(mesh))
    assert err <= 1.2 * update_rtol * np.linalg.norm(p.u_blocks)
    assert stats[-1].stop == "update" and stats[-1].iterations == 3


@pytest.mark.parametrize("travel", [0.0, 1e3, 1e5])
def test_a_length_requirement_keeps_the_update_criterion_where_the_body_travels(travel):
    """The update criterion's bound, update_rtol·‖u‖, grows with the distance the body has
    travelled: the stretched box carried ``travel`` along x stops its load steps 3e-5 off the
    closed form at 1e3, against 1.5e-9 at rest. With ``require_update_below(1e-7)`` (what the
    skin asks for, in its edge lengths) the box stops at the same iterate wherever it is."""
    mesh = SimMesh(grid_box((6, 3, 3), (LENGTH, 1.0, 1.0)))
    errors = {}
    for required in (None, 1e-7):
        p = Problem(mesh)
        p.add_elasticity([Material("snh", 1.0, 0.45)])
        X, tol = mesh.X, 1e-9
        left, right = fem.Constant(mesh.msh, 0.0), fem.Constant(mesh.msh, 0.0)
        p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] < tol), left)
        p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] > LENGTH - tol), right)
        p.add_dirichlet_component(1, np.flatnonzero(X[:, 1] < tol), 0.0)
        p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] < tol), 0.0)
        p.compile(projected_newton="adaptive")
        solver = Solver(p, SolverOptions(rtol=1e-14, atol=0.0, update_rtol=1e-6, linear_solver="mumps"))
        if required is not None:
            solver.require_update_below(required)
        for k in range(1, LOAD_STEPS + 1):
            left.value = travel * k / LOAD_STEPS
            right.value = left.value + LENGTH * (STRETCH - 1) * k / LOAD_STEPS
            assert solver.solve(k).stop == "update"
        errors[required] = np.abs(p.u_blocks - _exact_stretch(mesh) - [travel, 0.0, 0.0]).max()
    assert errors[1e-7] <= 1e-8
    if travel >= 1e3:
        assert errors[None] > 1e-6                  # what the bound relative to ‖u‖ lets through
    with pytest.raises(ValueError, match="not a positive length"):
        solver.require_update_below(0.0)


def test_a_length_requirement_holds_the_residual_rule_back_until_the_state_is_that_close():
    """E = (u − 1)⁴/4: the residual rule at rtol 1e-6 stops 1e-2 off (below). With
    ``require_update_below(1e-4)`` the same rule waits until the predicted next update is that
    small, and the state is then within a few of it of u = 1. A length below what the iterations
    reach stops after ACCURACY_WAIT more iterations, converged, not DIVERGED_MAX_IT."""
    from fem_skin.solver.newton import ACCURACY_WAIT
    quartic = (lambda s: (s - 2) ** 4 / 4, lambda s: (s - 2) ** 3, lambda s: 3 * (s - 2) ** 2)
    runs = {}
    for length in (None, 1e-4, 1e-300):
        p, a, _ = one_dof_problem(lambda a, b: ScalarTerm(*quartic, a))
        solver = Solver(p, SolverOptions(atol=0.0, rtol=1e-6, update_rtol=1e-6, max_iterations=80))
        if length is not None:
            solver.require_update_below(length)
        st = solver.solve("quartic")
        runs[length] = (st, abs(p.u_blocks[a, 0] - 1.0))
    assert runs[None][1] > 1e-3 and runs[None][0].stop == "residual"
    st, err = runs[1e-4]
    assert st.stop == "residual" and err <= 5e-4
    st, err = runs[1e-300]
    assert st.converged and st.iterations == runs[None][0].iterations + ACCURACY_WAIT


def test_at_a_degenerate_minimum_the_update_criterion_holds_where_the_residual_does_not():
    """E = (u − 1)⁴/4 from u = 0: Newton converges only linearly (error ×2/3 per step) and the
    residual (u − 1)³ falls far faster than the error, so ‖R‖ ≤ 1e-6 of the load stops 1e-2 off.
    The update criterion's predicted next update stays in step with the error (to the factor 7
    of linear convergence): at update_rtol 1e-6 the state is within 1e-5 of u = 1."""
    quartic = (lambda s: (s - 2) ** 4 / 4, lambda s: (s - 2) ** 3, lambda s: 3 * (s - 2) ** 2)
    for options, bound, stop in (({"rtol": 1e-6}, 2e-2, "residual"),
                                 ({"rtol": 1e-30, "update_rtol": 1e-6}, 1e-5, "update")):
        p, a, _ = one_dof_problem(lambda a, b: ScalarTerm(*quartic, a))
        st = Solver(p, SolverOptions(atol=0.0, max_iterations=80, **options)).solve("quartic")
        err = abs(p.u_blocks[a, 0] - 1.0)
        assert st.stop == stop and err <= bound
        if stop == "residual":
            assert err > 1e-3            # what the residual alone lets through


def test_convergence_is_relative_to_the_force_scale():
    """E = 1e-300 stretches exactly like E = 1 (displacements do not depend on E): the
    absolute tolerance must not accept the unloaded start."""
    mesh = SimMesh(grid_box((4, 2, 2), (LENGTH, 1.0, 1.0)))
    results = []
    for E in (1.0, 1e-300):
        p = Problem(mesh)
        p.add_elasticity([Material("snh", E, 0.45)])
        X = mesh.X
        p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] < 1e-9), 0.0)
        p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] > LENGTH - 1e-9), 0.5)
        p.add_dirichlet_component(1, np.flatnonzero(X[:, 1] < 1e-9), 0.0)
        p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] < 1e-9), 0.0)
        p.compile()
        try:
            st = Solver(p, SolverOptions()).solve(E)
        except SolverError:
            results.append(None)             # a clear failure is acceptable, a wrong answer is not
            continue
        assert st.iterations >= 2
        results.append(p.u_blocks.copy())
    assert results[0] is not None
    if results[1] is not None:
        assert np.abs(results[1] - results[0]).max() < 1e-6


@pytest.mark.parametrize("options, match", [
    ({"petsc_options": {"ksp_type": "nosuchksp"}}, "nosuchksp"),
    ({"petsc_options": {"pc_type": "nosuchpc"}}, "nosuchpc"),
    ({"petsc_options": {"mg": {"levels": 2}}}, "petsc_options.mg.*flat"),
    ({"linear_solver": "umfpack-ish"}, "linear_solver"),
])
def test_bad_solver_options_are_refused_before_work(options, match):
    m = SimMesh(MeshData(TET, np.array([[0, 1, 2, 3]]), np.array([1], np.int32)))
    p = Problem(m)
    p.add_elasticity([Material("snh", 1.0, 0.3)])
    p.compile()
    with pytest.raises(ValueError, match=match):
        Solver(p, SolverOptions(**options))


def test_near_incompressible_failure_names_the_cause_and_the_remedy(scene_file, capsys):
    """SNH at ν = 0.49999999 on P1 tets: Newton cannot converge (locking, a tangent conditioned
    like 1/(1 − 2ν)); the run stops with exit 2 and says why and what to do, keeping the record."""
    import json
    from fem_skin.cli import main
    path = scene_file({"mesh": {"generator": "grid_box", "params": {"n": [3, 2, 2]}},
                       "materials": [{"model": "snh", "youngs_modulus": 1.0, "poisson_ratio": 0.49999999}],
                       "effects": {"attachments": [{"where": "x[0] < 1e-9"},
                                                   {"where": "x[0] > 1 - 1e-9", "components": [0],
                                                    "displacement": ["0.2 * t"]}]}})
    out = path.parent / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "nearly incompressible" in err and "0.499" in err and "Traceback" not in err
    assert json.loads((out / "stats.json").read_text())["failure"]["frame"] == 0


# GAMG with over-relaxed Richardson smoothing: a preconditioner that is indefinite although the
# (projected) tangent is PSD, as GAMG became at 69,984 tets in a compression (issue 17).
INDEFINITE_GAMG = {"mg_levels_ksp_type": "richardson", "mg_levels_ksp_richardson_scale": 3.0,
                   "mg_levels_pc_type": "jacobi"}


@pytest.mark.parametrize("squeeze", [0.05, 0.1, 0.15])
def test_auto_switches_to_the_factorisation_when_cg_breaks_down_on_a_projected_tangent(squeeze):
    """Always-projected Newton on a compressed box: CG + GAMG ends in DIVERGED_INDEFINITE_PC on
    the first (PSD) tangent; "auto" switches to MUMPS LDLᵀ as documented and converges to what
    an LDLᵀ solve from the start gives (before: DIVERGED_LINEAR_SOLVE)."""
    results = []
    for linear, extra in (("auto", INDEFINITE_GAMG), ("mumps-cholesky", {})):
        mesh = SimMesh(grid_box((4, 4, 4)))
        p = Problem(mesh)
        p.add_elasticity([Material("snh", youngs_modulus=1.0, poisson_ratio=0.3)])
        X = mesh.X
        p.add_dirichlet(np.flatnonzero(X[:, 2] < 1e-9), np.zeros(3))
        p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] > 1 - 1e-9), -squeeze)
        p.compile(projected_newton=True)
        start_on_boundary_values(p)   # a feasible start, as SNES takes
        solver = Solver(p, SolverOptions(linear_solver=linear, projected_newton=True,
                                         petsc_options=extra))
        st = solver.solve(step=0)
        assert st.reason.startswith("CONVERGED"), st.reason
        results.append((st, p.u.x.array.copy()))
    (st, u), (_, u_ref) = results
    assert st.linear_solver == "mumps-cholesky"
    assert "DIVERGED_INDEFINITE_PC on a projected tangent" in results[0][0].linear_solver_reason
    assert np.abs(u - u_ref).max() <= 1e-8 * np.abs(u_ref).max()


def test_the_residual_skips_the_lifting_only_where_it_is_exactly_zero(monkeypatch):
    """Lever "assemble only what changed": on g the lifting adds exact zeros, so the solver
    skips it there; the residual histories and the solution are bit for bit those of lifting
    at every assembly, and off g the lifting is still applied (the boundary increment)."""
    mesh = SimMesh(grid_box((6, 3, 3), (LENGTH, 1.0, 1.0)))
    p, stats = _stretch_box(mesh)
    calls = []
    original = Problem.assemble_residual

    def always_lift(self, x, b, lifting=True):
        calls.append(lifting)
        return original(self, x, b, True)

    monkeypatch.setattr(Problem, "assemble_residual", always_lift)
    p_ref, stats_ref = _stretch_box(mesh)
    assert [s.residuals for s in stats] == [s.residuals for s in stats_ref]
    assert np.array_equal(p.u.x.array, p_ref.u.x.array)
    assert True in calls and False in calls           # lifted off g, skipped on g
    # off g the lifting matters: without it the residual is another vector
    p2, end2 = _fem_skin_box(mesh)
    end2.value = 0.1
    x = compat.petsc_vec(p2.u)
    with_lifting, without = p2.b.duplicate(), p2.b.duplicate()
    original(p2, x, with_lifting, True)
    original(p2, x, without, False)
    with_lifting.axpy(-1.0, without)
    assert with_lifting.norm() > 1e-3 * without.norm()
