"""A converged frame that is no answer fails, naming what is wrong (issue 17: a box compressed to
zero length ended 'complete' with every tet at J = 0 and NaN von Mises): a non-finite
displacement or collapsed tets (Simulation.check_state), and any non-finite field a frame would
write (the durable run)."""
import json

import numpy as np
import pytest

from fem_skin.cli import main
from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import COLLAPSED_J, Simulation
from tests.support.scenes import make_scene

# Every vertex of a one-cell box is on x = 0 or x = 1 and fully prescribed: the map is affine,
# J = 1 − d in all six tets exactly.
def _clamped(d, model):
    return {"name": "clamped", "mesh": {"generator": "grid_box", "params": {"n": [1, 1, 1]}},
            "materials": [{"model": model, "youngs_modulus": 10.0, "poisson_ratio": 0.3}],
            "output": {"png_frames": []},
            "effects": {"attachments": [{"where": "x[0] < 1e-9"},
                                        {"where": "x[0] > 1 - 1e-9",
                                         "displacement": [f"-{d!r} * t", "0", "0"]}]}}


def _scene(tmp_path, d, model="snh"):
    return make_scene(tmp_path, _clamped(d, model), "clamped")


@pytest.mark.parametrize("J", [0.0, 1e-12, 0.5 * COLLAPSED_J, -0.5 * COLLAPSED_J])
@pytest.mark.parametrize("model", ["snh", "stvk", "corotated"])
def test_collapsed_tets_fail_the_frame_naming_them(tmp_path, J, model):
    sim = Simulation(load_scene(_scene(tmp_path, 1.0 - J, model)))
    res = next(sim.frames())
    assert not res.ok and res.failure["reason"] == "COLLAPSED_CELLS"
    assert "6 tets collapsed" in res.failure["message"] and "elements 0, 1, 2, 3, 4 (and 1 more)" in res.failure["message"]


@pytest.mark.parametrize("J", [2 * COLLAPSED_J, 1e-6, 0.3, -0.5])
def test_thin_or_inverted_but_not_collapsed_tets_are_answers(tmp_path, J):
    """Inversion-safe models represent inverted states (J = -0.5); only |J| <= COLLAPSED_J fails."""
    sim = Simulation(load_scene(_scene(tmp_path, 1.0 - J)))
    res = next(sim.frames())
    assert res.ok, res.failure
    jf = sim.effects["elasticity"].fields["J"].x.array
    assert np.allclose(jf, J, rtol=1e-9, atol=1e-15)


def test_the_command_line_run_fails_instead_of_completing_with_nan(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(_scene(tmp_path, 1.0)), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fem-skin: error: ") and "collapsed" in err and err.count("\n") == 1
    stats = json.loads((out / "stats.json").read_text())
    assert stats["status"] == "failed" and stats["failure"]["reason"] == "COLLAPSED_CELLS"
    assert stats["frames_completed"] == 0 and not (out / "frames" / "0000.h5").exists()


def test_a_non_finite_field_fails_the_frame_even_where_no_other_check_caught_it(tmp_path, capsys,
                                                                                 monkeypatch):
    """With the collapse check switched off, von Mises at J = 0 is 0/0: the durable run refuses
    to write the frame, naming the field and its elements."""
    monkeypatch.setattr(Simulation, "check_state", lambda self, frame: None)
    out = tmp_path / "out"
    assert main(["run", str(_scene(tmp_path, 1.0)), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "field 'von_mises' is not finite at 6 elements" in err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["status"] == "failed" and stats["failure"]["reason"] == "NON_FINITE_FIELD"
    assert stats["frames_completed"] == 0 and stats["frames"] == []


def test_a_non_finite_displacement_fails_the_frame(tmp_path, monkeypatch):
    sim = Simulation(load_scene(_scene(tmp_path, 0.5)))
    real = sim.solver.solve

    def solve(**kw):
        st = real(**kw)
        sim.problem.u.x.array[3] = np.nan
        return st
    monkeypatch.setattr(sim.solver, "solve", solve)
    res = next(sim.frames())
    assert not res.ok and res.failure["reason"] == "NON_FINITE"
