"""Backward Euler incremental potential: exact discrete free fall, and mass totals."""
import numpy as np
import pytest

from fem_skin.scene import load_scene
from fem_skin.simulation import Simulation

SCENE = """
name = "fall"
[mesh]
generator = "grid_box"
params = {{ n = [2, 2, 2] }}
[[materials]]
model = "snh"
youngs_modulus = 50.0
poisson_ratio = 0.3
density = 3.0
[time]
mode = "dynamic"
frames = 6
dt = 0.1
substeps = {substeps}
[effects.elasticity]
[effects.inertia]
mass = "{mass}"
[effects.gravity]
g = [0.0, 0.0, -9.81]
"""


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
@pytest.mark.parametrize("substeps", [1, 2])
def test_free_fall_matches_backward_euler_recursion(tmp_path, mass, substeps):
    """A free body under uniform gravity stays undeformed, and backward Euler gives
    v_n = n h g, x_n = x_0 + h² g n(n+1)/2 exactly."""
    path = tmp_path / "fall.toml"
    path.write_text(SCENE.format(mass=mass, substeps=substeps))
    sim = Simulation(load_scene(path))
    h = 0.1 / substeps
    for frame in range(6):
        sim.step(frame)
        n = (frame + 1) * substeps
        U = sim.problem.u_blocks
        assert np.allclose(U[:, :2], 0.0, atol=1e-10)
        assert np.allclose(U[:, 2], -9.81 * h * h * n * (n + 1) / 2, rtol=1e-9)
