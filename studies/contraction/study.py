"""Contraction study: does active-strain activation shorten a muscle by 1 − a at constant volume,
and how do shape, partial activation and attachment change that?

Cases (scenes in ``scenes/``): a free cylinder with Laplace fibers (the homogeneous reference),
the same without lateral expansion, a free sphere with fibers fanning between two polar caps,
a cylinder activated only on its distal half (sub-mesh), and a bicep attached at its origin with
passive stiff tendons. Activation is ramped over the frames of each scene (a = 0.1 … 0.4).

How to read ``contraction.png``:

* left, origin–insertion length L/L0 against a. The dashed line is the closed form 1 − a of a
  free homogeneous body (stress-free F = R F_a). The free cylinder sits on it (Laplace fibers
  on a faceted cylinder are axial to about 0.5 %); partial activation and the passive tendons
  shorten less; the sphere shortens along x by less than 1 − a because its fibers fan out.
* middle, V/V0: 1 for the isochoric F_a up to the compressibility of the passive model where
  the activated rest states are incompatible (sphere, sub-mesh front, bicep); the no-lateral
  cylinder follows the dashed 1 − a.
* right, elastic energy above the energy of the activated rest state (∫ J_a Ψ(I)): ≈ 0 for
  compatible (stress-free) contraction; it grows where neighbouring cells want different rest
  shapes (fanning fibers, an activation front, a passive tendon, an attachment).

Renders ``<case>_rest.png`` and ``<case>_contracted.png`` draw the boundary surface with fiber
glyphs (F d / |F d| at the cell centroids, coloured by alignment with the axis x).
``contraction.csv`` holds every number of the plots, with Newton iterations and wall times;
``summary.md`` the table of them the README quotes.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from studies.common import (SCENES, cell_gradients, machine, pyplot, render_fibers, run_cases,
                            tet_volumes, write_csv)

CASES = {
    "cylinder": {"scene": "muscle_cylinder.toml", "closed_form_length": True},
    "cylinder_no_lateral": {"scene": "muscle_cylinder.toml", "closed_form_length": True,
                            "overrides": {"name": "muscle_cylinder_no_lateral",
                                          "solver": {"projected_newton": False},
                                          "effects": {"activation": {"mode": "no_lateral"}}}},
    "sphere": {"scene": "muscle_sphere.toml"},
    "submesh": {"scene": "muscle_submesh.toml"},
    "bicep": {"scene": "bicep.toml"},
}


def solve_case(name: str, spec: dict, out: Path) -> dict:
    from fem_skin.io.output import gather_input_order
    from fem_skin.run.scene import load_scene
    from fem_skin.run.simulation import Simulation

    sim = Simulation(load_scene(SCENES / spec["scene"], spec.get("overrides")), MPI.COMM_SELF)
    mesh, p = sim.mesh, sim.problem
    term = sim.effects["activation"]
    cells = mesh.data.cells
    X_in = gather_input_order(mesh, mesh.X)
    X_cells = X_in[cells]
    V0 = tet_volumes(X_cells).sum()
    L0 = np.ptp(X_in[:, 0])
    d_in = np.zeros((len(cells), 3))
    d_in[mesh.cell_input] = term.d_local
    rest_energy = _activated_rest_energy(sim)
    render_fibers(out / f"{name}_rest.png", X_in, cells, d_in, f"{name}: fibers at rest")
    rows = [{"case": name, "frame": -1, "activation": 0.0, "length_ratio": 1.0,
             "volume_ratio": 1.0, "elastic_energy": 0.0, "newton_iterations": 0,
             "solve_s": 0.0, "cells": len(cells)}]
    for frame in range(sim.scene.time["frames"]):
        t0 = time.perf_counter()
        rec = sim.step(frame)
        x_in = gather_input_order(mesh, mesh.X + p.u_blocks)
        rows.append({"case": name, "frame": frame, "activation": rec["activation_max"],
                     "length_ratio": float(np.ptp(x_in[:, 0]) / L0),
                     "volume_ratio": float(tet_volumes(x_in[cells]).sum() / V0),
                     "elastic_energy": float(rec["energy"] - rest_energy()),
                     "newton_iterations": rec["newton_iterations"],
                     "solve_s": time.perf_counter() - t0, "cells": len(cells)})
    F = cell_gradients(X_cells, x_in[cells])
    fd = np.einsum("nij,nj->ni", F, d_in)
    fd /= np.linalg.norm(fd, axis=1, keepdims=True)
    render_fibers(out / f"{name}_contracted.png", x_in, cells, fd,
                  f"{name}: a = {rows[-1]['activation']:.2f}, L/L0 = {rows[-1]['length_ratio']:.3f}")
    off_axis = np.degrees(np.arccos(np.clip(np.abs(d_in[:, 0]), 0.0, 1.0)))
    return {"rows": rows, "closed_form_length": spec.get("closed_form_length", False),
            "fiber_off_axis_max_deg": float(off_axis.max()),
            "fiber_off_axis_median_deg": float(np.median(off_axis))}


def _activated_rest_energy(sim):
    """∫ J_r Ψ(I) dx: the energy of the activated rest state itself (SNH's rest energy is not
    zero, and it scales with J_a), so energy above it measures incompatibility only."""
    import ufl
    from dolfinx import fem
    from fem_skin.fem import compat
    from fem_skin.effects.elasticity import compose_rest_maps
    from forms import Kinematics, models

    p = sim.problem
    Jr = ufl.det(compose_rest_maps(sim.ctx.rest_maps))
    k = Kinematics(ufl.Identity(3), 3)
    form = sum(Jr * models.get(m.model).psi(k, m.parameters(3)) * (p.dx if m.region is None
                                                                     else p.dx(m.region))
               for m in sim.materials)
    compiled = compat.form(form)
    return lambda: p.comm.allreduce(fem.assemble_scalar(compiled))


def plot(path: Path, results: dict):
    plt = pyplot()

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), dpi=90)
    a = np.linspace(0, 0.4, 20)
    # The closed forms are drawn above the data (zorder) and labelled on the line itself: the
    # free cylinder lies on 1 − a, and a line under its markers would be invisible.
    on_top = dict(color="k", lw=1.4, zorder=10)
    axes[0].plot(a, 1 - a, ls="--", label="1 − a (free, homogeneous)", **on_top)
    axes[0].annotate("1 − a", (a[-1], 1 - a[-1]), xytext=(4, -2), textcoords="offset points",
                     fontsize=8, zorder=10)
    axes[1].plot(a, 1 - a, ls=":", label="1 − a (no lateral)", **on_top)
    axes[1].annotate("1 − a (no lateral)", (a[-1], 1 - a[-1]), xytext=(-100, 4),
                     textcoords="offset points", fontsize=8, zorder=10)
    axes[1].axhline(1.0, ls="--", label="1 (isochoric)", **on_top)
    for name, res in results.items():
        r = res["rows"]
        acts = [row["activation"] for row in r]
        axes[0].plot(acts, [row["length_ratio"] for row in r], "o-", ms=3, label=name)
        axes[1].plot(acts, [row["volume_ratio"] for row in r], "o-", ms=3, label=name)
        axes[2].plot(acts, [max(row["elastic_energy"], 1e-12) for row in r], "o-", ms=3, label=name)
    axes[0].set_ylabel("L / L0"); axes[1].set_ylabel("V / V0")
    axes[2].set_ylabel("elastic energy above rest [E·L³, scene units]"); axes[2].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("activation a"); ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7); axes[1].legend(fontsize=7)
    fig.suptitle("Active-strain contraction, W = J_a Ψ(F F_a⁻¹)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(out_dir, comm: MPI.Comm = MPI.COMM_WORLD, cases: dict | None = None) -> dict | None:
    out = Path(out_dir)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    import tomllib
    cases = cases or CASES
    meshes = []
    for spec in cases.values():
        m = tomllib.loads((SCENES / spec["scene"]).read_text())["mesh"]
        meshes.append((m.get("generator", ""), m.get("params", {})))
    results = run_cases(cases, lambda n, s: solve_case(n, s, out), comm, meshes)
    if comm.rank == 0:
        rows = [dict(row, wall_s=res["wall_s"]) for res in results.values() for row in res["rows"]]
        write_csv(out / "contraction.csv", rows)
        plot(out / "contraction.png", results)
        write_summary(out / "summary.md", results, comm.size)
    return results


def write_summary(path: Path, results: dict, ranks: int):
    """The numbers the README quotes: every frame's L/L0 and V/V0 per case, against 1 − a."""
    lines = ["# Active-strain contraction", "",
             f"{time.strftime('%Y-%m-%d')}, {machine()}, {ranks} rank(s). Fibers: angle to the axis x "
             "(median / max) says how far a case is from the homogeneous closed form.", "",
             "| case | cells | a | L/L0 | 1 − a | V/V0 | energy above rest | Newton | fiber off axis, median / max [°] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        for row in res["rows"][1:]:
            lines.append(f"| {name} | {row['cells']} | {row['activation']:.2f} | {row['length_ratio']:.5f} | "
                         f"{1 - row['activation']:.2f} | {row['volume_ratio']:.8f} | {row['elastic_energy']:.3g} | "
                         f"{row['newton_iterations']} | {res['fiber_off_axis_median_deg']:.2f} / "
                         f"{res['fiber_off_axis_max_deg']:.2f} |")
    lines += ["", "![contraction](contraction.png)", ""]
    path.write_text("\n".join(lines) + "\n")
