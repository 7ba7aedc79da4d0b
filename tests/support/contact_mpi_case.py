"""Run a contact scene and save, per frame, the energy, the Newton iterations, the contact record
and the displacement in input vertex order (rank 0), after checking that every rank holds the
same contact state: the record, κ, the bones' pose and the collision set's size. Used by
tests/contact/test_contact_mpi.py serially and under ``mpirun -n 2``.

    python contact_mpi_case.py SCENE.toml OUT.npz
"""
import json
import sys

import numpy as np
from mpi4py import MPI

from fem_skin.run.simulation import Simulation

# Wall-clock parts of the record: per rank by nature.
TIMES = ("ccd_s", "ccd_share", "time_s", "time_share")


def rank_state(sim, record: dict) -> str:
    c = sim.effects["contact"]
    term = c.term
    X = term.positions(sim.problem.u_blocks)
    state = {"record": {k: v for k, v in record.items() if k not in TIMES},
             "kappa": term.kappa, "kappa_max": term.kappa_max, "d2_prev": term.d2_prev,
             "bones": term.x_bones.tobytes().hex(), "flesh": X.tobytes().hex(),
             "pairs": len(term.collisions(X)), "bone_t": c.t}
    return json.dumps(state, sort_keys=True)


def main(scene, out):
    comm = MPI.COMM_WORLD
    sim = Simulation(scene, comm)
    s = sim.effects["contact"].term.surface
    # the collision surface itself: the same arrays for any rank count
    rec = {"energy": [], "iterations": [], "u": [], "contact": [],
           "surface_ids": s.ids, "surface_faces": s.faces, "surface_rest": s.rest}
    for res in sim.frames():
        if not res.ok:
            raise SystemExit(res.failure["message"])
        states = comm.allgather(rank_state(sim, res.record["contact"]))
        if any(s != states[0] for s in states):
            raise SystemExit(f"frame {res.frame}: the ranks' contact states differ:\n"
                             + "\n".join(states))
        rec["energy"].append(res.record["energy"])
        rec["iterations"].append(res.record["newton_iterations"])
        rec["contact"].append(json.dumps(res.record["contact"]))
        rec["u"].append(sim.displacement_input_order())
    if comm.rank == 0:
        np.savez(out, **{k: np.asarray(v) for k, v in rec.items()})


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
