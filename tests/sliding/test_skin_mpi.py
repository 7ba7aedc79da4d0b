"""The skin on 2 MPI ranks equals the serial run, anchor for anchor (issue 8 part 4): the anchor
update must not depend on the partition, although the solves differ in round-off (parallel sums).

Three scenes: the raccoon demo scene at a reduced size (a moving, folding, self-intersecting
surface), a sheet that starts flat and still and then folds, where every frame-0 skin offset
is normal to the surface and fold-line vertices touch faces at an angle, and the held-out LBS limb
(scenes/lbs_limb.toml, issue 17 §2) at full size with its default solver."""
import shutil

import numpy as np
import pytest

from tests.support.mpi import mpirun, serial_run
from tests.support.paths import SUPPORT

CASE = SUPPORT / "skin_scene_mpi_case.py"


def run_both(tmp_path, kind, size, frames):
    serial, parallel = tmp_path / "serial.npz", tmp_path / "parallel.npz"
    r1 = serial_run(str(CASE), str(serial), kind, str(size), str(frames), timeout=600)
    assert r1.returncode == 0, r1.stderr[-3000:]
    r2 = mpirun(2, str(CASE), str(parallel), kind, str(size), str(frames))
    assert r2.returncode == 0, r2.stderr[-3000:]
    return np.load(serial), np.load(parallel)


def assert_same_run(a, b, frames):
    assert len(a["energy"]) == frames
    rel = np.abs(a["energy"] - b["energy"]) / np.abs(a["energy"])
    assert rel.max() < 1e-8, rel
    for key in ("va_face", "fa_face"):        # anchors in input order, every frame
        differ = (a[key] != b[key]).sum(axis=1)
        assert not differ.any(), f"{key}: anchors on other faces per frame {differ.tolist()}"
    for key in ("va_bary", "fa_bary"):
        assert np.abs(a[key] - b[key]).max() < 1e-8, key
    for key in ("faces_crossed", "crease_stops"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_raccoon_two_ranks_equal_serial(tmp_path):
    a, b = run_both(tmp_path, "raccoon", 3000, 6)
    assert_same_run(a, b, 6)
    assert a["faces_crossed"][1:].min() > 100          # the anchors really walk
    assert (a["va_face"][-1] != a["va_face"][0]).mean() > 0.5


@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_still_then_folding_sheet_two_ranks_equal_serial(tmp_path):
    a, b = run_both(tmp_path, "folded", 16, 6)
    assert_same_run(a, b, 6)
    assert a["faces_crossed"][0] == 0 and a["faces_crossed"][2:].min() > 10   # still, then sliding


@pytest.mark.mpi
@pytest.mark.heavy
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_lbs_limb_two_ranks_with_the_default_solver_agree_with_serial(tmp_path):
    """Issue 17 §2 on a scene nothing was tuned on: the linear-blend-skinned limb (19k triangles,
    12 frames, knee 160 and ankle 150 degrees, twist 120, self-intersecting joints) with the
    default linear solver (GMRES + ILU, which follows the partition): in every frame the energy
    agrees to 1e-6 and every vertex and face anchor to 1e-3 h. Without the skin's length
    requirement on the solver's update rule frame 11 stopped 1.4e-3 h apart (measured)."""
    a, b = run_both(tmp_path, "lbs", 19000, 12)
    assert len(a["energy"]) == len(b["energy"]) == 12
    rel = np.abs(a["energy"] - b["energy"]) / np.abs(a["energy"])
    assert rel.max() < 1e-6, rel
    h = a["h"][0]
    for key in ("va_point", "fa_point"):
        apart = np.linalg.norm(a[key] - b[key], axis=2).max(axis=1) / h
        assert apart.max() < 1e-3, f"{key}: anchors apart per frame (h) {apart.tolist()}"
    # the scene is hard: the anchors walk far, stop at creases, and the skin relaxes and inverts
    assert a["faces_crossed"][1:].min() > 5000 and a["crease_stops"].sum() > 50
    assert a["relaxed_vertices"].max() > 20
