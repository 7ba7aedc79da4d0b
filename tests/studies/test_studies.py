"""Small versions of the models and accuracy studies' cases, asserted against exact answers and
closed forms (the full studies are `fem-skin study models|accuracy`)."""
import json

import numpy as np
import pytest

from fem_skin.fem.mesh import SimMesh, grid_box
from oracles import closed_forms as cf
from studies.accuracy import cook, study as accuracy
from studies.accuracy.report import pareto
from studies.common import richardson
from studies.models import study as M

E, NU = M.E, M.NU


# -- closed forms ----------------------------------------------------------------------------------

def test_closed_forms_rest_energies_and_explicit_uniaxial_laws():
    mu, lam = cf.lame(E, NU, 3)
    assert cf.rest_energy("snh", 3, E, NU) == pytest.approx(mu ** 2 / (2 * (lam + mu)), rel=1e-12)
    assert cf.rest_energy("snh_log", 3, E, NU) < 0
    for model in ("neohookean", "corotated", "arap", "stvk"):
        assert cf.rest_energy(model, 3, E, NU) == 0.0
    s = 1.4
    t, P = cf.uniaxial_closed_form("corotated", 3, s, E, NU)
    assert (t, P) == pytest.approx((1 - NU * (s - 1), E * (s - 1)), rel=1e-7)
    t, P = cf.uniaxial_closed_form("stvk", 3, s, E, NU)
    assert (t, P) == pytest.approx((np.sqrt(1 - NU * (s * s - 1)), E / 2 * s * (s * s - 1)), rel=1e-7)
    # StVK has no traction-free lateral state once ν(s² − 1) ≥ 1.
    assert np.isnan(cf.uniaxial_closed_form("stvk", 3, 2.2, E, NU)[0])


def test_closed_form_shear_laws():
    mu, lam = cf.lame(E, NU, 3)
    for g in (0.3, 1.0):
        psi, P12 = cf.shear_closed_form("snh", 3, g, E, NU)
        assert (psi, P12) == pytest.approx((mu * g * g / 2, mu * g), rel=1e-7)
        _, P12 = cf.shear_closed_form("stvk", 3, g, E, NU)
        assert P12 == pytest.approx(mu * g + (mu + lam / 2) * g ** 3, rel=1e-7)


def test_biphasic_equals_its_base_below_the_threshold_and_is_stiffer_above():
    below, above = [1.1, 0.9, 1.0], [1.5, 0.9, 1.0]
    assert cf.psi_sigma("biphasic", below, E, NU) == cf.psi_sigma("snh", below, E, NU)
    x = 1.5 - cf.BIPHASIC["stretch_threshold"]
    dk, w = cf.BIPHASIC["stiff_youngs_modulus"] - E, 0.05
    extra = cf.psi_sigma("biphasic", above, E, NU) - cf.psi_sigma("snh", above, E, NU)
    assert extra == pytest.approx(dk * (x * x / 2 - w * x / 2 + w * w / 6), rel=1e-12)


def test_richardson_recovers_limit_and_order_for_any_ratios():
    for h in ([1.0, 0.5, 0.25], [1.0, 0.6, 0.3], [0.9, 0.4, 0.3, 0.2]):
        f = [2.0 + 3.0 * x ** 1.5 for x in h]
        assert richardson(h, f) == pytest.approx((2.0, 1.5), rel=1e-9)
    assert np.isnan(richardson([1, 0.5, 0.25], [1.0, 2.0, 1.5])[1])      # not monotone


def test_pareto_front_keeps_only_undominated_points():
    pts = [(1.0, 1.0), (2.0, 0.5), (3.0, 0.6), (0.5, 2.0), (2.0, 1.0)]
    assert sorted(pareto(pts)) == [0, 1, 3]


# -- models study ----------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", M.KINDS)
@pytest.mark.parametrize("model", M.MODELS)
def test_uniaxial_path_matches_each_models_closed_form(model, kind):
    rows = M.uniaxial_path(model, kind, NU, [1.3, 1.75]) + M.uniaxial_path(model, kind, NU, [0.7, 0.4])
    assert len(rows) == 4
    for r in rows:
        assert r["converged"], r
        assert r["lateral_stretch"] == pytest.approx(r["lateral_stretch_closed_form"], rel=1e-7)
        assert r["P11"] == pytest.approx(r["P11_closed_form"], rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("kind", M.KINDS)
@pytest.mark.parametrize("model", ["snh", "corotated", "stvk"])
def test_simple_shear_stress_and_energy_above_rest(model, kind):
    rows = M.solve_shear("", {"model": model, "kind": kind})["rows"]
    assert [r["gamma"] for r in rows] == M.SHEAR
    mu, _ = cf.lame(E, NU, M.dim_of(kind))
    for r in rows:
        assert r["P12"] == pytest.approx(r["P12_closed_form"], rel=1e-7)
        assert r["energy_above_rest"] == pytest.approx(r["energy_above_rest_closed_form"], rel=1e-7)
        if model == "snh":       # P = μ(F − F⁻ᵀ): P₁₂ = μγ whatever λ is
            assert r["P12"] == pytest.approx(mu * r["gamma"], rel=1e-7)


@pytest.mark.parametrize("kind", M.KINDS)
@pytest.mark.parametrize("model", ["snh", "corotated"])
def test_rigidly_turned_bar_has_no_energy_above_rest(model, kind):
    rows = M.solve_rotation("", {"model": model, "kind": kind})["rows"]
    assert [r["angle_deg"] for r in rows] == M.ANGLES_DEG
    for r in rows:
        assert abs(r["energy_above_rest"]) < 1e-10
        assert r["max_deviation_from_rigid"] < 1e-8


def test_volume_case_snh_keeps_volume_where_corotated_does_not():
    snh = M.solve_volume("", {"model": "snh", "kind": "tet", "nu": 0.4999})["rows"]
    cor = M.solve_volume("", {"model": "corotated", "kind": "tet", "nu": 0.4999})["rows"]
    for r in snh + cor:
        assert r["J"] == pytest.approx(r["J_closed_form"], rel=1e-7)
    assert all(abs(r["J"] - 1) < 2e-4 for r in snh)
    s15 = next(r for r in cor if r["stretch"] == 1.5)
    assert s15["J"] == pytest.approx(1.5 * (1 - 0.4999 * 0.5) ** 2, rel=1e-7)


def test_random_inverted_gradients_are_inverted_with_bounded_stretches():
    rng = np.random.default_rng(3)
    for dim in (2, 3):
        F = M.random_inverted_gradients(50, dim, rng)
        assert np.all(np.linalg.det(F) < 0)
        sv = np.linalg.svd(F, compute_uv=False)
        assert sv.min() >= 0.2 - 1e-12 and sv.max() <= 2.0 + 1e-12


def test_inversion_outcomes_stvk_mirror_neohookean_refuses_corotated_tet_recovers():
    stvk = M.solve_inversion("", {"model": "stvk", "kind": "tet", "count": 8})["rows"]
    # StVK depends on FᵀF only: a reflection is a second rest state, J = −1 exactly.
    assert all(r["outcome"] == "inverted" and r["J_final"] == pytest.approx(-1.0, abs=1e-8)
               for r in stvk)
    nh = M.solve_inversion("", {"model": "neohookean", "kind": "membrane", "count": 5})["rows"]
    assert all(r["outcome"] == "refused" for r in nh)
    rec = [r for r in M.solve_inversion("", {"model": "corotated", "kind": "tet",
                                             "count": 8})["rows"] if r["outcome"] == "recovered"]
    assert rec and all(r["J_final"] == pytest.approx(1.0, abs=1e-8) for r in rec)


def test_classify_end_states():
    assert M.classify(1.0, 0.0) == "recovered"
    assert M.classify(-1.0, 0.0) == "inverted"
    assert M.classify(1e-40, 0.2) == "collapsed"
    assert M.classify(0.3, 0.1) == "stressed"


def test_models_study_end_to_end_writes_its_outputs(tmp_path):
    cases = M.make_cases(models=["snh", "stvk"], kinds=("tet",), nus=[0.49], inversions=4)
    M.run(tmp_path, cases=cases)
    for name in ("models_uniaxial.csv", "models_inversion.csv", "models_cost.csv",
                 "models.png", "models_robustness.png", "summary.md"):
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "models.json").read_text())
    assert data["findings"]["inversion"]["tet/stvk"]["inverted"] == 4
    assert "stays inverted" in (tmp_path / "summary.md").read_text()


# -- accuracy study --------------------------------------------------------------------------------

def test_cook_geometry_and_consistent_edge_load():
    for kind in ("membrane", "tet"):
        d = cook.cook_mesh(kind, 4)
        P = d.points
        corners = {(0.0, 0.0), (48.0, 44.0), (48.0, 60.0), (0.0, 44.0)}
        assert corners <= {(float(x), float(y)) for x, y in P[:, :2]}
        f = cook.edge_load(d, 2.0)
        assert f[:, 1].sum() == pytest.approx(2.0, rel=1e-12)
        assert np.all(f[~np.isclose(P[:, 0], 48.0)] == 0) and np.all(f[:, [0, 2]] == 0)
        # Straight edge, uniform spacing: a uniform traction gives end nodes half a share.
        if kind == "membrane":
            edge = np.sort(f[np.isclose(P[:, 0], 48.0), 1])
            assert edge == pytest.approx([0.25] * 2 + [0.5] * 3, rel=1e-12)


def test_dead_load_on_a_corotated_bar_gives_the_exact_stretch():
    """Rollers on x = 0, y = 0, z = 0 and a uniform end traction F: co-rotated P₁₁ = E(s − 1)
    exactly, so s = 1 + F/(E A) and t = 1 − ν(s − 1)."""
    from fem_skin.fem.problem import Material, Problem
    from fem_skin.solver.newton import Solver
    from fem_skin.solver.options import SolverOptions
    from mpi4py import MPI
    data = grid_box((2, 1, 1))
    p = Problem(SimMesh(data, MPI.COMM_SELF))
    p.add_elasticity([Material("corotated", E, NU)])
    load = cook.DeadLoad(p.mesh, cook.edge_load(data, 0.3, x_face=1.0, component=0))
    p.add_python_term(load)
    X = p.mesh.X
    for c in range(3):
        p.add_dirichlet_component(c, np.flatnonzero(X[:, c] < 1e-9), 0.0)
    p.compile()
    Solver(p, SolverOptions(rtol=1e-12, atol=1e-13)).solve("end load")
    U = p.u_blocks
    assert 1 + U[X[:, 0] > 1 - 1e-9, 0] == pytest.approx(1.3, rel=1e-9)
    assert 1 + U[X[:, 1] > 1 - 1e-9, 1] == pytest.approx(1 - NU * 0.3, rel=1e-9)


@pytest.mark.heavy
def test_p2_reference_gives_the_literature_cook_value():
    """Plain-dolfinx P2 plane stress at 16 per edge: within 0.5 % of 23.96."""
    assert cook.linear_reference(16, 1 / 3, "stress") == pytest.approx(23.96, rel=5e-3)


def test_pendulum_quarter_period_small_amplitude_limit():
    """A thin bar hinged at its end: ω² = 3g/(2L) (lumped masses, n cells along) at the rigid
    limit; the start angle is 90° + atan(h/L), so K(sin(θ₀/2)) > π/2."""
    from scipy.special import ellipk
    d = grid_box((10, 1, 1), (1.0, 0.1, 0.1))
    quarter, m = accuracy.pendulum_quarter_period(d.points, d.cells)
    assert m.sum() == pytest.approx(0.01, rel=1e-12)
    r2 = (m * (d.points[:, 0] ** 2 + d.points[:, 2] ** 2)).sum()
    com = np.array([0.5, 0.05])
    omega = np.sqrt(0.01 * accuracy.SWING["g"] * np.linalg.norm(com) / r2)
    theta0 = np.pi / 2 + np.arctan(0.1)
    assert quarter == pytest.approx(ellipk(np.sin(theta0 / 2) ** 2) / omega, rel=1e-12)


@pytest.mark.heavy
def test_swinging_bar_time_step_error_is_first_order(tmp_path):
    """Backward Euler: the quarter-period error halves with the step (observed order ≈ 1), and
    the extrapolated crossing time meets the rigid pendulum within 1 %."""
    runs = [accuracy.solve_swing({"substeps": s}, tmp_path) for s in (1, 2, 4)]
    ref, order = richardson([r["h"] for r in runs], [r["value"] for r in runs])
    assert 0.8 < order < 1.3
    assert ref == pytest.approx(runs[0]["check"], rel=1e-2)


def test_figures_publish_copies_what_exists_and_stamps_it(tmp_path):
    from studies import figures
    out, docs = tmp_path / "out", tmp_path / "docs"
    (out / "models").mkdir(parents=True)
    (out / "models" / "models.png").write_bytes(b"png")
    missing = figures.publish(out, docs)
    assert (docs / "models.png").read_bytes() == b"png"
    assert "accuracy/accuracy.png" in missing and "models/models.png" not in missing
    text = (docs / "figures.md").read_text()
    assert "docs/models.png" in text and "cores" in text and "commit" in text


def test_published_summaries_link_to_published_images_only(tmp_path):
    """A summary copied to docs/summaries/ points at the docs/ copy of an image that was
    published and names the run folder for one that was not (no broken links)."""
    from studies import figures
    out, docs = tmp_path / "out", tmp_path / "docs"
    (out / "demo").mkdir(parents=True)
    (out / "demo" / "anchor_metrics.png").write_bytes(b"png")
    (out / "demo" / "report.md").write_text("![metrics](anchor_metrics.png)\n![f9](side_by_side_frame009.png)\n")
    figures.publish(out, docs)
    text = (docs / "summaries" / "demo.md").read_text()
    assert "![metrics](../skin_raywalk_vs_projection.png)" in text
    assert (docs / "summaries" / "../skin_raywalk_vs_projection.png").exists()
    assert "](side_by_side_frame009.png)" not in text and "demo/side_by_side_frame009.png" in text


def test_anchor_study_runs_write_no_xdmf_when_the_study_asks_for_none(tmp_path):
    """The study's raccoon runs override output.xdmf = false: no index, no kinematic series, no
    renders; the frame statistics are still recorded."""
    from studies.anchors import study as anchors
    from studies.common import ROOT
    out = tmp_path / "run"
    r = anchors.run_simulation("x", {"scene": ROOT / "scenes" / "raccoon.toml", "method": "raywalk",
                                     "frames": 1, "label": "raccoon", "out": out})
    assert r["row"]["frames_completed"] == 1 and r["row"]["frames_requested"] == 1
    assert sorted(p.name for p in out.iterdir()) == ["stats.json"]
