"""Fiber-field study: do Laplace fibers follow the muscle architecture the attachment groups
describe?

Cases: a faceted cylinder (fibers should be axial up to faceting), the fusiform bicep (fibers
follow the spindle from tendon to tendon, tangent to the side), and the bipennate block whose
internal tendon sheet is the insertion (a mirror-symmetric chevron). For each, ``fibers.csv``
lists the deviation from the axis (max and mean angle to x, in degrees) and, for the bipennate
block, the mean direction and pennation angle on either side of the sheet. Renders
``<case>_fibers.png`` draw the glyphs coloured by their angle to x: uniform colour means a
parallel-fibered muscle, two mirrored colour bands a bipennate one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from mpi4py import MPI

from studies.common import render_fibers, run_cases, write_csv

CASES = {
    "cylinder": {"generator": "cylinder", "params": {"length": 1.0, "radius": 0.1, "h": 0.04},
                 "origin": "origin", "insertion": "insertion"},
    "bicep": {"generator": "bicep", "params": {"h": 0.04}, "origin": "origin",
              "insertion": "insertion"},
    "bipennate": {"generator": "bipennate", "params": {"length": 1.0, "width": 0.4,
                                                       "height": 0.2, "h": 0.04},
                  "origin": "origin", "insertion": "sheet"},
}


def solve_case(name: str, spec: dict, out: Path) -> dict:
    from fem_skin.muscle import fibers
    from fem_skin.fem.mesh import SimMesh
    from fem_skin.io.meshing import generate

    data = generate(spec["generator"], spec["params"], f"study fiber_fields case {name}", comm=MPI.COMM_SELF)
    mesh = SimMesh(data, MPI.COMM_SELF)
    d_local = fibers.laplace_fibers(mesh, spec["origin"], spec["insertion"])
    d = np.zeros((len(data.cells), 3))
    d[mesh.cell_input] = d_local
    angle = np.degrees(np.arccos(np.clip(np.abs(d[:, 0]), 0, 1)))
    row = {"case": name, "cells": len(data.cells), "max_angle_deg": float(angle.max()),
           "mean_angle_deg": float(angle.mean()), "neg_side_mean_dir": "", "pos_side_mean_dir": "",
           "pennation_deg": float("nan")}
    if name == "bipennate":
        c = data.points[data.cells].mean(axis=1)
        band = (c[:, 0] > 0.4) & (c[:, 0] < 0.6)
        neg, pos = d[band & (c[:, 1] < 0)].mean(0), d[band & (c[:, 1] > 0)].mean(0)
        row.update(neg_side_mean_dir=" ".join(f"{v:.3f}" for v in neg),
                   pos_side_mean_dir=" ".join(f"{v:.3f}" for v in pos),
                   pennation_deg=float(np.degrees(np.arctan2(abs(neg[1]), neg[0]))))
    render_fibers(out / f"{name}_fibers.png", data.points, data.cells, d,
                  f"{name}: Laplace fibers ({spec['origin']} → {spec['insertion']})",
                  view=(90.0, -90.0) if name == "bipennate" else (22.0, -65.0), max_glyphs=700,
                  color_by=angle, color_label="angle to x [deg]")
    return {"row": row}


def run(out_dir, comm: MPI.Comm = MPI.COMM_WORLD) -> dict | None:
    out = Path(out_dir)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    results = run_cases(CASES, lambda n, s: solve_case(n, s, out), comm,
                        meshes=[(c["generator"], c["params"]) for c in CASES.values()])
    if comm.rank == 0:
        write_csv(out / "fibers.csv", [dict(r["row"], wall_s=r["wall_s"]) for r in results.values()])
    return results
