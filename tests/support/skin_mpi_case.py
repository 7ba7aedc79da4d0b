"""Run a small skin scene and save the input-order displacement and vertex anchors (rank 0).

Used by tests/sliding/test_skin.py::test_skin_two_ranks_equal_serial under `mpirun -n 1` and `-n 2`
(tests.support.mpi.mpirun: the ranks find ``tests.support`` on PYTHONPATH).
"""
import sys
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.io.output import gather_input_order
from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation
from tests.support.scenes import NO_FILES, make_scene, snh

SCENE = {"name": "skin_mpi",
         "mesh": {"generator": "folded_sheet", "params": {"n": 6, "angles": [180.0, 170.0, 160.0, 150.0]}},
         "materials": [snh(100.0, density=0.1)],
         "solver": {"rtol": 1e-12, "atol": 1e-12, "projected_newton": False},
         "time": {"mode": "dynamic", "frames": 4, "dt": 0.04}, "output": NO_FILES,
         "effects": {"inertia": {}, "gravity": {"g": [0.0, 0.0, -9.81]},
                     "skin": {"normal_stiffness": 1e5, "tangent_stiffness": 100.0}}}

comm = MPI.COMM_WORLD
d = Path(tempfile.mkdtemp()) if comm.rank == 0 else None
d = comm.bcast(d, root=0)
if comm.rank == 0:
    make_scene(d, SCENE, "skin_mpi")
comm.barrier()
sim = Simulation(load_scene(d / "skin_mpi.toml"), comm)
for f in range(4):
    sim.step(f)
skin = sim.effects["skin"].skin
u = gather_input_order(sim.mesh, sim.problem.u_blocks)
# vertex anchors as rest-surface points (a vertex anchor at a vertex may name any incident face)
pts = gather_input_order(sim.mesh, np.einsum("ni,nij->nj", skin.va.bary, skin.K0[skin.faces[skin.va.face]]))
face = gather_input_order(sim.mesh, skin.va.face.astype(float))
bary = gather_input_order(sim.mesh, skin.va.bary)
if comm.rank == 0:
    np.savez(sys.argv[1], u=u, face=face, bary=bary, pts=pts)
