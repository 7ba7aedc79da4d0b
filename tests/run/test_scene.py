"""Scenes: bad input is refused before any work with a message naming file and key; a run writes
XDMF, stats.json and PNGs; a failed run records its failure (tests/run/test_durable.py: kill/resume)."""
import json

import pytest

from fem_skin.cli import main
from fem_skin.run.scene import SceneError, load_scene
from fem_skin.run.simulation import Simulation
from tests.support.scenes import edited, grid_mesh, snh, stretch

# A bar 2 cells long stretched by 0.2 over 2 frames.
GOOD = {"name": "t", "mesh": grid_mesh([2, 1, 1]), "materials": [snh(10.0)], "time": {"frames": 2},
        "effects": {"attachments": stretch("0.2 * t")}}


@pytest.mark.parametrize("changes,message", [
    ({"materials[0].poisson_ratio": 0.5}, r"materials\[0\]\.poisson_ratio.*\(-1, 0.5\)"),
    ({"materials[0].youngs_modulus": -1.0}, r"materials\[0\]\.youngs_modulus"),
    ({"time.dt": 0.0}, r"'time\.dt': must lie in \(0"),
    ({"time.frmes": 3}, r"unknown key 'time\.frmes'"),
    ({"time.frames": "two"}, r"'time\.frames': expected an integer"),
    ({"materials[0].model": "snhh"}, r"materials\[0\]\.model.*must be one of"),
    ({"mesh.generator": None, "mesh.file": "missing.msh"}, r"mesh\.file.*missing\.msh does not exist"),
    ({"effects.attachments[0].where": "x[0] <"}, r"attachments\[0\]\.where.*cannot parse"),
    ({"effects.gravty": {}}, r"unknown key 'effects\.gravty'"),
    ({"time.mode": "dynamic"}, r"needs \[effects\.inertia\]"),
])
def test_bad_scene_is_refused_naming_file_and_key(scene_file, changes, message):
    path = scene_file(edited(GOOD, changes))
    with pytest.raises(SceneError, match=message) as err:
        load_scene(path)
    assert str(path) in str(err.value)


def test_missing_scene_file_is_reported(tmp_path):
    with pytest.raises(SceneError, match="does not exist"):
        load_scene(tmp_path / "nope.toml")


def test_scene_run_writes_xdmf_stats_and_pngs(tmp_path, scene_file):
    path = scene_file(GOOD)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    names = sorted(f.name for f in out.iterdir())
    assert names == ["frames", "stats.json", "t.h5", "t.xdmf", "t_frame0000.png", "t_frame0001.png"]
    stats = json.loads((out / "stats.json").read_text())["frames"]
    assert [s["frame"] for s in stats] == [0, 1]
    for s in stats:
        assert s["converged"] and s["newton_iterations"] >= 1 and s["residual"] < 1e-6
        assert {"assembly", "linear_solve", "total"} <= set(s["time"])
        assert s["time"]["total"] >= s["time"]["assembly"] >= 0


def test_failed_run_records_the_failure_and_exits_nonzero(tmp_path, scene_file, capsys):
    path = scene_file({**GOOD, "solver": {"max_iterations": 1}})
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "frame 0" in err and "did not converge" in err and "residual history" in err
    assert str(path) in err                                   # the solver error names the scene
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames_completed"] == 0 and stats["frames"] == []
    assert stats["failure"]["frame"] == 0 and stats["failure"]["reason"] == "DIVERGED_MAX_IT"
    assert not any(p.name.startswith(".partial") for p in out.iterdir())


def test_cli_refuses_bad_scene_before_work(tmp_path, scene_file, capsys):
    path = scene_file(edited(GOOD, {"materials[0].poisson_ratio": 0.7}))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    assert "materials[0].poisson_ratio" in capsys.readouterr().err
    assert not out.exists()


def test_only_named_effects_are_built(scene_file):
    sim = Simulation(load_scene(scene_file(GOOD)))
    assert set(sim.problem.energies) == {"elasticity"}
    dyn = edited(GOOD, {"time.mode": "dynamic", "time.dt": 0.01, "effects.inertia": {}, "effects.gravity": {}})
    sim = Simulation(load_scene(scene_file(dyn, "dyn")))
    assert set(sim.problem.energies) == {"elasticity", "inertia", "gravity"}
