"""Newton's first iterate for backward Euler (``[effects.inertia] predictor``): each predictor
starts elsewhere but converges to the same discrete free fall; quadratic extrapolation is exact
on it (the BE free-fall trajectory x_n = x_0 + h² g n(n+1)/2 is quadratic in n), so once three
states exist Newton starts at the solution."""
import numpy as np
import pytest

from fem_skin.run.scene import SceneError, load_scene
from fem_skin.run.simulation import Simulation


def fall(scene_file, predictor):
    return scene_file({
        "name": "fall",
        "mesh": {"generator": "grid_box", "params": {"n": [2, 2, 2]}},
        "materials": [{"model": "snh", "youngs_modulus": 50.0, "poisson_ratio": 0.3, "density": 3.0}],
        "time": {"mode": "dynamic", "frames": 5, "dt": 0.1, "substeps": 1},
        "effects": {"inertia": {"mass": "lumped", "predictor": predictor},
                    "gravity": {"g": [0.0, 0.0, -9.81]}},
    }, name="fall")


# Miss of the first iterate against the next state x_{n+1}, in units of h² g, after frame n.
MISS = {"inertial": lambda n: 1.0, "previous": lambda n: n + 1.0, "extrapolate": lambda n: 0.0}


@pytest.mark.parametrize("predictor", sorted(MISS))
def test_every_predictor_reaches_the_backward_euler_free_fall_from_its_closed_form_start(scene_file, predictor):
    sim = Simulation(load_scene(fall(scene_file, predictor)))
    h2g = -9.81 * 0.01
    x = lambda n: h2g * n * (n + 1) / 2        # noqa: E731  (BE free fall, frame n−1 ends at step n)
    for res in sim.frames():
        assert res.ok, res.failure
        n = res.frame + 1
        np.testing.assert_allclose(sim.problem.u_blocks[:, 2], x(n), rtol=1e-9)
        if n >= 2:                           # v_{n−1} exists (the first solve starts from rest)
            sim.effects["inertia"].before_solve(None)
            start = sim.problem.u_blocks[:, 2]
            np.testing.assert_allclose(start - x(n + 1), -MISS[predictor](n) * h2g, atol=1e-9)
            sim.problem.u.x.array[:] = 0.0    # the next frame's own before_solve sets it again


def test_surface_predictor_needs_a_driving_effect(scene_file):
    with pytest.raises(SceneError, match=r"effects\.inertia\.predictor"):
        Simulation(load_scene(fall(scene_file, "surface")))
