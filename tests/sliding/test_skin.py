"""Skin sliding through the full pipeline: projection springs + solve + anchor update.

Each test states the exact fact it checks: rigid motion gives zero drift, a flat surface makes the
anchor the skin point's foot exactly, the spring term's gradient and Hessian are the derivatives of
its energy, relaxation frees an inverted triangle, two ranks reproduce one.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.trimesh import raywalk
from fem_skin.run.scene import SceneError, load_scene
from fem_skin.run.simulation import Simulation
from fem_skin.solver.options import LINEAR_SOLVERS
from tests.support.mpi import child_env
from tests.support.paths import ROOT, SUPPORT
from tests.support.scenes import NO_FILES, make_scene


def scene(tmp_path, mesh: dict, effects: dict, name="skin_test", model="snh", E=1e3, mode="static",
          frames=4, substeps=1, overrides=None):
    """A skin test scene on ``mesh`` with ``effects`` (skin, attachments ...) ahead of elasticity:
    a tight Newton tolerance, no files."""
    data = {"name": name, "mesh": mesh,
            "materials": [{"model": model, "youngs_modulus": E, "poisson_ratio": 0.3, "density": 1.0}],
            "solver": {"rtol": 1e-12, "atol": 1e-11},
            "time": {"mode": mode, "frames": frames, "substeps": substeps, "dt": 0.04},
            "output": NO_FILES, "effects": {**effects, "elasticity": {}}}
    return load_scene(make_scene(tmp_path, data, name, defaults=False), overrides)


def rest_points(skin, faces, bary):
    return raywalk.anchor_points(skin.K0, skin.faces, faces, bary)


# -- no-slide drift oracle (reference §11) ---------------------------------------------------------

@pytest.mark.parametrize("method", ["raywalk", "projection"])
def test_skin_on_rigidly_moving_surface_keeps_anchors_fixed(tmp_path, method):
    """A skin at rest on a rigidly rotating + translating surface: every anchor stays at its rest
    location (vertex anchors in rest space, face anchors in barycentrics) to 1e-8, through springs,
    Newton and the anchor update, over frames that rotate the surface by 0.4 rad each."""
    sc = scene(tmp_path, {"generator": "rigid_sheet",
                          "params": {"n": [6, 6], "nframes": 6, "angle_per_frame": 0.4,
                                     "velocity": [0.3, 0.1, 0.2], "axis": [0.3, 1.0, 0.2]}},
               {"skin": {"anchor_update": method, "normal_stiffness": 1e5, "tangent_stiffness": 10.0}},
               frames=6)
    sim = Simulation(sc)
    skin = sim.effects["skin"].skin
    v0 = rest_points(skin, skin.va.face, skin.va.bary)
    f_face0, f_bary0 = skin.fa.face.copy(), skin.fa.bary.copy()
    for frame in range(6):
        rec = sim.step(frame)
        assert rec["anchors"]["nan"] == 0
        drift_v = np.abs(rest_points(skin, skin.va.face, skin.va.bary) - v0).max() / skin.h
        assert drift_v < 1e-8, (frame, drift_v)
        assert np.array_equal(skin.fa.face, f_face0)
        assert np.abs(skin.fa.bary - f_bary0).max() < 1e-8
        # the skin itself is carried rigidly: it lies on its anchors
        x = skin.mesh.X + sim.problem.u_blocks
        p = raywalk.anchor_points(skin.Kt, skin.faces, skin.va.face, skin.va.bary)
        assert np.abs(x - p).max() < 1e-8 * skin.h


# -- fast motion (reference §10.2 construction 7) --------------------------------------------------

# A small sheet dragged along x across a long flat kinematic sheet.
FAST_SHEET = {"generator": "grid_sheet", "params": {"n": [4, 4], "size": [0.5, 0.5], "origin": [0.2, 0.25]}}


def fast(method):
    return {"skin": {"surface": {"generator": "rigid_sheet",
                                 "params": {"n": [60, 10], "size": [6.0, 1.0], "nframes": 3, "angle_per_frame": 0.0}},
                     "anchor_update": method, "normal_stiffness": 1e6, "tangent_stiffness": 1.0},
            "attachments": [{"where": "x[0] > -1.0", "components": [0, 1], "displacement": ["3.6 * t", "0.0"]}]}


@pytest.mark.parametrize("method", ["raywalk", "projection"])
def test_skin_dragged_ten_edges_per_step_anchors_at_its_foot_exactly(tmp_path, method):
    """The skin is dragged 1.2 (10.5 mean edge lengths) per solve across a flat kinematic sheet:
    after each update every anchor is the exact foot (x, y, 0) of its skin point, and the walk's
    length equals the tangential drive 1.2 / h̄ exactly."""
    sc = scene(tmp_path, FAST_SHEET, fast(method), frames=3)
    sim = Simulation(sc)
    skin = sim.effects["skin"].skin
    assert 1.2 / skin.h > 10
    for frame in range(3):
        rec = sim.step(frame)
        x = skin.mesh.X + sim.problem.u_blocks
        assert np.allclose(x[:, 0] - skin.mesh.X[:, 0], 1.2 * (frame + 1), atol=1e-12)
        p = raywalk.anchor_points(skin.Kt, skin.faces, skin.va.face, skin.va.bary)
        foot = x.copy()
        foot[:, 2] = 0.0
        assert np.abs(p - foot).max() < 1e-9
        pf = raywalk.anchor_points(skin.Kt, skin.faces, skin.fa.face, skin.fa.bary)
        ff = x[skin.cdofs].mean(1)
        ff[:, 2] = 0.0
        assert np.abs(pf - ff).max() < 1e-9
        a = rec["anchors"]
        assert a["nan"] == 0 and a["boundary_stops"] == 0
        assert a["max_jump"] == pytest.approx(1.2 / skin.h, rel=1e-9)
        if method == "raywalk":
            assert a["faces_crossed_max"] >= 10


# -- spring term: gradient and Hessian are the derivatives of its energy ------------------------------

def test_projection_spring_gradient_and_hessian_match_finite_differences(tmp_path):
    """On a 120-degree fold (anchor normals differ by leaf) with face anchors and partly relaxed
    normal springs, the assembled residual and Jacobian of the spring term match central
    differences of its energy (vertex anchors: one block; face anchors: the 3-vertex stencil)."""
    sc = scene(tmp_path, {"generator": "folded_sheet", "params": {"n": 3, "angles": [120.0]}},
               {"skin": {"normal_stiffness": "expr:1e3 * (1.0 + x[0] ** 2)", "tangent_stiffness": "expr:10.0 + x[1]"}},
               frames=1)
    sim = Simulation(sc)
    skin, p = sim.effects["skin"].skin, sim.problem
    term = skin.springs
    rng = np.random.default_rng(3)
    n = p.mesh.num_dofs
    # partly relaxed springs and off-surface skin points
    term.vertex_state.k_normal = term.vertex_state.k_normal * rng.uniform(0.2, 1.0, n)
    term.face_state.k_normal = term.face_state.k_normal * rng.uniform(0.2, 1.0, len(skin.cdofs))
    u = rng.normal(scale=0.05, size=(n, 3))
    b = np.zeros((n, 3))
    term.add_residual(p, u, b)
    A = p.A
    A.zeroEntries()
    term.add_jacobian(p, u, A)
    A.assemble()
    H = A.convert("dense").getDenseArray()
    eps = 1e-6
    g_fd = np.zeros(3 * n)
    for i in range(3 * n):
        du = np.zeros(3 * n)
        du[i] = eps
        g_fd[i] = (term.energy(u + du.reshape(-1, 3)) - term.energy(u - du.reshape(-1, 3))) / (2 * eps)
    assert np.abs(b.ravel() - g_fd).max() < 1e-6 * np.abs(g_fd).max()
    H_fd = np.zeros((3 * n, 3 * n))
    for i in range(3 * n):
        du = np.zeros(3 * n)
        du[i] = eps
        bp, bm = np.zeros((n, 3)), np.zeros((n, 3))
        term.add_residual(p, u + du.reshape(-1, 3), bp)
        term.add_residual(p, u - du.reshape(-1, 3), bm)
        H_fd[:, i] = (bp - bm).ravel() / (2 * eps)
    assert np.abs(H - H_fd).max() < 1e-6 * np.abs(H_fd).max()
    # the face-anchor stencil couples the three vertices of a cell (off-diagonal blocks present)
    c = skin.cdofs[0]
    assert np.abs(H[3 * c[0]:3 * c[0] + 3, 3 * c[1]:3 * c[1] + 3]).max() > 0


def test_skin_scene_errors_name_the_key(tmp_path):
    with pytest.raises(SceneError, match=r"effects\.skin\.normal_stiffness"):
        scene(tmp_path, {"generator": "rigid_sheet"}, {"skin": {"normal_stiffness": "paint:foo"}}, frames=1)
    two = {"generator": "rigid_sheet", "params": {"nframes": 2}}
    sc = scene(tmp_path, two, {"skin": {"normal_stiffness": "expr:-1.0 + 0 * x[0]"}}, frames=1)
    with pytest.raises(SceneError, match=r"effects\.skin\.normal_stiffness.*vertex 0"):
        Simulation(sc)
    with pytest.raises(SceneError, match=r"time\.frames.*only 2"):
        Simulation(scene(tmp_path, two, {"skin": {}}, frames=3))


# -- MPI ---------------------------------------------------------------------------------------------

@pytest.mark.mpi
def test_skin_two_ranks_equal_serial(tmp_path):
    """A skin sliding on a rotating, folding sheet (walk + springs + inertia): the displacement
    and the anchors after 3 frames on 2 ranks equal the serial run."""
    script = SUPPORT / "skin_mpi_case.py"
    outs = []
    for n in (1, 2):
        out = tmp_path / f"r{n}.npz"
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(n), sys.executable, "-m",
               "mpi4py", str(script), str(out)]
        # child_env: this process's own MPI singleton must not leak into mpirun, and the ranks
        # import this checkout (the case imports tests.support)
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True, timeout=300, env=child_env())
        outs.append(np.load(out))
    a, b = outs
    assert np.abs(a["u"] - b["u"]).max() < 1e-9 * max(np.abs(a["u"]).max(), 1e-300)
    assert np.array_equal(a["face"], b["face"])
    assert np.abs(a["bary"] - b["bary"]).max() < 1e-8
    assert np.abs(a["u"]).max() > 1e-3          # the skin really moved


def test_wrong_segment_counts_anchors_moved_deep_into_the_other_segment(tmp_path):
    """Raccoon-class limb (torso and leg segments): at rest no anchor is on the wrong segment;
    vertex anchors moved onto the leg face farthest from the seam count one each, anchors moved
    onto a leg face touching the seam (inside the seam band) do not."""
    from scipy.spatial import cKDTree
    sc = scene(tmp_path, {"generator": "raccoon_limb", "params": {"n_triangles": 800, "nframes": 3}},
               {"skin": {}}, frames=1)
    skin = Simulation(sc).effects["skin"].skin
    assert skin.wrong_segment() == 0
    lab, faces, nb = skin.labels, skin.faces, skin.neighbors
    seam_faces = np.flatnonzero(np.any((nb >= 0) & (lab[np.maximum(nb, 0)] != lab[:, None]), axis=1))
    seam = cKDTree(skin.K0[np.unique(faces[seam_faces])])
    leg = np.flatnonzero(lab == 1)
    depth, _ = seam.query(skin.K0[faces[leg]].mean(1))
    deep_leg, seam_leg = leg[np.argmax(depth)], np.intersect1d(leg, seam_faces)[0]
    assert depth.max() > 3.0 * skin.h                  # the leg reaches past the band
    torso = np.flatnonzero((lab[skin.va.face] == 0) & skin.va.owned)
    skin.va.face[torso[:5]] = deep_leg
    skin.va.bary[torso[:5]] = 1 / 3
    assert skin.wrong_segment() == 5
    skin.va.face[torso[5:9]] = seam_leg
    skin.va.bary[torso[5:9]] = 1 / 3
    assert skin.wrong_segment() == 5


@pytest.mark.heavy
@pytest.mark.parametrize("linear_solver", LINEAR_SOLVERS)
def test_the_lbs_limb_completes_every_frame_with_every_linear_solver(linear_solver):
    """Issue 17 §2: serial MUMPS failed a hard limb at frame 4 where auto completed it. The held-out
    LBS limb (scenes/lbs_limb.toml, a third of its size) completes all 12 frames with every
    linear solver a scene may name (measured at the full 19k triangles too, serial and 2 ranks),
    with no NaN anchor."""
    sc = load_scene(ROOT / "scenes" / "lbs_limb.toml",
                    {"mesh": {"params": {"n_triangles": 6000}}, "solver": {"linear_solver": linear_solver},
                     "output": {"xdmf": False, "png_frames": []}})
    sim = Simulation(sc)
    records = []
    for res in sim.frames():
        assert res.ok, res.failure
        records.append(res.record)
    assert len(records) == 12
    assert all(r["converged"] and r["anchors"]["nan"] == 0 for r in records)
    assert sum(r["anchors"]["crease_stops"] for r in records) > 0     # the joints fold

