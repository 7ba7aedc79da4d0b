"""Benchmarks: what fem_skin's solves cost against plain FEniCSx (JSON + PNG; never tests).

1. **Tet bench.** The SNH box (E = 1, ν = 0.45, grid_box n×n/2×n/2 on 2×1×1, roller supports)
   stretched to 1.5× in 3 load steps, solved in one process on the same mesh by
   ``studies.bench.plain_dolfinx`` (dolfinx NonlinearProblem + NewtonSolver at rtol 1e-9) with each
   of its three linear solvers (PETSc's default LU, MUMPS, CG + GAMG with the rigid-body
   near-nullspace) and by fem_skin's ``Problem`` + ``Solver`` with its defaults. Newton (and
   Krylov) iterations, solve seconds, the lateral-stretch error against the closed form and the
   load average before and after each row; fem_skin's speed-up is against the fastest plain row
   of the same run. 8,748 tets by default; 69,984 more with ``--large``.
2. **Skin bench.** The raccoon limb scene at about 5k and 19k triangles (and 80k and 320k with
   ``--large``), 8 frames each through ``fem-skin run`` (what a user runs, output included):
   seconds per frame and their split (assembly, linear solve, springs, anchor update, other
   hooks, I/O) and the growth exponent of the frame time fitted over the sizes.
3. **Ranks.** fem_skin's solve of the largest tet box and 8 frames of the raccoon scene, each
   under ``mpirun -n 1`` and ``-n 2`` (one thread per rank: NUMBA/OpenBLAS/OpenMP pinned to 1,
   so the ranks do not fight over the 2 cores), the speed-up, the load before and after each
   row (a 2-rank row at load > QUIET_LOAD is marked not meaningful) and the energies' difference
   from the 1-rank run (printed; they must agree to ENERGY_AGREEMENT).

    fem-skin bench --out DIR [--large]      python -m studies.bench.bench --out DIR [--large] [--no-skin] [--repeat N]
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

from fem_skin.fem.mesh import SimMesh, grid_box
from studies.bench.plain_dolfinx import PLAIN_LABELS, PLAIN_LINEAR, solve_snh_stretch
from fem_skin.fem.problem import Material, Problem
from fem_skin.solver.newton import Solver
from fem_skin.solver.options import SolverError, SolverOptions
from forms.lame import lame
from studies.common import ROOT, SCENES, pyplot

E, NU, LENGTH, STRETCH, LOAD_STEPS = 1.0, 0.45, 2.0, 1.5, 3
TET_SIZES = [(18, 9, 9)]
TET_SIZES_LARGE = [(36, 18, 18)]
SKIN_TRIANGLES = [5000, 19000]
SKIN_TRIANGLES_LARGE = [80000, 320000]   # film-scale skins have 1e5-1e6 triangles (issue 18)
SKIN_FRAMES = 8
RANKS = (1, 2)
RACCOON = SCENES / "raccoon.toml"
# What the skin rows run: the scene's own solver settings except the linear solver ("auto";
# the scene file still names MUMPS, see README), no PNG renders.
RACCOON_SET = ["--set", 'solver.linear_solver="auto"', "--set", "output.png_frames=[]"]
ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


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
    rec = dict(solver="fem_skin", options=options, iterations=[], linear_iterations=[],
               preconditioner_setups=0, assembly=0.0, linear_solve=0.0)
    t0 = time.perf_counter()
    try:
        for k in range(1, LOAD_STEPS + 1):
            end.value = LENGTH * (STRETCH - 1) * k / LOAD_STEPS
            st = solver.solve(f"load step {k}")
            rec["iterations"].append(st.iterations)
            rec["linear_iterations"].append(st.linear_iterations)
            rec["preconditioner_setups"] += st.preconditioner_setups
            rec["assembly"] += st.time_assembly
            rec["linear_solve"] += st.time_linear_solve
        rec.update(converged=True, error=_lateral_error(mesh, p.u_blocks), energy=st.energy)
    except SolverError as e:
        rec.update(converged=False, failure=e.reason)
    rec.update(total=time.perf_counter() - t0, linear_solver=solver.linear_solver,
               linear_solver_reason=solver.linear_solver_reason)
    return rec


def _plain_run(mesh, linear: str) -> dict:
    rec = dict(solver=PLAIN_LABELS[linear], plain=linear)
    try:
        plain = solve_snh_stretch(mesh, E, NU, LENGTH, STRETCH, LOAD_STEPS, linear)
        rec.update(converged=True, iterations=plain["iterations"], total=plain["total"],
                   linear_iterations=plain["linear_iterations"],
                   error=_lateral_error(mesh, plain["u"]), energy=plain["energy"])
    except RuntimeError as e:
        rec.update(converged=False, failure=str(e))
    return rec


def _fastest(runs: list[dict]) -> dict:
    """The fastest converged run of one row (all runs' seconds and loads kept in it)."""
    ok = [r for r in runs if r.get("converged")]
    row = dict(min(ok, key=lambda r: r["total"]) if ok else runs[0])
    row.update(load_before=runs[0]["load_before"], load_after=runs[-1]["load_after"])
    if len(runs) > 1:
        row["runs_s"] = [r.get("total") for r in runs]
        row["runs_load"] = [(r["load_before"], r["load_after"]) for r in runs]
    return row


def _loaded(run) -> dict:
    """``run()``'s record with the 1-minute load average before and after it (a timing at load
    > 0.5 on this 2-core machine is inflated by other work)."""
    before = os.getloadavg()[0]
    rec = run()
    rec.update(load_before=before, load_after=os.getloadavg()[0])
    return rec


def tet_bench(sizes, repeat: int = 1) -> list[dict]:
    """Per size: the three plain rows and fem_skin's defaults, back to back in this process,
    ``repeat`` rounds of all four in turn (A B C D A B C D …, so a drift in the machine's speed
    hits every row alike), each row's fastest round kept; fem_skin's speed-up is against the
    fastest converged plain row of the same run."""
    rows = []
    for n in sizes:
        mesh = SimMesh(grid_box(n, (LENGTH, 1.0, 1.0)))
        cells = mesh.comm.allreduce(mesh.num_cells_owned)
        configs = [lambda linear=linear: _plain_run(mesh, linear) for linear in PLAIN_LINEAR]
        configs.append(lambda: _fem_skin_run(mesh))
        rounds = [[_loaded(c) for c in configs] for _ in range(max(repeat, 1))]
        runs = [_fastest([rnd[i] for rnd in rounds]) for i in range(len(configs))]
        plain = [r for r in runs if "plain" in r and r.get("converged")]
        best = min(plain, key=lambda r: r["total"]) if plain else None
        for r in runs:
            r["cells"] = cells
            if best is not None:
                r["fastest_plain"] = best["solver"]
                if r.get("converged"):
                    r["speedup_vs_fastest_plain"] = best["total"] / r["total"]
            if mesh.comm.rank == 0:
                print(json.dumps({k: v for k, v in r.items() if k != "linear_solver_reason"}))
        rows.extend(runs)
    return rows


# -- skin -------------------------------------------------------------------------------------------
SPLIT = ("assembly", "linear_solve", "springs", "anchor_update", "hooks", "io")
# The frame's "hooks" time includes the skin's anchor update: the plot stacks the rest of it.
STACK = ("assembly", "linear_solve", "springs", "anchor_update", "other hooks", "io")


def _stacked(split: dict, part: str) -> float:
    if part == "other hooks":
        return split.get("hooks", 0.0) - split.get("anchor_update", 0.0)
    return split.get(part, 0.0)


def skin_bench(triangles, frames=SKIN_FRAMES) -> list[dict]:
    """``fem-skin run scenes/raccoon.toml`` at each size in a subprocess (serial)."""
    rows = []
    for n in triangles:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            row = dict(requested_triangles=n, frames=frames,
                       **_raccoon_run(out, frames, ["--set", f"mesh.params.n_triangles={n}"]))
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


def _raccoon_run(out: Path, frames: int, extra: list, ranks: int | None = None) -> dict:
    """``fem-skin run`` of the raccoon scene into ``out`` (under ``mpirun -n ranks`` when given):
    wall seconds, success, and from its stats.json the mean frame time and its split."""
    cmd = [sys.executable, "-m", "fem_skin", "run", str(RACCOON), "--out", str(out), "--quiet",
           "--set", f"time.frames={frames}", *RACCOON_SET, *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(_mpi(cmd, ranks), cwd=ROOT, capture_output=True, text=True,
                          env=_env(ranks))
    row = dict(wall_s=time.perf_counter() - t0, ok=proc.returncode == 0)
    stats_file = out / "stats.json"
    if stats_file.exists():
        fr = json.loads(stats_file.read_text())["frames"]
        row["frames_completed"] = len(fr)
        if fr:
            row["frame_s"] = float(np.mean([f["time"]["total"] for f in fr]))
            row["split_s"] = {k: float(np.mean([f["time"].get(k, 0.0) for f in fr])) for k in SPLIT}
            row["newton_iterations"] = [f.get("newton_iterations") for f in fr]
            row["energies"] = [f.get("energy") for f in fr]
            row["linear_solver"] = fr[-1].get("solver", {}).get("linear_solver")
    if not row["ok"]:
        row["failure"] = proc.stderr.strip().splitlines()[-1:] or ["(no message)"]
    return row


def _mpi(cmd: list, ranks: int | None) -> list:
    if ranks is None:
        return cmd
    return ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(ranks), *cmd]


def _env(ranks: int | None) -> dict:
    """This environment without the parent's MPI wiring (a bench started under mpirun must not
    hand it to its children), one thread per rank under mpirun."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}
    return env if ranks is None else {**env, **ONE_THREAD}


# -- ranks ------------------------------------------------------------------------------------------
# A 2-rank timing taken at a 1-minute load average above this is not meaningful on 2 cores (a
# rank waiting in a collective waits for the scheduler) and is not quoted.
QUIET_LOAD = 0.5
# MPI and serial energies must agree to this (relative to the serial energy's magnitude, at least 1).
ENERGY_AGREEMENT = 1e-8


def rank_bench(tet_size, frames=SKIN_FRAMES, skin: bool = True) -> list[dict]:
    """1 vs 2 ranks: fem_skin's solve of the tet box ``tet_size`` and the raccoon scene, each row
    with the load before and after it, the energies against the 1-rank row's."""
    rows = []
    for ranks in RANKS:
        cmd = [sys.executable, "-m", "studies.bench.bench", "--tet-run", ",".join(map(str, tet_size))]
        before = os.getloadavg()[0]
        proc = subprocess.run(_mpi(cmd, ranks), cwd=ROOT, capture_output=True, text=True,
                              env=_env(ranks))
        line = next((ln for ln in proc.stdout.splitlines() if ln.startswith(TET_RUN_TAG)), None)
        row = dict(case=f"tet box {'x'.join(map(str, tet_size))}", ranks=ranks,
                   load_before=before, load_after=os.getloadavg()[0])
        if proc.returncode == 0 and line:
            rec = json.loads(line[len(TET_RUN_TAG):])
            row.update(ok=bool(rec.get("converged")), time_s=rec["total"], cells=rec["cells"],
                       iterations=rec["iterations"], error=rec.get("error"),
                       energies=[rec.get("energy")], linear_solver=rec["linear_solver"])
        else:
            row.update(ok=False, failure=(proc.stderr.strip().splitlines() or ["(no message)"])[-1])
        rows.append(row)
        print(json.dumps(row))
    if skin:
        for ranks in RANKS:
            before = os.getloadavg()[0]
            with tempfile.TemporaryDirectory() as tmp:
                rec = _raccoon_run(Path(tmp) / "run", frames, [], ranks)
            row = dict(case="raccoon scene", ranks=ranks, ok=rec["ok"], frames=frames,
                       time_s=rec.get("frame_s"), load_before=before,
                       load_after=os.getloadavg()[0],
                       **{k: rec[k] for k in ("split_s", "newton_iterations", "energies", "failure")
                          if k in rec})
            rows.append(row)
            print(json.dumps(row))
    return compare_ranks(rows)


def compare_ranks(rows: list[dict]) -> list[dict]:
    """Each row against its case's 1-rank row: the speed-up, whether a multi-rank timing is
    meaningful (load ≤ QUIET_LOAD before and after it) and the energies' difference (printed)."""
    for r in rows:
        one = next((o for o in rows if o["case"] == r["case"] and o["ranks"] == 1), None)
        if r.get("ok") and one and one.get("ok") and r.get("time_s"):
            r["speedup_vs_1_rank"] = one["time_s"] / r["time_s"]
        if r["ranks"] > 1:
            loaded = max(r["load_before"], r["load_after"]) > QUIET_LOAD
            r["meaningful"] = not loaded
            if loaded:
                r["note"] = (f"not meaningful: load average {max(r['load_before'], r['load_after']):.2f}"
                             f" > {QUIET_LOAD} on {os.cpu_count()} cores")
            diff = _energy_difference(one, r) if one else None
            if diff is not None:
                r["energy_difference_vs_1_rank"] = diff
                r["energies_agree"] = diff <= ENERGY_AGREEMENT
                print(f"{r['case']}: {r['ranks']} ranks vs 1, energies differ by {diff:.3e} "
                      f"(relative; must be <= {ENERGY_AGREEMENT:g})")
    return rows


def _energy_difference(one: dict, other: dict) -> float | None:
    """max over frames |E_n − E_1| / max(|E_1|, 1) of two rows' energies (None if missing)."""
    a, b = one.get("energies"), other.get("energies")
    if not a or not b or len(a) != len(b) or any(v is None for v in a + b):
        return None
    return max(abs(x - y) / max(abs(x), 1.0) for x, y in zip(a, b))


TET_RUN_TAG = "TET_RUN "


def tet_run(size) -> None:
    """fem_skin's default solve of the tet box on this communicator (what ``rank_bench`` runs
    under mpirun); rank 0 prints the record after ``TET_RUN_TAG``."""
    mesh = SimMesh(grid_box(tuple(size), (LENGTH, 1.0, 1.0)))
    rec = _fem_skin_run(mesh)
    rec["cells"] = mesh.comm.allreduce(mesh.num_cells_owned)
    if mesh.comm.rank == 0:
        print(TET_RUN_TAG + json.dumps({k: v for k, v in rec.items() if k != "linear_solver_reason"}))


def _triangles(run_dir: Path, n_requested: int) -> int:
    """Triangles of the skin mesh actually built (the XDMF topology), else the requested count."""
    import re
    for xdmf in sorted(run_dir.rglob("raccoon*.xdmf")):
        m = re.search(r'NumberOfElements="(\d+)"', xdmf.read_text(errors="replace"))
        if m:
            return int(m.group(1))
    return n_requested


# -- driver -----------------------------------------------------------------------------------------
def run(out_dir: str | Path, large: bool = False, skin: bool = True, repeat: int = 1) -> dict:
    out = Path(out_dir)
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    load_start = os.getloadavg()
    sizes = TET_SIZES + (TET_SIZES_LARGE if large else [])
    tets = tet_bench(sizes, repeat)
    serial = comm.rank == 0 and comm.size == 1   # the subprocess benches start their own ranks
    skins = skin_bench(SKIN_TRIANGLES + (SKIN_TRIANGLES_LARGE if large else [])) \
        if skin and serial else []
    ranks = rank_bench(sizes[-1], skin=skin) if serial else []
    data = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "load_average_start": load_start, "load_average_end": os.getloadavg(),
            "ranks": comm.size, "tets": tets, "skin": skins, "mpi": ranks}
    if comm.rank == 0:
        (out / "bench.json").write_text(json.dumps(data, indent=1))
        _plot(out, tets, skins, ranks)
        print(f"wrote {out / 'bench.json'} and {out / 'bench.png'}")
    return data


def _plot(out, tets, skins, ranks):
    plt = pyplot()
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(17, 5))
    for solver in sorted({r["solver"] for r in tets}):
        sel = [r for r in tets if r["solver"] == solver]
        ok = [r for r in sel if r.get("converged")]
        line, = a.loglog([r["cells"] for r in ok], [r["total"] for r in ok], "o-", label=solver)
        for r in ok:
            sp = r.get("speedup_vs_fastest_plain")
            a.annotate(f"{sum(r['iterations'])} it, err {r['error']:.2e}"
                       + (f", {sp:.2f}x" if sp and "plain" not in r else ""), (r["cells"], r["total"]),
                       fontsize=7, textcoords="offset points", xytext=(4, -10))
        bad = [r for r in sel if not r.get("converged")]
        if bad:
            a.loglog([r["cells"] for r in bad], [r.get("total", 1.0) for r in bad], "x",
                     color=line.get_color(), ms=10, label=f"{solver}: FAILED")
    a.set_xlabel("tetrahedra")
    a.set_ylabel("t = Newton solve time, 3 load steps [s]")
    loads = [v for r in tets for v in (r.get("load_before"), r.get("load_after")) if v is not None]
    a.set_title("SNH box to 1.5x (err: lateral stretch vs closed form; x: vs fastest plain)"
                + (f"\nload {min(loads):.1f}-{max(loads):.1f}" if loads else ""), fontsize=9)
    a.grid(True, which="both", alpha=.3)
    a.legend(fontsize=7)
    ok = [r for r in skins if r.get("frame_s")]
    x = np.arange(len(skins))
    bottom = np.zeros(len(skins))
    for k in STACK:
        vals = np.array([_stacked(r.get("split_s", {}), k) for r in skins])
        b.bar(x, vals, bottom=bottom, label=k)
        bottom += vals
    for i, r in enumerate(skins):
        tag = f"{r.get('frame_s', float('nan')):.2f} s" if r.get("ok") else "FAILED"
        b.annotate(tag, (i, bottom[i]), ha="center", va="bottom", fontsize=8)
    b.set_xticks(x, [f"{r['triangles']} tris" for r in skins])
    if not skins:
        b.text(0.5, 0.5, "not run (--no-skin)", ha="center", transform=b.transAxes)
    b.set_ylabel("t = seconds per frame, mean of 8 (I/O stacked on top)")
    expo = ok[0].get("growth_exponent") if ok else None
    b.set_title("raccoon skin, serial" + (f": frame t ~ n^{expo:.2f}" if expo else ""), fontsize=9)
    b.legend(fontsize=7)
    cases = list(dict.fromkeys(r["case"] for r in ranks))
    width = 0.8 / max(len(RANKS), 1)
    for j, n in enumerate(RANKS):
        sel = [next((r for r in ranks if r["case"] == cs and r["ranks"] == n), {}) for cs in cases]
        vals = [r.get("time_s") or 0.0 for r in sel]
        xs = np.arange(len(cases)) + (j - (len(RANKS) - 1) / 2) * width
        c.bar(xs, vals, width, label=f"{n} rank{'s' if n > 1 else ''}")
        for xi, r, v in zip(xs, sel, vals):
            tag = "FAILED" if not r.get("ok") else (
                f"{r['speedup_vs_1_rank']:.2f}x" if n > 1 and "speedup_vs_1_rank" in r else f"{v:.2f} s")
            if r.get("meaningful") is False:
                tag += f"\nload {max(r['load_before'], r['load_after']):.1f}:\nnot meaningful"
            c.annotate(tag, (xi, v), ha="center", va="bottom", fontsize=8)
    c.set_xticks(np.arange(len(cases)), cases, fontsize=8)
    c.set_ylabel("t = tet box: solve s; raccoon: s per frame")
    c.set_title("1 vs 2 MPI ranks (1 thread each)", fontsize=9)
    c.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "bench.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/bench")
    ap.add_argument("--large", action="store_true", help="add the 70k-tet box and the 80k- and 320k-triangle skins")
    ap.add_argument("--no-skin", action="store_true", help="tet bench only")
    ap.add_argument("--repeat", type=int, default=1, help="tet rows: the fastest of N runs each")
    ap.add_argument("--tet-run", metavar="NX,NY,NZ", help=argparse.SUPPRESS)   # rank_bench's child
    args = ap.parse_args()
    if args.tet_run:
        tet_run([int(v) for v in args.tet_run.split(",")])
    else:
        run(args.out, large=args.large, skin=not args.no_skin, repeat=args.repeat)
