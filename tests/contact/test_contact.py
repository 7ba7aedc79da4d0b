"""IPC contact: the barrier term against finite differences and its closed form, bones that must
never be entered (checked with winding numbers, independent of the barrier's own distances),
CCD against tunnelling, force balance, a closing crease, start-state intersections, and scenes
without contact loading none of it (two ranks: test_contact_mpi.py)."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

ipctk = pytest.importorskip("ipctk")

from fem_skin.fem.compat import fpetsc  # noqa: E402
from fem_skin.contact.barrier import ContactTerm  # noqa: E402
from fem_skin.contact.surface import CollisionSurface  # noqa: E402
from fem_skin.trimesh.topology import boundary_triangles  # noqa: E402
from fem_skin.contact.bones import winding_number  # noqa: E402
from fem_skin.fem.mesh import SimMesh, grid_box  # noqa: E402
from fem_skin.fem.problem import Material, Problem  # noqa: E402
from fem_skin.run.scene import SceneError  # noqa: E402
from fem_skin.run.simulation import Simulation  # noqa: E402
from meshes.bones import capsule_surface, cavity_cylinder  # noqa: E402
from tests.support.contact import deformed, independent_gap
from tests.support.paths import ROOT
from tests.support.scenes import grid_mesh, make_scene, snh, two_box_mesh



def capsule(length, radius, h, center, **keys) -> dict:
    return {"length": length, "radius": radius, "h": h, "center": center, **keys}


def moved(x="0", y="0", z="0") -> dict:
    """A bone motion by translation (expressions of t)."""
    return {"translation": [x, y, z]}


def bone(name, **shape) -> dict:
    """One [[effects.contact.bones]] element (``capsule=``/``box=``, ``motion=``)."""
    return ({"name": name} if name else {}) | shape




def outer_faces(sim):
    return boundary_triangles(sim.mesh.cell_dofs[: sim.mesh.num_cells])


# -- the term itself --------------------------------------------------------------------------------

def small_problem():
    mesh = SimMesh(grid_box((2, 2, 2), (1.0, 1.0, 1.0)))
    p = Problem(mesh)
    p.add_elasticity([Material("snh", 1.0e3, 0.3)])
    p.compile()
    return p, CollisionSurface.of_mesh(mesh)


def dense_jacobian(p, term, u):
    A = fpetsc.create_matrix(p.J_c)
    A.zeroEntries()
    term.add_jacobian(p, u, A)
    A.assemble()
    ai, aj, av = A.getValuesCSR()
    return sp.csr_matrix((av, aj, ai), shape=A.getSize()).toarray()


def residual(p, term, u):
    b = np.zeros_like(u)
    term.add_residual(p, u, b)
    return b


def test_barrier_matches_closed_form_for_a_plane():
    """Every top vertex of a unit cube at height g under one large triangle (edges far away):
    E = n_top · κ · b(g², d̂²), b(s, ŝ) = −(s − ŝ)² ln(s/ŝ) (contact.md §1)."""
    p, surface = small_problem()
    g, dhat, kappa = 0.02, 0.05, 7.0
    tri = np.array([[-5.0, -5.0, 1 + g], [10.0, -5.0, 1 + g], [-5.0, 10.0, 1 + g]])
    term = ContactTerm(p, surface, [tri], [np.array([[0, 1, 2]])], dhat, False, 1.0, stiffness=kappa)
    u = np.zeros((p.mesh.num_dofs, 3))
    n_top = int(np.sum(np.isclose(p.mesh.X[:, 2], 1.0)))
    s, sh = g * g, dhat * dhat
    assert n_top == 9
    assert term.energy(u) == pytest.approx(n_top * kappa * -(s - sh) ** 2 * math.log(s / sh), rel=1e-12)
    # The force on each top vertex is −κ b'(s) 2g, pointing down (away from the triangle).
    f = -term.gradient(u)
    top = np.isclose(surface.rest[:, 2], 1.0)
    db = -2 * (s - sh) * math.log(s / sh) - (s - sh) ** 2 / s
    assert np.allclose(f[top], [0.0, 0.0, kappa * db * 2 * g], rtol=1e-10)
    assert np.all(f[~top] == 0.0)


@pytest.mark.parametrize("friction", [0.0, 0.4])
def test_barrier_derivatives_by_finite_differences(friction):
    """Energy → residual and residual → Jacobian through Problem's insertion (Dirichlet rows
    masked), at a generic state with self-contact pairs and a capsule bone; the PSD-projected
    Hessian has no negative eigenvalue while the exact one does."""
    p, surface = small_problem()
    bone, bf = capsule_surface(0.6, 0.1, 0.05, center=[0.5, 0.5, 1.13])
    kw = dict(stiffness=10.0, friction=friction, friction_eps=1e-3)
    term = ContactTerm(p, surface, [bone], [bf], 0.05, True, 1.0, projection="none", **kw)
    rng = np.random.default_rng(0)
    u = 0.01 * rng.standard_normal((p.mesh.num_dofs, 3))
    term.begin_step(np.zeros_like(u))              # friction lag state at the rest pose
    assert term.state_report(u)["active_pairs"] > 20
    b, H = residual(p, term, u), dense_jacobian(p, term, u)
    d = rng.standard_normal(u.shape)
    eps = 1e-6
    slope = (term.energy(u + eps * d) - term.energy(u - eps * d)) / (2 * eps)
    assert slope == pytest.approx(np.sum(b * d), rel=1e-6)
    Hd = (residual(p, term, u + eps * d) - residual(p, term, u - eps * d)).ravel() / (2 * eps)
    assert np.linalg.norm(Hd - H @ d.ravel()) <= 1e-5 * np.linalg.norm(Hd)
    exact_min = np.linalg.eigvalsh(0.5 * (H + H.T)).min()
    term.projection = ipctk.PSDProjectionMethod.CLAMP
    Hp = dense_jacobian(p, term, u)
    lam = np.linalg.eigvalsh(0.5 * (Hp + Hp.T))
    assert lam.min() >= -1e-9 * lam.max()
    assert exact_min < -1e-6 * lam.max()           # the projection did something


def test_adaptive_projection_follows_the_solver_tangent():
    """hessian_projection = "adaptive" (default): the exact barrier Hessian while the solver
    assembles its exact tangent, the per-pair PSD (CLAMP) one while it projects its own."""
    p, surface = small_problem()
    bone, bf = capsule_surface(0.6, 0.1, 0.05, center=[0.5, 0.5, 1.13])
    term = ContactTerm(p, surface, [bone], [bf], 0.05, True, 1.0, stiffness=10.0)
    u = 0.01 * np.random.default_rng(0).standard_normal((p.mesh.num_dofs, 3))
    lowest = {}
    for projected in (False, True):
        p.tangent_projected = projected
        H = term.hessian(u).toarray()
        lowest[projected] = np.linalg.eigvalsh(0.5 * (H + H.T)).min() / np.abs(H).max()
    p.tangent_projected = False
    assert lowest[False] < -1e-6 and lowest[True] > -1e-9


def test_dirichlet_rows_untouched():
    p, surface = small_problem()
    bottom = np.flatnonzero(np.isclose(p.mesh.X[:, 2], 1.0))
    p.add_dirichlet(bottom, np.zeros(3))
    p.refresh_bc_mask()
    tri = np.array([[-5.0, -5.0, 1.02], [10.0, -5.0, 1.02], [-5.0, 10.0, 1.02]])
    term = ContactTerm(p, surface, [tri], [np.array([[0, 1, 2]])], 0.05, False, 1.0, stiffness=1.0)
    u = np.zeros((p.mesh.num_dofs, 3))
    assert np.all(residual(p, term, u)[bottom] == 0.0)
    assert np.all(dense_jacobian(p, term, u).reshape(-1, 3, p.mesh.num_dofs * 3)[bottom] == 0.0)


# -- bones and flesh --------------------------------------------------------------------------------

def cavity(frames, push) -> dict:
    """A capsule bone in the capsule-shaped cavity of cavity.msh, pushed ``push`` sideways."""
    return {"name": "cavity", "mesh": {"file": "cavity.msh"}, "materials": [snh(1.0e4, 0.4)],
            "time": {"frames": frames},
            "effects": {"attachments": [{"group": "origin"}, {"group": "insertion"}],
                        "contact": {"dhat": 0.005, "bones": [bone(
                            "bone", capsule=capsule(0.5, 0.09, 0.03, [0.5, 0.0, 0.0]),
                            motion=moved(y=f"{push} * t"))]}}}


@pytest.mark.heavy
def test_bone_pushed_inside_muscle_stays_inside(tmp_path):
    """A capsule in a capsule-shaped cavity (gap 0.01) pushed 0.1 sideways toward a 0.15 wall:
    after every frame no flesh vertex is inside the bone and every bone vertex is inside the
    deformed outer surface (winding numbers), and the wall was pushed (contact carried load)."""
    cavity_cylinder(tmp_path / "cavity.msh", 1.0, 0.25, 0.5, 0.1, 0.05)
    sim = Simulation(make_scene(tmp_path, cavity(4, 0.1)))
    c = sim.effects["contact"]
    bone = c.bones[0]
    F = outer_faces(sim)
    r_axis = np.hypot(sim.mesh.X[F][..., 1], sim.mesh.X[F][..., 2])
    outer = F[np.all(r_axis > 0.2, axis=1) | np.any(np.isclose(sim.mesh.X[F][..., 0] % 1.0, 0.0), axis=1)]
    wall = (np.hypot(sim.mesh.X[:, 1], sim.mesh.X[:, 2]) < 0.11) & (sim.mesh.X[:, 1] > 0.05)
    for res in sim.frames():
        assert res.ok, res.failure
        x = deformed(sim)
        xb = bone.vertices(c.t)
        assert winding_number(x, xb, bone.faces).max() < 0.5
        assert winding_number(xb, x, outer).min() > 0.5
        rec = res.record["contact"]
        assert not rec["intersecting"] and rec["min_distance"] > 0
    assert c.t == 1.0
    # The wall facing the push moved with the bone by at least push − gap − d̂.
    assert sim.problem.u_blocks[wall, 1].max() >= 0.1 - 0.01 - 0.005


def fast(jump) -> dict:
    """A bone under a 2 × 0.4 × 0.1 slab (clamped at both ends) jumping ``jump`` up in one frame."""
    return {"name": "fast", "mesh": grid_mesh([20, 4, 2], size=[2.0, 0.4, 0.1]),
            "materials": [snh(1.0e4)], "solver": {"max_iterations": 100}, "time": {"frames": 1},
            "effects": {"attachments": [{"where": "x[0] < 1e-9 or x[0] > 2 - 1e-9"}],
                        "contact": {"dhat": 0.005, "bones": [bone(
                            None, capsule=capsule(0.6, 0.4, 0.04, [1.0, 0.2, -0.41], axis=[0, 1, 0]),
                            motion=moved(z=f"{jump} * t"))]}}}


def test_fast_bone_does_not_tunnel(tmp_path):
    """A bone under a slab (mesh size 0.1, thickness 0.1) jumps 0.5 = 5 mesh sizes up in one
    frame, moved by the Newton solve itself: it ends exactly on its pose at t = 1 with the slab
    pushed ahead of it, never crossed (judged without ipctk), and the reported gap is the true
    one. Skipping the CCD filter lets the bone through the slab; dropping the merit's pull on
    the bone (ρ = 0) leaves it short of its pose (DIVERGED_MOTION_BLOCKED)."""
    sim = Simulation(make_scene(tmp_path, fast(0.5)))
    c = sim.effects["contact"]
    res = next(sim.frames())
    assert res.ok, res.failure
    x, bone = deformed(sim), c.bones[0]
    xb = bone.vertices(1.0)
    assert np.array_equal(c.term.x_bones, xb)               # on target, exactly
    inside, gap = independent_gap(sim)
    assert inside == 0 and gap > 0
    rec = res.record["contact"]
    # the record's exact distance includes edge-edge pairs: at most the vertex-triangle one
    assert 0 < rec["min_distance"] <= gap + 1e-12 and rec["min_distance"] > 0.5 * gap
    assert rec["inverted_tets"] == 0 and rec["intersecting_pairs"] == 0
    # Above the bone top (z = −0.01 + 0.5) lies the whole slab bottom over the bone.
    over = (np.abs(sim.mesh.X[:, 0] - 1.0) < 0.04) & np.isclose(sim.mesh.X[:, 2], 0.0)
    assert np.all(x[over, 2] > xb[:, 2].max())


CLAMPED = {"name": "clamped", "mesh": grid_mesh([4, 4, 2], size=[1.0, 1.0, 0.2]),
           "materials": [snh(1.0e4)], "time": {"frames": 2},
           "effects": {"attachments": [{"where": "x[2] > 0.2 - 1e-9"}],
                       "contact": {"dhat": 0.005, "bones": [bone(
                           "piston", box={"size": [1.4, 1.4, 0.2], "center": [0.5, 0.5, -0.11]},
                           motion=moved(z="0.25 * t"))]}}}


def test_impossible_push_fails_cleanly(tmp_path):
    """A piston wider than the slab above it pushes 0.25 into a 0.2 slab clamped on its top
    face: frame 0 (0.125, the slab squeezed to 40 %) is solved, frame 1 cannot be. `fem-skin
    run` exits 2 with one error line and no traceback; stats.json keeps frame 0 and records the
    failure: frame, reason, the bone, how far it got and its closest approach."""
    import json
    scene = make_scene(tmp_path, CLAMPED)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "fem_skin", "run", str(scene), "--out", str(out),
                        "--quiet"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 2, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and "DIVERGED_MOTION_BLOCKED" in r.stderr
    assert "bone 'piston' cannot reach its pose at t = 1" in r.stderr
    stats = json.loads((out / "stats.json").read_text())
    assert stats["status"] == "failed" and stats["frames_completed"] == 1
    f = stats["failure"]
    assert f["frame"] == 1 and f["reason"].startswith("DIVERGED_MOTION_BLOCKED")
    assert f["bone"] == "piston" and f["t"] == 1.0 and 0 < f["bone_progress"] < 1
    assert 0 < f["closest_approach"] < 0.005 and isinstance(f["closest_vertex"], int)
    assert stats["frames"][0]["contact"]["min_distance"] > 0


GAP = {"name": "gap", "mesh": grid_mesh([4, 4, 1], size=[1.0, 1.0, 0.1]),
       "materials": [snh(1.0e4)], "time": {"frames": 1},
       "effects": {"attachments": [{"where": "x[2] > 0.1 - 1e-9"}],
                   "contact": {"dhat": 0.005, "bones": [bone(
                       "floor", box={"size": [0.6, 0.6, 0.1], "center": [0.5, 0.5, -0.0937]})]}}}


def test_min_distance_is_exact_beyond_dhat(tmp_path):
    """No pair within d̂, still the true gap: a box floor 0.0437 = 8.7 d̂ below the slab."""
    sim = Simulation(make_scene(tmp_path, GAP))
    res = next(sim.frames())
    assert res.ok, res.failure
    rec = res.record["contact"]
    assert rec["active_pairs"] == 0 and rec["min_distance_active"] is None
    assert rec["min_distance"] == pytest.approx(0.0437, abs=1e-12)
    assert rec["inverted_tets"] == 0 and rec["intersecting_pairs"] == 0


def test_inverted_tets_counted():
    from fem_skin.contact.report import inverted_tets
    p, _ = small_problem()
    u = np.zeros((p.mesh.num_dofs, 3))
    assert inverted_tets(p.mesh, u) == (0, pytest.approx(1.0))
    # push the top-centre vertex through the bottom: the tets under it turn inside out
    top = int(np.argmin(np.linalg.norm(p.mesh.X - [0.5, 0.5, 1.0], axis=1)))
    u[top, 2] = -1.6
    n, j = inverted_tets(p.mesh, u)
    assert n > 0 and j < 0


CANTILEVER = {"name": "cantilever", "mesh": grid_mesh([10, 2, 2], size=[1.0, 0.1, 0.1]),
              "materials": [snh(1.0e5, density=1000.0)], "time": {"frames": 3},
              "effects": {"gravity": {"g": [0.0, 0.0, -30.0]},
                          "attachments": [{"where": "x[0] < 1e-9"}]}}


def test_newton_step_stop_agrees_with_the_residual_without_contact(tmp_path):
    """IPC's Newton-step stop (‖d‖∞ ≤ update_rtol·bbox), forced on for a scene without contact
    (a cantilever sagging by a third of its length), ends every solve where the residual test
    does: the same iterations and the same final state."""
    scene = make_scene(tmp_path, CANTILEVER)
    runs = []
    for forced in (False, True):
        sim = Simulation(scene)
        sim.solver.step_stop = forced
        recs = [res.record for res in sim.frames()]
        assert all(r is not None for r in recs)
        runs.append((recs, deformed(sim)))
    (plain, x0), (forced, x1) = runs
    assert [r["newton_iterations"] for r in plain] == [r["newton_iterations"] for r in forced]
    assert [r["solver"]["stop"] for r in forced] == ["residual"] * 3
    assert np.array_equal(x0, x1)
    assert x0[:, 2].min() < -0.3


def boxes(gap) -> dict:
    """The two boxes of two_box_mesh under gravity, self-contact only."""
    return {"name": "boxes", "mesh": {"file": "boxes.vtu"},
            "materials": [snh(1.0e5, density=1000.0)], "time": {"frames": 1},
            "effects": {"gravity": {},
                        "attachments": [{"where": "x[2] < 1e-9"},
                                        {"where": f"x[2] > 1.0 + {gap} - 1e-9", "components": [0, 1]}],
                        "contact": {"dhat": 0.01, "self_collision": True}}}


def test_two_boxes_pressed_together(tmp_path):
    """An upper box resting on a lower one under gravity (its top held only laterally): the
    vertical contact force on it equals its weight ρ g V, and the boxes do not interpenetrate."""
    gap = 0.005
    two_box_mesh(tmp_path / "boxes.vtu", gap)
    sim = Simulation(make_scene(tmp_path, boxes(gap)))
    res = next(sim.frames())
    assert res.ok, res.failure
    c = sim.effects["contact"]
    up = sim.mesh.X[:, 2] > 0.5 + gap / 2
    f = c.force.x.array.reshape(-1, 3)
    weight = 1000.0 * 9.81 * 0.6 * 0.6 * 0.5
    assert f[up, 2].sum() == pytest.approx(weight, rel=0.01)
    assert res.record["contact"]["active_pairs"] > 0
    assert 0 < res.record["contact"]["min_distance"] < 0.01
    assert not c.term.has_intersections(sim.problem.u_blocks)
    # No vertex of the lower box inside the deformed upper box (and the reverse).
    x, F = deformed(sim), outer_faces(sim)
    upper_faces = F[np.all(up[F], axis=1)]
    lower_faces = F[np.all(~up[F], axis=1)]
    assert winding_number(x[~up], x, upper_faces).max() < 0.5
    assert winding_number(x[up], x, lower_faces).max() < 0.5


def crease(frames) -> dict:
    """A 2 × 0.5 × 0.05 slab whose free end is folded 180° onto its fixed half."""
    return {"name": "crease", "mesh": grid_mesh([16, 4, 1], size=[2.0, 0.5, 0.05]),
            "materials": [snh(1.0e4)], "time": {"frames": frames},
            "effects": {"attachments": [{"where": "x[0] < 0.9"}],
                        "constraints": [{"where": "x[0] > 1.99", "stiffness": 1.0e6, "measure": "vertex",
                                         "rotation": {"axis": [0, -1, 0], "center": [1.0, 0.0, 0.05],
                                                      "angle": "3.14159 * t"}}],
                        "contact": {"dhat": 0.004, "self_collision": True}}}


def test_closing_crease_never_intersects(tmp_path):
    """A skin slab folded shut about a hinge line (its free end driven 180° onto the fixed half):
    ipctk finds no intersection after any solve, and the folded end stops above the fixed half."""
    sim = Simulation(make_scene(tmp_path, crease(6)))
    c = sim.effects["contact"]
    for res in sim.frames():
        assert res.ok, res.failure
        assert not c.term.has_intersections(sim.problem.u_blocks)
    assert all(not h["intersecting"] for h in c.history)
    x = deformed(sim)
    end = sim.mesh.X[:, 0] > 1.99
    assert np.all(x[end, 0] < 1.0)                  # folded over the fixed half …
    assert np.all(x[end, 2] > 0.05)                 # … and lying on it, not through it
    assert res.record["contact"]["active_pairs"] > 0


# -- start states, imports ---------------------------------------------------------------------

def start(z=0.5, **contact) -> dict:
    """A capsule crossing (z = 0.5) or clear of (0.7) the top of a 1 × 1 × 0.5 box, moving down."""
    return {"name": "start", "mesh": grid_mesh([4, 4, 2], size=[1.0, 1.0, 0.5]),
            "materials": [snh(1.0e4)], "time": {"frames": 2},
            "effects": {"attachments": [{"where": "x[2] < 1e-9"}],
                        "contact": {"dhat": 0.01, **contact, "bones": [bone(
                            "intruder", capsule=capsule(0.4, 0.1, 0.05, [0.5, 0.5, z]),
                            motion=moved(z="-0.05 * t"))]}}}


def test_intersecting_start_is_refused_naming_the_pairs(tmp_path):
    with pytest.raises(SceneError, match=r"start state \(frame 0\) intersects: edge \(.*\) × "
                                         r"triangle \(v\d+, .*intruder:.*start_intersections"):
        Simulation(make_scene(tmp_path, start()))


def test_intersecting_start_excluded_runs_without_nan(tmp_path, capsys):
    sim = Simulation(make_scene(tmp_path, start(start_intersections="exclude")))
    assert "excluded from contact" in capsys.readouterr().err
    assert sim.effects["contact"].excluded_pairs > 0
    for res in sim.frames():
        assert res.ok, res.failure
        assert math.isfinite(res.record["energy"]) and np.all(np.isfinite(sim.problem.u_blocks))
        assert math.isfinite(res.record["contact"]["barrier_energy"])
    # The crossing bone keeps pushing into the box where it started inside, and the exclusion
    # holds: no new intersection outside the excluded patch was created.
    assert not sim.effects["contact"].term.has_intersections(sim.problem.u_blocks)


def test_scene_without_contact_imports_none_of_it():
    code = ("import sys; from fem_skin.run.simulation import Simulation; "
            "Simulation('scenes/stretch_box.toml'); "
            "assert 'ipctk' not in sys.modules and 'fem_skin.contact' not in sys.modules")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


DROP = {"name": "drop", "mesh": grid_mesh([3, 3, 1], size=[0.2, 0.2, 0.05], origin=[-0.1, -0.1, 0.03]),
        "materials": [snh(1.0e4, density=100.0)],
        "time": {"mode": "dynamic", "frames": 6, "dt": 0.02},
        "effects": {"inertia": {}, "gravity": {"g": [0.0, 0.0, -200.0]},
                    "contact": {"dhat": 0.005, "bones": [bone(
                        "ground", box={"size": [1.0, 1.0, 0.1], "center": [0.0, 0.0, -0.05]})]}}}


def test_inertial_predictor_does_not_tunnel(tmp_path):
    """A block dropped onto a rigid ground: by impact inertia's predictor x_n + h v jumps 0.08
    per step, beyond the block's height above the ground, with no CCD on that jump. The contact
    effect falls back to the last solved state, so the block lands on the ground, never in it."""
    sim = Simulation(make_scene(tmp_path, DROP))
    c = sim.effects["contact"]
    ground = c.bones[0]
    for res in sim.frames():
        assert res.ok, res.failure
        x = deformed(sim)
        assert winding_number(x, ground.vertices(c.t), ground.faces).max() < 0.5
        assert not res.record["contact"]["intersecting"]
    assert np.all(deformed(sim)[:, 2] > 0.0)
    assert res.record["contact"]["active_pairs"] > 0


@pytest.mark.heavy
def test_resume_from_a_checkpoint_repeats_the_contact_run(tmp_path):
    """A resumed contact run starts where the straight one was: the bone's pose, the last
    collision-free state and κ come back from the checkpoint, so frames 2-3 after a restore
    from frame 1 land on the straight run's displacements (a restore that left the bone at
    t = 0 would not; κ does not adapt in this run, so it is only carried)."""
    cavity_cylinder(tmp_path / "cavity.msh", 1.0, 0.25, 0.5, 0.1, 0.05)
    scene = make_scene(tmp_path, cavity(4, 0.08))
    straight = Simulation(scene)
    u_straight = [straight.problem.u_blocks.copy() for res in straight.frames() if res.ok]
    first = Simulation(scene)
    frames = first.frames()
    for _ in range(2):
        assert next(frames).ok
    state = first.checkpoint()
    assert state["contact.kappa"] != 0 and state["contact.t"] == pytest.approx(0.5)
    resumed = Simulation(scene)
    resumed.restore(state)
    u_resumed = [resumed.problem.u_blocks.copy() for res in resumed.frames(2) if res.ok]
    assert len(u_resumed) == 2
    for a, b in zip(u_resumed, u_straight[2:]):
        assert np.abs(a - b).max() < 1e-9


def test_study_contact_fails_when_a_case_fails_and_writes_the_others(tmp_path, monkeypatch):
    """`fem-skin study contact`: a case that fails (here "on", faked) makes the study raise
    SolverError (the CLI exits 2) after the rows of every case are written."""
    import json
    from studies.contact import study
    from fem_skin.solver.options import SolverError

    def fake_case(scene, contact, bones):
        rows = [{"frame": 0, "contact": contact, "penetration": 0.0, "min_distance": 0.01,
                 "active_pairs": 1, "contact_time_share": 0.1, "ccd_share": 0.05,
                 "inverted_tets": 0, "intersecting_pairs": 0, "frame_s": 1.0,
                 "newton_iterations": 5}]
        return (rows, "frame 1: DIVERGED_MAX_IT" if contact else None, None, None)

    monkeypatch.setattr(study, "run_case", fake_case)
    monkeypatch.setattr(study, "_plot", lambda *a: None)
    monkeypatch.setattr(study, "_render", lambda *a: None)
    with pytest.raises(SolverError, match=r"1 case\(s\) failed: on"):
        study.run(tmp_path)
    summary = json.loads((tmp_path / "contact.json").read_text())
    assert summary["off"]["failure"] is None and summary["on"]["failure"].startswith("frame 1")
    assert (tmp_path / "contact.csv").read_text().count("\n") == 3      # header + 2 rows
