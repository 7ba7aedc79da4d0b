"""Backward Euler incremental potential: exact discrete free fall, and mass totals."""
import numpy as np
import pytest

from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation


def fall_scene(scene_file, mass, substeps):
    return scene_file({
        "name": "fall",
        "mesh": {"generator": "grid_box", "params": {"n": [2, 2, 2]}},
        "materials": [{"model": "snh", "youngs_modulus": 50.0, "poisson_ratio": 0.3, "density": 3.0}],
        "time": {"mode": "dynamic", "frames": 6, "dt": 0.1, "substeps": substeps},
        "effects": {"inertia": {"mass": mass}, "gravity": {"g": [0.0, 0.0, -9.81]}},
    }, name="fall")


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
@pytest.mark.parametrize("substeps", [1, 2])
def test_free_fall_matches_backward_euler_recursion(scene_file, mass, substeps):
    """A free body under uniform gravity stays undeformed, and backward Euler gives
    v_n = n h g, x_n = x_0 + h² g n(n+1)/2 exactly."""
    sim = Simulation(load_scene(fall_scene(scene_file, mass, substeps)))
    h = 0.1 / substeps
    for res in sim.frames():
        assert res.ok, res.failure
        n = (res.frame + 1) * substeps
        U = sim.problem.u_blocks
        assert np.allclose(U[:, :2], 0.0, atol=1e-10)
        assert np.allclose(U[:, 2], -9.81 * h * h * n * (n + 1) / 2, rtol=1e-9)
    assert len(sim.stats) == 6
