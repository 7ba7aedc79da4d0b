"""A run repeats itself bit for bit: the same scene simulated twice in one process gives the same
displacements and energies in every frame. Debian 13's PETSc 3.22 broke this (its GEMV kernels for
GMRES's orthogonalisation gave the same solve of the same system different last bits from one KSP
to the next: fem_skin.fem.compat.deterministic_vector_kernels); --resume and the straight-run
comparisons of the suite rest on it."""
import numpy as np
import pytest

from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation
from tests.support.paths import ROOT
from tests.support.scenes import SWINGING_BOX, make_scene

# The raccoon skin of tests/run/test_durable.py (GMRES + ILU(1)), 4 of its 12 frames.
RACCOON_SKIN = {"mesh": {"params": {"n_triangles": 400, "nframes": 12}}, "time": {"frames": 4},
                "output": {"png_frames": []}}


def _frames(scene):
    """(u after each frame, energy records) of a fresh Simulation of ``scene``."""
    sim = Simulation(scene)
    us, energies = [], []
    for res in sim.frames():
        assert res.ok, res.failure
        us.append(sim.problem.u.x.array.copy())
        energies.append(res.record["energy"])
    return us, energies


def _assert_bit_identical(scene):
    (u1, e1), (u2, e2) = _frames(scene), _frames(scene)
    assert len(u1) == len(u2) > 0
    for f, (a, b) in enumerate(zip(u1, u2)):
        assert np.array_equal(a, b), (f, np.abs(a - b).max())
    assert e1 == e2


def test_the_raccoon_skin_run_twice_in_one_process_is_bit_identical():
    _assert_bit_identical(load_scene(ROOT / "scenes" / "raccoon.toml", RACCOON_SKIN))


def test_a_dynamic_box_on_cg_gamg_run_twice_in_one_process_is_bit_identical(tmp_path):
    scene = make_scene(tmp_path, {**SWINGING_BOX, "time": {**SWINGING_BOX.get("time", {}), "frames": 3},
                                  "solver": {"linear_solver": "cg-gamg"}})
    _assert_bit_identical(load_scene(scene))
