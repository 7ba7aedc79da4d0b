"""The same problem on 2 MPI ranks equals the serial result (distributed mesh, PETSc MUMPS)."""
import shutil

import numpy as np
import pytest
from tests.support.mpi import mpirun, serial_run
from tests.support.paths import SUPPORT
from tests.support.scenes import grid_mesh, snh, stretch

# A bar swinging under gravity while one end is held and the other pulled along x.
SCENE = {"name": "mpi", "mesh": grid_mesh([6, 3, 3], size=[2.0, 1.0, 1.0]),
         "materials": [snh(100.0, 0.4, density=2.0)], "solver": {"rtol": 1e-12, "atol": 1e-12},
         "time": {"mode": "dynamic", "frames": 3, "dt": 0.05},
         "effects": {"inertia": {}, "gravity": {}, "attachments": stretch("2.0 * t", length=2)}}


@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_two_ranks_equal_serial(tmp_path, scene_file):
    scene = scene_file(SCENE, "mpi")
    serial, parallel = tmp_path / "serial.npy", tmp_path / "parallel.npy"
    r1 = serial_run(str(SUPPORT / "mpi_scene_runner.py"), str(scene), str(serial))
    assert r1.returncode == 0, r1.stderr[-2000:]
    r2 = mpirun(2, str(SUPPORT / "mpi_scene_runner.py"), str(scene), str(parallel))
    assert r2.returncode == 0, r2.stderr[-2000:]
    a, b = np.load(serial), np.load(parallel)
    assert a.shape == b.shape and np.abs(a).max() > 0.01
    assert np.abs(a - b).max() < 1e-8
