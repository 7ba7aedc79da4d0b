"""Flesh: tet FEM against small-strain closed forms, soft constraints, regions from a mesh file,
and rest-state retargeting.

The bars use ν = 0: then the 1D solutions are exact 3D linear-elastic solutions whatever the
lateral supports (no Poisson coupling), and SNH's §3.4 parameters reproduce linear elasticity at
small strain, so the remaining differences are geometric nonlinearity, O(strain) ≈ 1e-3, and the
P1 error of a quadratic displacement.
"""
import meshio
import numpy as np
import pytest
from dolfinx import fem

from fem_skin.fem.mesh import grid_box
from fem_skin.run.scene import SceneError
from fem_skin.run.simulation import Simulation
from tests.support.scenes import contraction, edited, grid_mesh, roller_stretch, snh

RHO, G, E, L = 1000.0, 9.81, 1.0e7, 1.0


def hanging_bar(scene_file, support: dict, name="bar"):
    """A bar of length L hanging under gravity; ``support``: the effects that hold its top."""
    return Simulation(scene_file({"name": name, "mesh": grid_mesh([2, 2, 16], size=[0.1, 0.1, L]),
                                  "materials": [snh(E, 0.0, density=RHO)],
                                  "effects": {"gravity": {"g": [0.0, 0.0, -G]}, **support}}, name))


def tip_drop(sim):
    X, U = sim.mesh.X, sim.problem.u_blocks
    return -U[X[:, 2] < 1e-9, 2].mean()


TOP = "x[2] > 1.0 - 1e-9"
HARD_TOP = {"attachments": [{"where": TOP}]}


def soft_top(k, **keys):
    return {"constraints": [{"where": TOP, "stiffness": k, "measure": "area", **keys}]}


def test_hanging_bar_tip_drop_matches_small_strain_formula(scene_file):
    sim = hanging_bar(scene_file, HARD_TOP)
    sim.step(0)
    delta = RHO * G * L ** 2 / (2 * E)
    assert tip_drop(sim) == pytest.approx(delta, rel=5e-3)


def test_soft_attachment_adds_rho_g_L_over_k_and_tends_to_the_hard_one(scene_file):
    hard = hanging_bar(scene_file, HARD_TOP, "hard")
    hard.step(0)
    k = E / L                                  # N/m³: as compliant as the bar itself
    soft = hanging_bar(scene_file, soft_top(k), "soft")
    soft.step(0)
    # Uniform top stress ρgL over springs of k per unit area: an extra rigid drop ρgL/k.
    assert tip_drop(soft) - tip_drop(hard) == pytest.approx(RHO * G * L / k, rel=2e-3)
    stiff = hanging_bar(scene_file, soft_top(1e5 * k), "stiff")
    stiff.step(0)
    assert abs(tip_drop(stiff) - tip_drop(hard)) < 2e-5 * tip_drop(hard) + RHO * G * L / (1e5 * k) * 1.01


def test_soft_constraint_weights_sum_to_stiffness_times_weighted_area(scene_file):
    sim = hanging_bar(scene_file, soft_top(2.0e6, weights="1.0 + 10.0 * x[0]"), "weighted")
    p = sim.problem
    kw = next(f for f in p.energies["constraint_0"].coefficients() if f.name == "constraint_0_weight")
    total = sim.mesh.comm.allreduce(fem.assemble_scalar(fem.form(kw * p.dx_vertex)))
    # ∫ (1 + 10 x) dA over the 0.1 × 0.1 top: vertex quadrature is exact for a linear weight.
    assert total == pytest.approx(2.0e6 * (0.01 + 10.0 * 0.05 * 0.01), rel=1e-12)


def test_rigid_bone_target_drags_the_attached_end(scene_file):
    sim = hanging_bar(scene_file, {"constraints": [{
        "where": TOP, "stiffness": 1.0e12,
        "rotation": {"axis": [0.0, 0.0, 1.0], "angle": "0.3 * t", "center": [0.05, 0.05, 0.0]},
        "displacement": ["0.0", "0.0", "0.01 * t"]}]}, "bone")
    sim.step(0)
    X, U = sim.mesh.X, sim.problem.u_blocks
    top = X[:, 2] > 1.0 - 1e-9
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    expect = (X[top] - [0.05, 0.05, 0]) @ R.T + [0.05, 0.05, 0] + [0, 0, 0.01]
    assert np.abs(X[top] + U[top] - expect).max() < 1e-6


def test_two_region_bar_from_a_mesh_file_gets_each_region_stiffness(tmp_path, scene_file):
    data = grid_box((16, 2, 2), (2.0, 0.2, 0.2))
    c = data.points[data.cells].mean(axis=1)
    tags = np.where(c[:, 0] < 1.0, 1, 2).astype(np.int32)
    meshio.write(tmp_path / "bar.msh", meshio.Mesh(
        data.points, [("tetra", data.cells)],
        cell_data={"gmsh:physical": [tags], "gmsh:geometrical": [tags]},
        field_data={"soft": np.array([1, 3]), "stiff": np.array([2, 3])}), file_format="gmsh22",
        binary=False)
    E1, E2, pull = 1.0e4, 4.0e4, 2.0e-4
    sim = Simulation(scene_file({"mesh": {"file": "bar.msh"},
                                 "materials": [{"region": "soft", **snh(E1, 0.0)}, {"region": "stiff", **snh(E2, 0.0)}],
                                 "effects": {"attachments": roller_stretch(pull, 2.0)}}, "flesh"))
    sim.step(0)
    X, U = sim.mesh.X, sim.problem.u_blocks
    mid = np.abs(X[:, 0] - 1.0) < 1e-9
    # Springs in series with equal lengths: the soft half takes E2/(E1 + E2) of the pull.
    assert U[mid, 0].mean() == pytest.approx(pull * E2 / (E1 + E2), rel=1e-3)


RETARGET_BAR = {"mesh": grid_mesh([6, 3, 3], size=[1.0, 0.4, 0.4]), "materials": [snh(1.0e4, 0.45)],
                "effects": {"retarget": {"displacement": ["0.1 * x[0] * x[1]", "0.15 * sin(2.0 * x[0])",
                                                          "0.2 * x[0] ** 2 - 0.05 * x[2]"]}}}


def target_of(X):
    return X + np.column_stack([0.1 * X[:, 0] * X[:, 1], 0.15 * np.sin(2.0 * X[:, 0]),
                                0.2 * X[:, 0] ** 2 - 0.05 * X[:, 2]])


def test_retargeted_rest_state_is_the_stress_free_equilibrium(scene_file):
    # Pin three corners at their target positions: this removes the rigid modes without loading
    # the body, so the equilibrium must be the target itself.
    pins = []
    for corner in ([0, 0, 0], [1, 0, 0], [0, 0.4, 0]):
        tgt = target_of(np.array([corner], float))[0] - corner
        where = " & ".join(f"(abs(x[{i}] - {v}) < 1e-9)" for i, v in enumerate(corner))
        pins.append({"where": where, "displacement": [float(t) for t in tgt]})
    sim = Simulation(scene_file(edited(RETARGET_BAR, {"effects.attachments": pins}), "flesh"))
    rec = sim.step(0)
    X, U = sim.mesh.X, sim.problem.u_blocks
    assert np.abs(X + U - target_of(X)).max() < 1e-8
    # Zero stress: the energy is the rest energy of SNH over the retargeted volume.
    from forms import snh
    p = snh.parameters(1.0e4, 0.45, 3)
    Xc = target_of(X)[sim.mesh.cell_dofs]
    Vt = (np.linalg.det(Xc[:, 1:] - Xc[:, :1]) / 6).sum()
    assert sim.problem.energy() == pytest.approx(Vt * p["mu"] ** 2 / (2 * p["lambda"]), rel=1e-9)
    assert rec["newton_iterations"] <= 12


def test_retarget_target_with_other_topology_is_rejected(scene_file):
    with pytest.raises(SceneError, match="topology"):
        Simulation(scene_file(edited(RETARGET_BAR, {"effects.retarget": grid_mesh([5, 3, 3], size=[1.0, 0.4, 0.4])}),
                              "flesh"))


@pytest.mark.parametrize("fmt", ["obj", "xdmf"])
def test_exported_boundary_surface_reads_back_as_a_kinematic_surface(scene_file, fmt):
    from fem_skin.io.surface_export import boundary_surface
    from fem_skin.io.output import gather_input_order
    from fem_skin.trimesh.surface import KinematicSurface
    sim = Simulation(scene_file({
        "name": "layer", "mesh": grid_mesh([6, 2, 2], size=[1.0, 0.2, 0.2]), "materials": [snh(1.0e4, 0.45)],
        "time": {"frames": 2},
        "effects": {"activation": contraction(), "export_surface": {"folder": f"surface_{fmt}", "format": fmt},
                    "attachments": [{"where": "x[0] < 1e-9"}]}}, f"layer_{fmt}"))
    frames = [gather_input_order(sim.mesh, sim.mesh.X)]
    for f in range(2):
        sim.step(f)
        frames.append(gather_input_order(sim.mesh, sim.mesh.X + sim.problem.u_blocks))
    exporter = sim.effects["export_surface"].exporter
    ks = (KinematicSurface.from_xdmf(exporter.path) if fmt == "xdmf"
          else KinematicSurface.from_folder(exporter.path))
    faces, ids = boundary_surface(sim.mesh.data.cells)
    assert np.array_equal(ks.faces, faces)
    assert ks.frame_count == 3
    for k, pts in enumerate(frames):
        assert np.abs(ks.positions(k) - pts[ids]).max() < 1e-6     # OBJ text keeps ~1e-9
    # Outward orientation: the signed volume enclosed by the rest surface is positive.
    P = frames[0][ids][faces]
    assert np.einsum("ij,ij->i", P[:, 0], np.cross(P[:, 1], P[:, 2])).sum() / 6 == pytest.approx(0.04)
