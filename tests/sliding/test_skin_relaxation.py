"""Inversion-aware relaxation of the projection springs (I2 talk: "when a triangle's phi value falls
below a threshold indicating near-inversion, the spring force lightens up and gives the element room
to right itself").

Why the scenario is a triangle standing on the wall of a 90-degree concave crease: the skin's
membrane J is the projected area ratio a·n_ref against its face anchor's kinematic normal n_ref
(forms/kinematics.py). With two vertices r0, r1 held fixed, J is linear in the third vertex c with
gradient ½ (r0 − r1) × n_ref: perpendicular to n_ref and to the edge r0 r1. A stiff normal spring
at c only removes the motion of c along its own anchor normal n_c. On a flat surface (n_c = n_ref)
that motion never changes J, so relaxation cannot matter there and SNH recovers in-plane. The
in-surface path is blocked exactly when n_c is parallel to the J gradient, i.e. when c is anchored
on a face at 90 degrees to the cell's reference face with the crease parallel to r0 r1: the
triangle's wide end stands on the floor, its tip c was pushed onto the wall. Then

- every motion of c the springs allow (along the wall) leaves J unchanged, and with r0, r1 at the
  height of c above the floor and c midway between them in y, the in-wall gradient of the stretch
  term is zero too: the inverted triangle is an exact equilibrium, stuck for ever;
- with relaxation (phi <= 0 gives k_n = 0) c is free along the wall normal, which is the floor's
  in-plane direction across r0 r1: SNH is a convex quadratic in that coordinate with its minimum at
  the rest shape, so one Newton solve rights the triangle exactly (phi = 1), and the re-seated
  anchor (the walk alone cannot follow a motion along the anchor normal) keeps it on the floor.
"""
from __future__ import annotations

import numpy as np
import pytest

from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation
from tests.support.scenes import NO_FILES, make_scene, snh

C = np.sqrt(0.5)
# folded_sheet(angles=[90]): the right leaf ("floor") runs along E_S from the crease, the left leaf
# ("wall") along N_F, which is the floor's normal into the wedge; so the wall normal is E_S.
E_S, E_Y, N_F = np.array([C, 0.0, C]), np.array([0.0, 1.0, 0.0]), np.array([-C, 0.0, C])
H = 0.2          # height of the skin triangle above the floor (r0, r1 held there)
FRAMES = 4


def point(s, y, h):
    """Floor coordinates: s across the floor from the crease, y along it, h above it."""
    return s * E_S + y * E_Y + h * N_F


def standing_triangle(tmp_path, relaxation: bool, method: str):
    import meshio
    pts = np.array([point(0.5, 0.35, H), point(0.5, 0.65, H), point(0.9, 0.5, H)])
    tri = np.array([[0, 1, 2]])
    if np.cross(pts[1] - pts[0], pts[2] - pts[0]) @ N_F < 0:      # rest normal = kinematic normal
        tri = tri[:, [0, 2, 1]]
    meshio.write(tmp_path / "tri.vtu", meshio.Mesh(pts, [("triangle", tri)]))
    crease = {"generator": "folded_sheet", "params": {"n": 4, "angles": [90.0] * FRAMES}}
    sim = Simulation(load_scene(make_scene(tmp_path, {
        "name": "standing", "mesh": {"file": "tri.vtu"}, "materials": [snh(1000.0)],
        "solver": {"rtol": 1e-12, "atol": 1e-11, "projected_newton": False},
        "time": {"mode": "static", "frames": FRAMES}, "output": NO_FILES,
        "effects": {"attachments": [{"where": "abs(x[1] - 0.5) > 0.1"}],
                    "skin": {"surface": crease, "anchor_update": method, "normal_stiffness": 1e6,
                             "tangent_stiffness": 10.0, "face_anchors": False, "relaxation": relaxation}}},
        "standing")))
    skin = sim.effects["skin"].skin
    k = int(np.flatnonzero(np.abs(skin.mesh.X - pts[2]).sum(1) < 1e-12)[0])
    # push the tip onto the wall (s = 0) at its own height, and anchor the skin where it now is
    sim.problem.u_blocks[k] = point(0.0, 0.5, H) - skin.mesh.X[k]
    skin.rebind()
    return sim, skin, k


@pytest.mark.parametrize("method", ["raywalk", "projection"])
def test_triangle_standing_on_a_crease_wall_rights_itself_only_with_relaxation(tmp_path, method):
    labels = {"wall": 0, "floor": 1}
    for relaxation in (False, True):
        sim, skin, k = standing_triangle(tmp_path, relaxation, method)
        # the start: inverted (projected onto the floor, c is on the wrong side of r0 r1), the tip
        # anchored on the wall, whose normal is the floor's direction across r0 r1
        assert skin.phi[0] == pytest.approx(-1.25, abs=1e-12)
        assert skin.labels[skin.va.face[k]] == labels["wall"]
        assert np.allclose(skin.face_normals[skin.va.face[k]], E_S)
        phis = []
        for frame in range(FRAMES):
            sim.step(frame)
            phis.append(float(skin.phi[0]))
        x = skin.mesh.X[k] + sim.problem.u_blocks[k]
        if not relaxation:
            # stuck: the spring holds the tip within f/k_n of the wall, J barely moves, every frame
            assert max(phis) < -1.2, phis
            assert abs(x @ E_S) < 0.02
            assert skin.labels[skin.va.face[k]] == labels["wall"]
        else:
            # one solve rights it exactly (the rest shape), and it stays righted on the floor
            assert phis[0] == pytest.approx(1.0, abs=1e-9), phis
            assert min(phis) > 0.99, phis
            assert x @ E_S == pytest.approx(0.9, abs=1e-3)
            assert abs(x @ N_F) < 0.01                         # back on the floor surface
            assert skin.labels[skin.va.face[k]] == labels["floor"]
            assert skin.relax_v[k] == 1.0                      # springs at full stiffness again


def test_relaxation_only_matters_off_the_flat_case(tmp_path):
    """The control: the same inverted triangle lying flat on the floor (its tip pushed across r0 r1
    within the floor plane) rights itself in-plane with relaxation off, because the stiff normal
    spring removes no direction the projected-area J depends on."""
    sim, skin, k = standing_triangle(tmp_path, False, "raywalk")
    sim.problem.u_blocks[k] = point(0.3, 0.5, H) - skin.mesh.X[k]
    skin.rebind()
    assert skin.phi[0] == pytest.approx(-0.5, abs=1e-12)
    assert skin.labels[skin.va.face[k]] == 1                  # anchored on the floor
    for frame in range(FRAMES):
        sim.step(frame)
    assert skin.phi[0] > 0.99
