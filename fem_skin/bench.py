"""Benchmarks: what fem_skin's solves cost against plain FEniCSx (JSON + PNG; never tests).

1. **Tet bench.** The SNH box (E = 1, ν = 0.45, grid_box n×n/2×n/2 on 2×1×1, roller supports)
   stretched to 1.5× in 3 load steps, solved in one process by ``fem_skin.plain_dolfinx`` (dolfinx
   NonlinearProblem + NewtonSolver defaults, PETSc LU) and by fem_skin's ``Problem`` + ``Solver``
   (defaults; and with rtol 1e-8, which stops at the same Newton iterates as dolfinx's 1e-9 on
   its mixed-unit residual). Newton iterations, seconds, and the lateral-stretch error against the
   closed form for each. 8,748 tets by default; 69,984 with ``--large``.
2. **Skin bench.** The raccoon limb scene at about 5k and 19k triangles (and 80k with
   ``--large``), 8 frames each through ``fem-skin run`` (what a user runs, output included):
   seconds per frame and their split (assembly, linear solve, springs, anchor update, other
   hooks, I/O) and the growth exponent of the frame time fitted over the sizes.

    fem-skin bench --out DIR            python -m fem_skin.bench --out DIR [--large]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from fem_skin.mesh import SimMesh, grid_box
from fem_skin.plain_dolfinx import solve_snh_stretch
from fem_skin.problem import Material, Problem
from fem_skin.solver import Solver, SolverError, SolverOptions
from forms.lame import lame

E, NU, LENGTH, STRETCH, LOAD_STEPS = 1.0, 0.45, 2.0, 1.5, 3
TET_SIZES = [(18, 9, 9)]
TET_SIZES_LARGE = [(36, 18, 18)]
SKIN_TRIANGLES = [5000, 19000]
SKIN_TRIANGLES_LARGE = [80000]
SKIN_FRAMES = 8
ROOT = Path(__file__).resolve().parents[1]


# -- tets -------------------------------------------------------------------------------------------
def _fem_skin_box(mesh: SimMesh):
    p = Problem(mesh)
    p.add_elasticity([Material("snh", E, NU)])
    X, tol = mesh.X, 1e-9
    end = fem.Constant(mesh.msh, 0.0)
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] < tol), 0.0)
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] > LENGTH - tol), end)
    p.add_dirichlet_component(1, np.flatnonzero(X[:, 1] < tol), 0.0)
    p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] < tol), 0.0)
    p.compile(projected_newton="adaptive")
    return p, end


def _lateral_error(mesh: SimMesh, U: np.ndarray) -> float:
    """|t − t_exact| of the lateral stretch t (the mean over the y = 1 face; all ranks)."""
    mu, lam = lame(E, NU, 3)
    lam = lam + mu
    t_ref = np.sqrt((lam * STRETCH + mu * (STRETCH - 1)) / (lam * STRETCH ** 2))
    own = slice(0, mesh.num_dofs_owned)
    top = mesh.X[own, 1] > 1 - 1e-9
    comm = mesh.comm
    t = 1 + comm.allreduce(float(U[own][top, 1].sum())) / comm.allreduce(int(top.sum()))
    return abs(t - t_ref)


def _fem_skin_run(mesh, **options) -> dict:
    p, end = _fem_skin_box(mesh)
    solver = Solver(p, SolverOptions(**options))
    rec = dict(solver="fem_skin", options=options, iterations=[], assembly=0.0, linear_solve=0.0)
    t0 = time.perf_counter()
    try:
        for k in range(1, LOAD_STEPS + 1):
            end.value = LENGTH * (STRETCH - 1) * k / LOAD_STEPS
            st = solver.solve(f"load step {k}")
            rec["iterations"].append(st.iterations)
            rec["assembly"] += st.time_assembly
            rec["linear_solve"] += st.time_linear_solve
        rec.update(converged=True, error=_lateral_error(mesh, p.u_blocks))
    except SolverError as e:
        rec.update(converged=False, failure=e.reason)
    rec.update(total=time.perf_counter() - t0, linear_solver=solver.linear_solver,
               linear_solver_reason=solver.linear_solver_reason)
    return rec


def tet_bench(sizes) -> list[dict]:
    rows = []
    for n in sizes:
        mesh = SimMesh(grid_box(n, (LENGTH, 1.0, 1.0)))
        cells = mesh.comm.allreduce(mesh.num_cells_owned)
        runs = []
        try:
            plain = solve_snh_stretch(mesh, E, NU, LENGTH, STRETCH, LOAD_STEPS)
            runs.append(dict(solver="plain dolfinx (NewtonSolver + LU)", converged=True,
                             iterations=plain["iterations"], total=plain["total"],
                             error=_lateral_error(mesh, plain["u"])))
        except RuntimeError as e:
            runs.append(dict(solver="plain dolfinx (NewtonSolver + LU)", converged=False,
                             failure=str(e)))
        runs.append(_fem_skin_run(mesh))
        runs.append(_fem_skin_run(mesh, rtol=1e-8))
        base = runs[0].get("total")
        for r in runs:
            r["cells"] = cells
            if r.get("converged") and base:
                r["speedup_vs_plain"] = base / r["total"]
            if mesh.comm.rank == 0:
                print(json.dumps({k: v for k, v in r.items() if k != "linear_solver_reason"}))
        rows.extend(runs)
    return rows


# -- skin -------------------------------------------------------------------------------------------
SPLIT = ("assembly", "linear_solve", "springs", "anchor_update", "hooks", "io")


def skin_bench(triangles, frames=SKIN_FRAMES) -> list[dict]:
    """``fem-skin run scenes/raccoon.toml`` at each size in a subprocess (serial)."""
    rows = []
    for n in triangles:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            cmd = [sys.executable, "-m", "fem_skin", "run", str(ROOT / "scenes" / "raccoon.toml"),
                   "--out", str(out), "--set", f"time.frames={frames}",
                   "--set", f"mesh.params.n_triangles={n}",
                   "--set", 'solver.linear_solver="auto"']
            env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            row = dict(requested_triangles=n, frames=frames, wall_s=wall, ok=proc.returncode == 0)
            stats_file = out / "stats.json"
            if stats_file.exists():
                stats = json.loads(stats_file.read_text())
                fr = stats["frames"]
                row["frames_completed"] = len(fr)
                if fr:
                    row["frame_s"] = float(np.mean([f["time"]["total"] for f in fr]))
                    row["split_s"] = {k: float(np.mean([f["time"].get(k, 0.0) for f in fr]))
                                      for k in SPLIT}
                    row["newton_iterations"] = [f.get("newton_iterations") for f in fr]
                    row["linear_solver"] = fr[-1].get("solver", {}).get("linear_solver")
            if not row["ok"]:
                row["failure"] = proc.stderr.strip().splitlines()[-1:] or ["(no message)"]
            row["triangles"] = _triangles(out, n)
            print(json.dumps(row))
            rows.append(row)
    good = [r for r in rows if r.get("ok") and r.get("frame_s")]
    if len(good) >= 2:
        slope = np.polyfit(np.log([r["triangles"] for r in good]),
                           np.log([r["frame_s"] for r in good]), 1)[0]
        for r in rows:
            r["growth_exponent"] = float(slope)
    return rows


def _triangles(run_dir: Path, n_requested: int) -> int:
    """Triangles of the skin mesh actually built (the XDMF topology), else the requested count."""
    import re
    for xdmf in sorted(run_dir.rglob("raccoon*.xdmf")):
        m = re.search(r'NumberOfElements="(\d+)"', xdmf.read_text(errors="replace"))
        if m:
            return int(m.group(1))
    return n_requested


# -- driver -----------------------------------------------------------------------------------------
def run(out_dir: str | Path, large: bool = False, skin: bool = True) -> dict:
    out = Path(out_dir)
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    tets = tet_bench(TET_SIZES + (TET_SIZES_LARGE if large else []))
    skins = skin_bench(SKIN_TRIANGLES + (SKIN_TRIANGLES_LARGE if large else [])) \
        if skin and comm.rank == 0 and comm.size == 1 else []
    data = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "load_average": os.getloadavg(), "ranks": comm.size, "tets": tets, "skin": skins}
    if comm.rank == 0:
        (out / "bench.json").write_text(json.dumps(data, indent=1))
        _plot(out, tets, skins)
        print(f"wrote {out / 'bench.json'} and {out / 'bench.png'}")
    return data


def _plot(out, tets, skins):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6))
    labels = sorted({(r["solver"], json.dumps(r.get("options", {}))) for r in tets})
    for solver, opts in labels:
        sel = [r for r in tets if r["solver"] == solver and json.dumps(r.get("options", {})) == opts]
        name = solver + ("" if opts in ("{}", "null") else f" {opts}")
        ok = [r for r in sel if r.get("converged")]
        line, = a.loglog([r["cells"] for r in ok], [r["total"] for r in ok], "o-", label=name)
        for r in ok:
            a.annotate(f"{sum(r['iterations'])} it, err {r['error']:.1e}", (r["cells"], r["total"]),
                       fontsize=7)
        bad = [r for r in sel if not r.get("converged")]
        if bad:
            a.loglog([r["cells"] for r in bad], [r.get("total", 1.0) for r in bad], "x",
                     color=line.get_color(), ms=10, label=f"{name}: FAILED")
    a.set_xlabel("tetrahedra"); a.set_ylabel("solve time, 3 load steps [s]")
    a.set_title("SNH box to 1.5x: plain dolfinx vs fem_skin"); a.grid(True, which="both", alpha=.3)
    a.legend(fontsize=7)
    ok = [r for r in skins if r.get("frame_s")]
    x = np.arange(len(skins))
    bottom = np.zeros(len(skins))
    for k in SPLIT:
        vals = np.array([r.get("split_s", {}).get(k, 0.0) for r in skins])
        b.bar(x, vals, bottom=bottom, label=k)
        bottom += vals
    for i, r in enumerate(skins):
        tag = f"{r.get('frame_s', float('nan')):.2f} s" if r.get("ok") else "FAILED"
        b.annotate(tag, (i, bottom[i]), ha="center", va="bottom", fontsize=8)
    b.set_xticks(x, [f"{r['triangles']} tris" for r in skins])
    b.set_ylabel("seconds per frame (mean)")
    expo = ok[0].get("growth_exponent") if ok else None
    b.set_title("raccoon skin frame" + (f": time ~ n^{expo:.2f}" if expo else ""))
    b.legend(fontsize=7)
    fig.tight_layout(); fig.savefig(out / "bench.png", dpi=110); plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/bench")
    ap.add_argument("--large", action="store_true", help="add the 70k-tet box and 80k-triangle skin")
    ap.add_argument("--no-skin", action="store_true", help="tet bench only")
    args = ap.parse_args()
    run(args.out, large=args.large, skin=not args.no_skin)
