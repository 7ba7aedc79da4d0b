"""The same problem on 2 MPI ranks equals the serial result (distributed mesh, PETSc MUMPS)."""
import shutil
import subprocess
import sys

import numpy as np
import pytest
from tests.support.mpi import mpirun
from tests.support.paths import ROOT, SUPPORT

SCENE = """
name = "mpi"
[mesh]
generator = "grid_box"
params = { n = [6, 3, 3], size = [2.0, 1.0, 1.0] }
[[materials]]
model = "snh"
youngs_modulus = 100.0
poisson_ratio = 0.4
density = 2.0
[solver]
rtol = 1e-12
atol = 1e-12
[time]
mode = "dynamic"
frames = 3
dt = 0.05
[effects.elasticity]
[effects.inertia]
[effects.gravity]
[[effects.attachments]]
where = "x[0] < 1e-9"
[[effects.attachments]]
where = "x[0] > 2 - 1e-9"
components = [0]
displacement = ["2.0 * t"]
"""


@pytest.mark.mpi
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_two_ranks_equal_serial(tmp_path):
    scene = tmp_path / "mpi.toml"
    scene.write_text(SCENE)
    serial, parallel = tmp_path / "serial.npy", tmp_path / "parallel.npy"
    r1 = subprocess.run([sys.executable, str(SUPPORT / "mpi_scene_runner.py"), str(scene), str(serial)],
                        capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r1.returncode == 0, r1.stderr[-2000:]
    r2 = mpirun(2, str(SUPPORT / "mpi_scene_runner.py"), str(scene), str(parallel))
    assert r2.returncode == 0, r2.stderr[-2000:]
    a, b = np.load(serial), np.load(parallel)
    assert a.shape == b.shape and np.abs(a).max() > 0.01
    assert np.abs(a - b).max() < 1e-8
