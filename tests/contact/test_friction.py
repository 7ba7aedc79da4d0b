"""IPC friction (scenes/friction_slab.toml): a soft block pressed onto a rigid ground box and
dragged by its top face. Coulomb's law is the oracle: a drag whose shear needs less than μN
sticks, a longer one slides with the tangential contact force μN (lagged: N of the solve's start)."""
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ipctk")

from fem_skin.run.scene import load_scene  # noqa: E402
from fem_skin.run.simulation import Simulation  # noqa: E402
from tests.support.paths import SCENES

SCENE = SCENES / "friction_slab.toml"
MU = 0.3


def drag(total: float):
    """Frames 0, 1 press the top 0.01 down; frames 2, 3 drag it to total / 2, total along x."""
    top = {"where": "x[2] > 0.103 - 1e-9",
           "displacement": [f"{total} * maximum(0, 4 * t - 2) / 2", "0", "-0.01"]}
    sim = Simulation(load_scene(SCENE, {"effects": {"attachments": [top]}}))
    c = sim.effects["contact"]
    bottom = np.isclose(sim.mesh.X[:, 2], 0.003)
    rows, before = [], sim.problem.u_blocks.copy()
    for res in sim.frames():
        assert res.ok, res.failure
        u = sim.problem.u_blocks
        f = c.force.x.array.reshape(-1, 3).sum(axis=0)     # on the block, from the ground
        rows.append({"force": f, "slip": u[bottom, 0] - before[bottom, 0],
                     "intersecting": res.record["contact"]["intersecting"]})
        before = u.copy()
    return rows, c.term.friction_eps


def test_block_dragged_beyond_mu_n_slides_with_tangential_force_mu_n():
    """Drag 0.05 a frame (shear stiffness G A / H ≈ 6,000: a stuck block would need ~300 ≫ μN ≈
    67): every bottom vertex slides by hundreds of ε, and the tangential force is μ times the
    normal force the friction was lagged at (the previous frame's) to 1 %, and μ times the frame's
    own normal force to 5 %."""
    rows, eps = drag(0.1)
    for k in (2, 3):
        f, n_lag = rows[k]["force"], rows[k - 1]["force"][2]
        assert n_lag > 100.0
        assert np.all(rows[k]["slip"] > 100 * eps)
        assert -f[0] == pytest.approx(MU * n_lag, rel=0.01)
        assert -f[0] / f[2] == pytest.approx(MU, rel=0.05)
        assert abs(f[1]) < 0.01 * f[2]
    assert not any(r["intersecting"] for r in rows)


def test_block_dragged_below_mu_n_sticks():
    """Drag 0.002 a frame (shear ≈ 12 and 24 < μN ≈ 67): the bottom sticks. Its median slip is
    below ε and its mean slip below 5 % of the drag; only the edge vertices, where the pressed
    block's Poisson shear peaks against little pressure, creep by a few ε."""
    rows, eps = drag(0.004)
    for k in (2, 3):
        f, slip = rows[k]["force"], rows[k]["slip"]
        assert np.median(np.abs(slip)) < eps
        assert abs(slip.mean()) < 0.05 * 0.002
        assert 0.0 < -f[0] < 0.5 * MU * f[2]
    assert not any(r["intersecting"] for r in rows)
