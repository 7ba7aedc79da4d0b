"""Benchmarks: what accuracy and robustness cost in time (JSON + PNG; never part of the tests).

1. Solver variants on the uniaxial SNH stretch of a box (ν = 0.45, to 1.5× in 3 load steps) at
   three sizes: exact vs projected Newton, MUMPS vs CG+GAMG vs CG+BoomerAMG — Newton iterations,
   assembly / linear-solve / total seconds.
2. Accuracy vs time: the same problem with Newton tolerances from 1e-2 to 1e-12; the error of the
   lateral stretch against the closed form, against the solve time.
"""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from fem_skin.mesh import SimMesh, grid_box
from fem_skin.problem import Material, Problem
from fem_skin.solver import Solver, SolverError, SolverOptions
from forms.lame import lame

SIZES = [(6, 3, 3), (12, 6, 6), (18, 9, 9)]
STRETCH = 1.5
LOAD_STEPS = 3


def _stretch_problem(n, projected_newton, load=1.0):
    mesh = SimMesh(grid_box(n, (2.0, 1.0, 1.0)))
    p = Problem(mesh)
    p.add_elasticity([Material("snh", 1.0, 0.45)])
    X, tol = mesh.X, 1e-9
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] < tol), 0.0)
    end = fem.Constant(mesh.msh, 0.0)
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] > 2 - tol), end)
    p.add_dirichlet_component(1, np.flatnonzero(X[:, 1] < tol), 0.0)
    p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] < tol), 0.0)
    p.compile(projected_newton=projected_newton)
    p.end_displacement = end
    return p


def _solve_in_steps(p, opts):
    """LOAD_STEPS quasi-static steps to the full stretch; summed statistics."""
    solver = Solver(p, opts)
    tot = dict(iterations=0, assembly=0.0, linear_solve=0.0, total=0.0)
    for k in range(1, LOAD_STEPS + 1):
        p.end_displacement.value = 2.0 * (STRETCH - 1) * k / LOAD_STEPS
        p.apply_bcs_to_state()
        st = solver.solve(f"load step {k}")
        tot["iterations"] += st.iterations
        tot["assembly"] += st.time_assembly
        tot["linear_solve"] += st.time_linear_solve
        tot["total"] += st.time_total
    return tot


def _lateral_error(p):
    mu, lam = lame(1.0, 0.45, 3)
    lam = lam + mu
    t_ref = np.sqrt((lam * STRETCH + mu * (STRETCH - 1)) / (lam * STRETCH ** 2))
    X, U = p.mesh.X, p.u_blocks
    top = X[:, 1] > 1 - 1e-9
    return abs(1 + U[top, 1].mean() - t_ref)


def run(out_dir: str | Path):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in SIZES:
        for pn in (True, False):
            for lin in ("mumps", "cg-gamg", "cg-hypre"):
                p = _stretch_problem(n, pn)
                opts = SolverOptions(linear_solver=lin, projected_newton=pn, max_iterations=80)
                t0 = time.perf_counter()
                try:
                    rec = dict(converged=True, **_solve_in_steps(p, opts))
                except SolverError as e:
                    rec = dict(converged=False, reason=e.reason, total=time.perf_counter() - t0)
                rows.append(dict(cells=int(p.mesh.num_cells), dofs=3 * p.mesh.num_dofs,
                                 projected_newton=pn, linear_solver=lin, **rec))
                print(json.dumps(rows[-1]))
    accuracy = []
    for rtol in (1e-2, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12):
        p = _stretch_problem(SIZES[1], True)
        st = _solve_in_steps(p, SolverOptions(rtol=rtol, atol=0.0))
        accuracy.append(dict(rtol=rtol, iterations=st["iterations"], total=st["total"],
                             lateral_stretch_error=float(_lateral_error(p))))
        print(json.dumps(accuracy[-1]))
    data = {"machine": platform.processor() or platform.machine(), "ranks": MPI.COMM_WORLD.size,
            "solver_variants": rows, "accuracy_vs_time": accuracy}
    (out / "bench.json").write_text(json.dumps(data, indent=1))
    _plot(out, rows, accuracy)
    print(f"wrote {out / 'bench.json'} and {out / 'bench.png'}")
    return data


def _plot(out, rows, accuracy):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for pn in (True, False):
        for lin in ("mumps", "cg-gamg", "cg-hypre"):
            sel = [r for r in rows if r["projected_newton"] == pn and r["linear_solver"] == lin and r["converged"]]
            if sel:
                a.loglog([r["dofs"] for r in sel], [r["total"] for r in sel], "o-",
                         label=f"{'projected' if pn else 'exact'} Newton, {lin}")
    a.set_xlabel("degrees of freedom"); a.set_ylabel("solve time [s]")
    a.set_title(f"SNH box stretched to {STRETCH}× in {LOAD_STEPS} load steps"); a.legend(fontsize=8); a.grid(True, which="both", alpha=.3)
    b.loglog([r["total"] for r in accuracy], [max(r["lateral_stretch_error"], 1e-16) for r in accuracy], "s-")
    for r in accuracy:
        b.annotate(f"rtol {r['rtol']:.0e}", (r["total"], max(r["lateral_stretch_error"], 1e-16)), fontsize=7)
    b.set_xlabel("solve time [s]"); b.set_ylabel("|t − t_exact|")
    b.set_title("what accuracy costs: Newton tolerance"); b.grid(True, which="both", alpha=.3)
    fig.tight_layout(); fig.savefig(out / "bench.png", dpi=110); plt.close(fig)
