"""Run a skin scene and save, per frame, the energy, the walk counts and every anchor in input
order (rank 0): vertex anchors by input vertex, face anchors by input cell, as (face, bary) and
as points on that frame's kinematic surface. Used by tests/sliding/test_skin_mpi.py under
``mpirun -n 1`` and ``-n 2``.

    python skin_scene_mpi_case.py OUT.npz raccoon N_TRIANGLES FRAMES
    python skin_scene_mpi_case.py OUT.npz folded N FRAMES
    python skin_scene_mpi_case.py OUT.npz lbs N_TRIANGLES FRAMES [LINEAR_SOLVER]

``lbs`` is scenes/lbs_limb.toml as it is (its default solver) unless LINEAR_SOLVER is given.
"""
import sys
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.io.output import gather_input_order
from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation
from fem_skin.trimesh.barycentric import anchor_points
from tests.support.scenes import make_scene, snh

RACCOON = Path(__file__).resolve().parents[2] / "scenes" / "raccoon.toml"
LBS_LIMB = Path(__file__).resolve().parents[2] / "scenes" / "lbs_limb.toml"
# A sheet that starts flat and still, sagging under gravity, then folds: at frame 0 every skin
# point's offset is normal to the surface (its tangential part is round-off), and the fold line
# is a grid line whose vertices touch faces of both leaves. Tight tolerances: the solves agree
# to round-off, so any difference left is the anchor update's.
def folded(size, frames) -> dict:
    return {"name": "folded", "mesh": {"generator": "folded_sheet", "params": {"n": size, "nframes": 61}},
            "materials": [snh(100.0, density=0.1)],
            "solver": {"projected_newton": False, "rtol": 1e-12, "atol": 1e-13, "max_iterations": 40},
            "time": {"mode": "dynamic", "frames": frames, "dt": 0.041666666666666664},
            "effects": {"elasticity": {}, "inertia": {"mass": "lumped"}, "gravity": {"g": [0.0, 0.0, -9.81]},
                        "skin": {"normal_stiffness": 1e7, "tangent_stiffness": 1000.0}}}


def gather_cells(mesh, values):
    """Per-local-cell values → input cell order on rank 0 (owned cells only)."""
    n = mesh.num_cells_owned
    parts = mesh.comm.gather((mesh.cell_input[:n], np.asarray(values)[:n]), root=0)
    if mesh.comm.rank != 0:
        return None
    out = np.zeros((sum(len(i) for i, _ in parts),) + np.asarray(values).shape[1:])
    for i, v in parts:
        out[i] = v
    return out


def load(kind, size, frames, comm, linear_solver=None):
    output = {"xdmf": False, "png_frames": []}
    if kind == "lbs":
        over = {"mesh": {"params": {"n_triangles": size}}, "time": {"frames": frames}, "output": output}
        if linear_solver:
            over["solver"] = {"linear_solver": linear_solver}
        return load_scene(LBS_LIMB, over)
    if kind == "raccoon":
        # A direct linear solve: the default GMRES + block-Jacobi ILU follows the partition, so
        # the runs then agree only to the Newton tolerance (bary 3e-7 at rtol 1e-7, measured);
        # with MUMPS only the anchor update could tell them apart.
        return load_scene(RACCOON, {"mesh": {"params": {"n_triangles": size}}, "time": {"frames": frames},
                                    "solver": {"linear_solver": "mumps"}, "output": output})
    d = comm.bcast(Path(tempfile.mkdtemp()) if comm.rank == 0 else None, root=0)
    if comm.rank == 0:
        make_scene(d, folded(size, frames), "folded", defaults=False)
    comm.barrier()
    return load_scene(d / "folded.toml", {"output": output})


def main(out, kind, size, frames, linear_solver=None):
    comm = MPI.COMM_WORLD
    sim = Simulation(load(kind, size, frames, comm, linear_solver), comm)
    skin = sim.effects["skin"].skin
    rec = {k: [] for k in ("energy", "faces_crossed", "crease_stops", "relaxed_vertices", "h",
                           "va_face", "va_bary", "fa_face", "fa_bary", "va_point", "fa_point", "u",
                           "newton_iterations", "relax_v")}
    for res in sim.frames():
        assert res.ok, res.failure
        rec["energy"].append(res.record["energy"])
        rec["faces_crossed"].append(res.record["anchors"]["faces_crossed"])
        rec["crease_stops"].append(res.record["anchors"]["crease_stops"])
        rec["relaxed_vertices"].append(res.record["skin"]["relaxed_vertices"])
        rec["va_face"].append(gather_input_order(sim.mesh, skin.va.face.astype(float)))
        rec["va_bary"].append(gather_input_order(sim.mesh, skin.va.bary))
        rec["fa_face"].append(gather_cells(sim.mesh, skin.fa.face.astype(float)))
        rec["fa_bary"].append(gather_cells(sim.mesh, skin.fa.bary))
        rec["va_point"].append(gather_input_order(sim.mesh, anchor_points(skin.Kt, skin.faces, skin.va.face,
                                                                          skin.va.bary)))
        rec["fa_point"].append(gather_cells(sim.mesh, anchor_points(skin.Kt, skin.faces, skin.fa.face,
                                                                    skin.fa.bary)))
        rec["h"].append(skin.h)
        rec["u"].append(gather_input_order(sim.mesh, sim.problem.u_blocks))
        rec["relax_v"].append(gather_input_order(sim.mesh, skin.relax_v))
        rec["newton_iterations"].append(res.record["newton_iterations"])
    if comm.rank == 0:
        np.savez(out, **{k: np.asarray(v) for k, v in rec.items()})


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), *sys.argv[5:6])
