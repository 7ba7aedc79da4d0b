"""Contact on 2 MPI ranks equals the serial run (contact.md §10): every rank gathers the whole
collision surface, takes the same decisions (CCD step, κ, the bones' motion) and adds its owned
rows only. The child script (tests/support/contact_mpi_case.py) also checks that both ranks hold
the same contact state after every frame."""
import json
import shutil

import numpy as np
import pytest
from fem_skin.fem.mesh import grid_box
from tests.support.mpi import mpirun, serial_run
from tests.support.paths import SUPPORT
from tests.support.scenes import NO_FILES, edited, grid_mesh, snh, two_box_mesh

pytest.importorskip("ipctk")
pytestmark = [pytest.mark.mpi,
              pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")]

# A slab held on its top face, a box piston 0.005 below it (within d̂ from the start) pushing up
# 0.06 over three frames, and a capsule 0.1 off its +x side (out of reach: the solve moves it on
# freely first) pushing 0.05 into that side. The contact patches straddle the partition.
PISTON = {"name": "piston", "mesh": grid_mesh([8, 8, 3], size=[1.0, 1.0, 0.3]),
          "materials": [snh(1.0e4, 0.3)], "solver": {"max_iterations": 100, "rtol": 1e-11},
          "time": {"frames": 3}, "output": NO_FILES,
          "effects": {"attachments": [{"where": "x[2] > 0.3 - 1e-9"}],
                      "contact": {"dhat": 0.01, "bones": [
                          {"name": "piston", "box": {"size": [0.5, 0.5, 0.2], "center": [0.5, 0.5, -0.105]},
                           "motion": {"translation": ["0", "0", "0.06 * t"]}},
                          {"name": "side", "capsule": {"length": 0.4, "radius": 0.05, "h": 0.02,
                                                       "center": [1.15, 0.5, 0.15], "axis": [0, 1, 0]},
                           "motion": {"translation": ["-0.15 * t", "0", "0"]}}]}}}

# Both solve to rtol = 1e-11, so that the converged states pin 1e-8 whatever path Newton took.

# Self-contact of the flesh surface, no bone: an upper box pressed 0.03 onto a lower one (one
# mesh, two bodies 0.005 apart). (A slab folded shut onto itself is no case for this: its tight
# fold has several equilibria, and which one Newton lands on follows its path.)
BOXES = {"name": "boxes", "mesh": {"file": "boxes.vtu"}, "materials": [snh(1.0e5, 0.3)],
         "solver": {"rtol": 1e-11}, "time": {"frames": 2}, "output": NO_FILES,
         "effects": {"attachments": [{"where": "x[2] < 1e-9"},
                                     {"where": "x[2] > 1.005 - 1e-9", "displacement": ["0", "0", "-0.03 * t"]}],
                     "contact": {"dhat": 0.01, "self_collision": True}}}

# Record entries compared with serial to 1e-8. The rest follow the Newton path: the CCD bound is
# TightInclusion's dyadic time of impact, which round-off (GAMG's iterates, the partition, which
# dolfinx's partitioner varies from run to run) can move by its tolerance, and with it the
# iterates after it; the solution they converge to is the same. The child checks that the ranks
# of one run agree on every entry, bit for bit.
PATH = ("ccd_step_min", "ccd_calls", "bone_iterations", "inversion_step_min", "inversion_refused")
TIMES = ("ccd_s", "ccd_share", "time_s", "time_share")
# On a grid several vertices tie for the closest distance; round-off picks one.
TIES = ("closest_vertex",)


def runs(tmp_path, scene_file, scene):
    """(serial, 2 ranks) records of tests/support/contact_mpi_case.py."""
    path = scene_file(scene, scene["name"])
    out = {}
    for n in (1, 2):
        npz = tmp_path / f"{n}.npz"
        args = (str(SUPPORT / "contact_mpi_case.py"), str(path), str(npz))
        r = serial_run(*args, timeout=900) if n == 1 else mpirun(n, *args, timeout=900)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        out[n] = np.load(npz)
    return out[1], out[2]


def assert_equal_runs(a, b):
    """Energies (relative), displacements (relative to the largest) and the contact record to
    1e-8, counts exactly; the collision surfaces bit for bit."""
    for k in ("surface_ids", "surface_faces", "surface_rest"):
        assert np.array_equal(a[k], b[k]), k
    e1, e2 = a["energy"], b["energy"]
    assert len(e1) == len(e2)
    assert np.all(np.abs(e1 - e2) <= 1e-8 * np.abs(e1))
    u1, u2 = a["u"], b["u"]
    assert np.abs(u1).max() > 0.01
    assert np.abs(u1 - u2).max() <= 1e-8 * np.abs(u1).max()
    for r1, r2 in zip(map(json.loads, a["contact"]), map(json.loads, b["contact"])):
        assert r1.keys() == r2.keys()
        for k, v in r1.items():
            if k in PATH + TIMES + TIES:
                continue
            w = r2[k]
            if isinstance(v, float) and isinstance(w, float):
                assert w == pytest.approx(v, rel=1e-8, abs=1e-300), k
            else:
                assert v == w, k


def test_bones_pushing_into_a_box_two_ranks_equal_serial(tmp_path, scene_file):
    a, b = runs(tmp_path, scene_file, PISTON)
    assert_equal_runs(a, b)
    rec = [json.loads(r) for r in a["contact"]]
    # the case tests what it is about: both bones pushing (the +x face pushed in by the capsule
    # by nearly its 0.05), CCD cutting steps
    assert all(r["active_pairs"] > 0 for r in rec)
    X = grid_box((8, 8, 3), (1.0, 1.0, 0.3)).points
    assert a["u"][-1][np.isclose(X[:, 0], 1.0), 0].min() < -0.04
    assert min(r["ccd_step_min"] for r in rec) < 1.0
    assert rec[-1]["min_distance"] > 0 and rec[-1]["inverted_tets"] == 0


def test_self_contact_two_ranks_equal_serial(tmp_path, scene_file):
    two_box_mesh(tmp_path / "boxes.vtu", 0.005)
    a, b = runs(tmp_path, scene_file, BOXES)
    assert_equal_runs(a, b)
    rec = [json.loads(r) for r in a["contact"]]
    assert rec[-1]["active_pairs"] > 0 and rec[-1]["intersecting_pairs"] == 0


def test_cli_runs_contact_on_two_ranks(tmp_path, scene_file):
    """`mpirun -n 2 fem-skin run` on a contact scene runs (it was refused): exit 0, no
    traceback, and stats.json written once with every frame's contact record."""
    path = scene_file(edited(PISTON, {"time.frames": 1}), "piston")
    out = tmp_path / "out"
    r = mpirun(2, "-m", "fem_skin", "run", str(path), "--out", str(out), "--quiet", timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and "one rank" not in r.stderr
    stats = json.loads((out / "stats.json").read_text())
    assert stats["ranks"] == 2 and stats["status"] == "complete"
    assert len(stats["frames"]) == 1 and stats["frames"][0]["contact"]["active_pairs"] > 0
