"""Muscle: fiber fields and active-strain activation against closed forms.

The stress-free solution of an activated homogeneous body is F = R F_a, so a free bar with axial
fibers has L/L0 = s = 1 − a, lateral stretch s^(−1/2) and V/V0 = 1 (volume preserving) or s
(no lateral expansion) exactly, and its energy is the rest energy V·Ψ(I) (muscle-and-flesh.md
§2.4). "Free" here means roller supports on the three coordinate planes through a corner: they
remove the rigid modes and are compatible with every homogeneous diagonal stretch, so they carry
no reaction.

Checks on gmsh meshes hold for any mesh gmsh may make of the shape (it differs between machines):
each runs at three nearby mesh sizes (``NEARBY``).
"""
import numpy as np
import pytest

from fem_skin.muscle import fibers
from fem_skin.fem.mesh import SimMesh
from fem_skin.io.meshing import generate
from fem_skin.run.scene import SceneError, load_scene
from fem_skin.run.simulation import Simulation
from tests.support.scenes import ROLLERS, X_FIBERS, contraction, grid_mesh, make_scene, snh

E, NU = 1.0e4, 0.45
NEARBY = (0.9, 1.0, 1.1)      # gmsh mesh sizes, relative to each test's own h
BAR = grid_mesh([8, 3, 3], size=[1.0, 0.25, 0.25])


def scene(tmp_path, effects: dict, mesh=BAR, frames=1, name="muscle", **keys):
    """A scene of an SNH body (E, NU) on ``mesh`` with elasticity and ``effects``; other top-level
    tables (solver ...) in ``keys``."""
    return make_scene(tmp_path, {"name": name, "mesh": mesh, "materials": [snh(E, NU)],
                                 "time": {"frames": frames}, "effects": effects, **keys}, name)


def deformed(sim):
    return sim.mesh.X + sim.problem.u_blocks


def volume(sim):
    x = deformed(sim)[sim.mesh.cell_dofs[: sim.mesh.num_cells_owned]]
    v = np.linalg.det(x[:, 1:] - x[:, :1]) / 6.0
    return sim.mesh.comm.allreduce(float(v.sum()))


def extent(sim, axis):
    x = deformed(sim)[:, axis]
    return sim.mesh.comm.allreduce(float(x.max()), op=_max()) - sim.mesh.comm.allreduce(float(x.min()), op=_min())


def _max():
    from mpi4py import MPI
    return MPI.MAX


def _min():
    from mpi4py import MPI
    return MPI.MIN


def rest_energy(volume0):
    from forms import snh
    p = snh.parameters(E, NU, 3)
    return volume0 * p["mu"] ** 2 / (2 * p["lambda"])   # Ψ(I) = λ/2 (1 − α)², α = 1 + μ/λ


def test_free_bar_with_axial_fibers_shortens_to_one_minus_a_at_constant_volume(tmp_path):
    sim = Simulation(scene(tmp_path, {"activation": contraction(0.3), "attachments": ROLLERS}, frames=3))
    V0 = volume(sim)
    for frame in range(3):
        rec = sim.step(frame)
        a = 0.3 * (frame + 1) / 3                      # static frames: t = (frame + 1)/frames
        s = 1 - a
        assert abs(extent(sim, 0) / 1.0 - s) < 1e-8
        assert abs(extent(sim, 1) / 0.25 - s ** -0.5) < 1e-8
        assert abs(volume(sim) / V0 - 1) < 1e-8
        assert rec["activation_max"] == pytest.approx(a)
    # Stress-free: the energy is the rest energy of the passive model, nothing more.
    assert sim.problem.energy() == pytest.approx(rest_energy(V0), rel=1e-8)


def test_activation_without_lateral_expansion_shrinks_volume_to_one_minus_a(tmp_path):
    # Exact Newton: at F_e = diag(1/s, 1, 1) (J_e > α) SNH's Hessian has negative twist modes,
    # and clamping them to zero leaves the projected global matrix singular.
    sim = Simulation(scene(tmp_path, {"activation": {"fibers": X_FIBERS, "level": 0.3, "mode": "no_lateral"},
                                      "attachments": ROLLERS}, solver={"projected_newton": False}))
    V0 = volume(sim)
    sim.step(0)
    assert abs(extent(sim, 0) - 0.7) < 1e-8
    assert abs(extent(sim, 2) / 0.25 - 1.0) < 1e-8
    assert abs(volume(sim) / V0 - 0.7) < 1e-8


@pytest.mark.parametrize("scale", NEARBY)
def test_laplace_fibers_on_box_are_exactly_axial_and_flip_with_the_ends(scale):
    data = generate("box", dict(lx=1.0, ly=0.3, lz=0.2, h=0.1 * scale), "test")
    mesh = SimMesh(data)
    d = fibers.laplace_fibers(mesh, "x0", "x1")
    assert np.abs(d - [1.0, 0.0, 0.0]).max() < 1e-10
    _, g = fibers.laplace_potential(mesh, "x1", "x0")
    assert np.abs(g / np.linalg.norm(g, axis=1, keepdims=True) + [1.0, 0.0, 0.0]).max() < 1e-10


@pytest.mark.parametrize("scale", NEARBY)
def test_bipennate_sheet_gives_a_mirror_symmetric_chevron(scale):
    data = generate("bipennate", dict(length=1.0, width=0.4, height=0.2, h=0.05 * scale), "test")
    mesh = SimMesh(data)
    _, g = fibers.laplace_potential(mesh, "origin", "sheet")
    d = g / np.linalg.norm(g, axis=1, keepdims=True)
    c = mesh.X[mesh.cell_dofs].mean(axis=1)
    band = (c[:, 0] > 0.4) & (c[:, 0] < 0.6)
    neg = d[band & (c[:, 1] < 0)].mean(axis=0)
    pos = d[band & (c[:, 1] > 0)].mean(axis=0)
    # Toward the sheet (y = 0) from both sides and toward the insertion (+x): a chevron.
    assert neg[1] > 0.3 and pos[1] < -0.3 and neg[0] > 0.3 and pos[0] > 0.3
    assert np.allclose(neg * [1, -1, 1], pos, atol=0.05)
    angle = np.degrees(np.arctan2(abs(neg[1]), neg[0]))
    assert 35 < angle < 65, angle


def test_painted_directions_are_sign_agnostic_and_reproduce_a_uniform_field():
    data = generate("grid_box", dict(n=[6, 3, 3], size=[1.0, 0.5, 0.5]), "test")
    rng = np.random.default_rng(1)
    pos = rng.uniform([0, 0, 0], [1, 0.5, 0.5], (12, 3))
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    signs = rng.choice([-1.0, 1.0], 12)[:, None]
    d_mixed = fibers.interpolate_painted(data, pos, signs * axis, smoothing=3)
    d_plus = fibers.interpolate_painted(data, pos, np.tile(axis, (12, 1)), smoothing=3)
    assert np.allclose(d_mixed, d_plus, atol=1e-12)
    assert np.abs(np.abs(d_plus @ axis) - 1).max() < 1e-12
    # Two crossing families: each cell follows its nearer sample, up to the headless sign.
    pos2 = np.array([[0.1, 0.25, 0.25], [0.9, 0.25, 0.25]])
    d2 = fibers.interpolate_painted(data, pos2, np.array([[0, 0, 1.0], [0, 0, -1.0]]) * 1)
    assert np.abs(np.abs(d2[:, 2]) - 1).max() < 1e-12


def test_submesh_activation_leaves_far_cells_nearly_undeformed(tmp_path):
    sim = Simulation(scene(tmp_path, {"activation": {"fibers": X_FIBERS, "level": 0.3, "where": "x[0] > 0.7"},
                                      "attachments": ROLLERS}, mesh=grid_mesh([20, 3, 3], size=[1.0, 0.15, 0.15])))
    sim.step(0)
    xc = deformed(sim)[sim.mesh.cell_dofs]
    X = sim.mesh.X[sim.mesh.cell_dofs]
    F = np.transpose(xc[:, 1:] - xc[:, :1], (0, 2, 1)) @ np.linalg.inv(np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1)))
    strain = np.linalg.norm(np.transpose(F, (0, 2, 1)) @ F - np.eye(3), axis=(1, 2))
    c = X.mean(axis=1)
    far, near, active = c[:, 0] < 0.3, (c[:, 0] > 0.55) & (c[:, 0] < 0.7), c[:, 0] > 0.85
    # Saint-Venant: the mismatch at the activation front decays within a few bar widths.
    assert strain[far].max() < 0.02 * strain[active].mean()
    assert strain[far].max() < 0.2 * strain[near].max()
    assert np.median(F[active][:, 0, 0]) == pytest.approx(0.7, abs=0.02)


def test_scene_without_activation_builds_no_activation_term(tmp_path):
    sim = Simulation(scene(tmp_path, {"attachments": ROLLERS}))
    assert sim.ctx.rest_maps == []
    assert "activation" not in sim.effects
    assert not any(f.name in ("activation", "fiber") for f in sim.output_fields())


@pytest.mark.parametrize("scale", NEARBY)
def test_activation_per_region_sets_only_that_region(tmp_path, scale):
    sim = Simulation(scene(tmp_path, {"activation": {"fibers": {"source": "laplace"}, "level": 0.2,
                                                     "regions": {"belly": 1.0}},
                                      "attachments": [{"group": "origin"}]},
                           mesh={"generator": "bicep", "params": {"h": 0.05 * scale}}))
    term = sim.effects["activation"]
    belly = sim.mesh.cell_tags == sim.mesh.names["belly"]
    from fem_skin.fem import compat
    a = term.a.x.array[compat.cell_dofs(term.a.function_space)[:, 0]]
    assert np.all(a[belly] == pytest.approx(0.2)) and np.all(a[~belly] == 0)
    assert np.min(term.d_local[:, 0]) > 0.5          # fusiform: origin → insertion along +x


@pytest.mark.parametrize("activation, message", [
    ({"fibers": X_FIBERS, "level": 1.0}, "must lie in"),
    ({"fibers": {"source": "axis"}, "level": 0.2}, "needs 'fibers.axis'"),
    ({"fibers": X_FIBERS}, "exactly one of 'level'"),
    ({"fibers": X_FIBERS, "curve": [[0.0, 0.0], [1.0, 1.2]]}, "[0, 1)"),
])
def test_activation_schema_errors_name_the_key(tmp_path, activation, message):
    with pytest.raises(SceneError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        load_scene(scene(tmp_path, {"activation": activation}))
