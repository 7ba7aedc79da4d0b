"""Scenes: bad input is refused before any work with a message naming file and key; a run writes
XDMF, stats.json and PNGs; a failed run records its failure (tests/run/test_durable.py: kill/resume)."""
import json
import time
from pathlib import Path

import numpy as np
import pytest

from fem_skin.cli import main
from fem_skin.run.scene import SceneError, load_scene
from fem_skin.run.simulation import Simulation
from tests.support.paths import ROOT
from tests.support.scenes import PULLED_BAR, edited, make_scene, with_effects

GOOD = PULLED_BAR


def _write(tmp_path, scene, name="scene"):
    return make_scene(tmp_path, scene, name)


@pytest.mark.parametrize("scene,message", [
    (edited(GOOD, {"materials[0].poisson_ratio": 0.5}), r"materials\[0\]\.poisson_ratio.*\(-1, 0.5\)"),
    (edited(GOOD, {"materials[0].youngs_modulus": -1.0}), r"materials\[0\]\.youngs_modulus"),
    (edited(GOOD, {"time.dt": 0.0}), r"'time\.dt': must lie in \(0"),
    (edited(GOOD, {"time.frmes": 3}), r"unknown key 'time\.frmes'"),
    (edited(GOOD, {"time.frames": "two"}), r"'time\.frames': expected an integer"),
    (edited(GOOD, {"materials[0].model": "snhh"}), r"materials\[0\]\.model.*must be one of"),
    (edited(GOOD, {"mesh.generator": None, "mesh.file": "missing.msh"}), r"mesh\.file.*missing\.msh does not exist"),
    (edited(GOOD, {"effects.attachments[0].where": "x[0] <"}), r"attachments\[0\]\.where.*cannot parse"),
    (with_effects(GOOD, gravty={}), r"unknown key 'effects\.gravty'"),
    (edited(GOOD, {"time.mode": "dynamic"}), r"needs \[effects\.inertia\]"),
])
def test_bad_scene_is_refused_naming_file_and_key(tmp_path, scene, message):
    path = _write(tmp_path, scene)
    with pytest.raises(SceneError, match=message) as err:
        load_scene(path)
    assert str(path) in str(err.value)


def test_missing_scene_file_is_reported(tmp_path):
    with pytest.raises(SceneError, match="does not exist"):
        load_scene(tmp_path / "nope.toml")


def test_scene_run_writes_xdmf_stats_and_pngs(tmp_path):
    path = _write(tmp_path, GOOD)
    out = tmp_path / "out"
    started = time.perf_counter()
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    wall = time.perf_counter() - started
    names = sorted(f.name for f in out.iterdir())
    assert names == ["frames", "stats.json", "t.h5", "t.xdmf", "t_frame0000.png", "t_frame0001.png"]
    stats = json.loads((out / "stats.json").read_text())["frames"]
    assert [s["frame"] for s in stats] == [0, 1]
    for s in stats:
        assert s["converged"] and s["newton_iterations"] >= 1 and s["residual"] < 1e-6
        assert {"assembly", "linear_solve", "total"} <= set(s["time"])
        assert s["time"]["total"] >= s["time"]["assembly"] >= 0
    # bookkeeping, not a timing: the frames' times are durations inside the run (a clock reading
    # or a load parameter subtracted from one would exceed the run's wall time)
    assert sum(s["time"]["total"] for s in stats) <= wall


def test_stats_name_the_mesh_by_counts_and_a_hash_of_the_written_mesh(tmp_path):
    """gmsh may mesh a shape differently on another machine: stats.json says which mesh a run used.
    The hash is checked against the mesh file the run wrote (read back with h5py), and changes
    with one vertex moved by one ulp."""
    import hashlib
    import h5py
    path = _write(tmp_path, GOOD)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    mesh = json.loads((out / "stats.json").read_text())["build"]["mesh"]
    with h5py.File(out / "t.h5", "r") as h:
        points, cells = h["geometry"][()], h["topology"][()]
    assert (mesh["vertices"], mesh["cells"]) == (len(points), len(cells)) == (12, 12)
    digest = hashlib.sha256()
    for a, dtype in ((points, "<f8"), (cells, "<i8")):
        a = np.ascontiguousarray(a, dtype=dtype)
        digest.update(repr(a.shape).encode())
        digest.update(a.tobytes())
    assert mesh["sha256"] == digest.hexdigest()
    from fem_skin.fem.mesh import MeshData
    moved = points.copy()
    moved[5, 1] = np.nextafter(moved[5, 1], 2.0)
    assert MeshData(moved, cells, np.zeros(len(cells))).fingerprint() != mesh["sha256"]


def test_failed_run_records_the_failure_and_exits_nonzero(tmp_path, capsys):
    path = _write(tmp_path, edited(GOOD, {"solver.max_iterations": 1}))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "frame 0" in err and "did not converge" in err and "residual history" in err
    assert str(path) in err                                   # the solver error names the scene
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames_completed"] == 0 and stats["frames"] == []
    assert stats["failure"]["frame"] == 0 and stats["failure"]["reason"] == "DIVERGED_MAX_IT"
    assert not any(p.name.startswith(".partial") for p in out.iterdir())


def test_cli_refuses_bad_scene_before_work(tmp_path, capsys):
    path = _write(tmp_path, edited(GOOD, {"materials[0].poisson_ratio": 0.7}))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    assert "materials[0].poisson_ratio" in capsys.readouterr().err
    assert not out.exists()


def test_only_named_effects_are_built(tmp_path):
    sim = Simulation(load_scene(_write(tmp_path, GOOD)))
    assert set(sim.problem.energies) == {"elasticity"}
    dyn = edited(GOOD, {"time.mode": "dynamic", "time.dt": 0.01, "effects.inertia": {}, "effects.gravity": {}})
    sim = Simulation(load_scene(_write(tmp_path, dyn, "dyn")))
    assert set(sim.problem.energies) == {"elasticity", "inertia", "gravity"}


@pytest.mark.parametrize("path", sorted(p.name for p in (ROOT / "scenes").glob("*.toml")))
def test_every_shipped_scene_builds_its_mesh(path):
    """Each scene of scenes/ reads and its mesh is made (the generators' size checks included);
    the USD example needs the file its script writes first."""
    import tomllib
    from fem_skin.io.meshing import mesh_from_scene
    usd = tomllib.loads((ROOT / "scenes" / path).read_text()).get("mesh", {}).get("usd")
    if usd is not None and not (ROOT / "scenes" / usd).exists():
        pytest.skip("scenes/make_raccoon_usd.py writes this scene's USD file")
    assert len(mesh_from_scene(load_scene(ROOT / "scenes" / path)).cells) > 0
