"""Run a scene for its frames and save the displacement in input vertex order (rank 0).

Used by tests/run/test_mpi.py under ``mpirun -n 2`` and serially, to compare the two."""
import sys

import numpy as np
from mpi4py import MPI

from fem_skin.run.simulation import Simulation


def main(scene, out):
    sim = Simulation(scene, MPI.COMM_WORLD)
    for res in sim.frames():
        if not res.ok:
            raise SystemExit(res.failure["message"])
    U = sim.displacement_input_order()
    if MPI.COMM_WORLD.rank == 0:
        np.save(out, U)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
