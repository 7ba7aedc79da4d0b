"""Skin preconditioners against size (issue 18 §3): Krylov iterations, set-up and solve seconds of
candidate linear solvers on the raccoon skin's own tangents (never tests).

The raccoon scene (``scenes/raccoon.toml``, exact tangent as the scene runs it: ``projected_newton
= false``) is run for a few frames at each size with the default linear solver; the systems (J, −R)
of the first Newton iterations are kept and each candidate solves them to ``RTOL`` from zero. The
iteration counts do not depend on the machine's load; the seconds do (each is the minimum of
``REPEATS``; the load average is printed with them).

Candidates: block-Jacobi ILU(1) GMRES (today's ``auto``); smoothed-aggregation GAMG with ILU
smoothing (bs 3, translations only: with the six rigid modes as near-nullspace its SOR, ILU and
point-block smoothers fail on singular coarse blocks of rank-deficient aggregates); BoomerAMG and
GAMG on the tangent rotated into per-vertex frames (t₁, t₂, n) (``rotated``: the stiff normal
spring k_n n nᵀ, which couples x, y, z at every vertex, becomes one diagonal entry, so point
smoothers see it; GAMG there with the rotated rigid modes); MUMPS Cholesky; additive Schwarz.

    python -m studies.bench.skin_precond --triangles 5000 19000 80000 [--frames 1] [--only NAME ...]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import scipy.sparse as sp
from petsc4py import PETSc

from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation
from fem_skin.solver import linear as LS
from studies.common import SCENES

RTOL = 1e-8
REPEATS = 2
GMRES = {"ksp_type": "gmres", "ksp_pc_side": "right"}
HYPRE = {**GMRES, "pc_type": "hypre", "pc_hypre_type": "boomeramg", "pc_hypre_boomeramg_strong_threshold": 0.5,
         "pc_hypre_boomeramg_coarsen_type": "HMIS", "pc_hypre_boomeramg_interp_type": "ext+i"}
# name → (PETSc options, rotated frame, rigid modes as near-nullspace)
CANDIDATES = {
    "gmres-ilu1": (LS.KSP_OPTIONS["gmres-ilu"], False, False),
    "gamg-ilu": ({**GMRES, "pc_type": "gamg", "mg_levels_ksp_type": "richardson", "mg_levels_pc_type": "ilu",
                  "mg_levels_ksp_max_it": 1}, False, False),
    "hypre-rotated": (HYPRE, True, False),
    "hypre-rotated-2sweeps": ({**HYPRE, "pc_hypre_boomeramg_grid_sweeps_all": 2}, True, False),
    "cg-hypre-rotated": ({**HYPRE, "ksp_type": "cg", "ksp_pc_side": "left"}, True, False),
    "gamg-rotated-rigid": ({**GMRES, "pc_type": "gamg"}, True, True),
    "asm1-ilu0": ({**GMRES, "pc_type": "asm", "pc_asm_overlap": 1, "pc_asm_blocks": 8, "sub_pc_type": "ilu"},
                  False, False),
    "mumps-cholesky": ({"ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"},
                       False, False),
}


def capture(n_triangles: int, frames: int, keep: int):
    """The raccoon at ``n_triangles`` for ``frames`` frames; (simulation, the first ``keep`` systems)."""
    systems = []
    solve = LS.LinearSolver.solve

    def keeping(self, r, d):
        if len(systems) < keep:
            systems.append((self.problem.A.copy(), r.copy()))
        return solve(self, r, d)
    LS.LinearSolver.solve = keeping
    try:
        sim = Simulation(load_scene(SCENES / "raccoon.toml", {
            "mesh": {"params": {"n_triangles": n_triangles}}, "time": {"frames": frames},
            "solver": {"linear_solver": "auto"}, "output": {"png_frames": [], "xdmf": False}}))
        for _ in sim.frames():
            pass
    finally:
        LS.LinearSolver.solve = solve
    return sim, systems


def vertex_frames(sim) -> PETSc.Mat:
    """P with Pᵀ J P the tangent in per-vertex frames (t₁, t₂, n), n the area-weighted normal of the
    current skin."""
    x = sim.mesh.X + sim.problem.u_blocks
    cd = sim.mesh.cell_dofs[:sim.mesh.num_cells]
    a = np.cross(x[cd[:, 1]] - x[cd[:, 0]], x[cd[:, 2]] - x[cd[:, 0]])
    nv = np.zeros_like(x)
    for j in range(3):
        np.add.at(nv, cd[:, j], a)
    nv /= np.linalg.norm(nv, axis=1)[:, None]
    t1 = np.cross(np.eye(3)[np.argmin(np.abs(nv), axis=1)], nv)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    R = np.stack([t1, np.cross(nv, t1), nv], axis=1)          # rows t₁, t₂, n per vertex
    N = len(x)
    Pt = sp.bsr_matrix((np.transpose(R, (0, 2, 1)), np.arange(N), np.arange(N + 1)), shape=(3 * N, 3 * N)).tocsr()
    P = PETSc.Mat().createAIJ(size=Pt.shape, csr=(Pt.indptr.astype(PETSc.IntType),
                                                  Pt.indices.astype(PETSc.IntType), Pt.data))
    P.setBlockSize(3)
    P.assemble()
    return P


def solve_with(name: str, A0, b, P, rigid):
    opts, rotated, with_rigid = CANDIDATES[name]
    A = A0.PtAP(P) if rotated else A0.copy()
    A.setBlockSize(3)
    if with_rigid:
        vecs = [v.duplicate() for v in rigid.getVecs()]
        for v, w in zip(rigid.getVecs(), vecs):
            (P.multTranspose(v, w) if rotated else v.copy(w))
        q, _ = np.linalg.qr(np.stack([w.array for w in vecs], 1))
        for w, col in zip(vecs, q.T):
            w.array[:] = col
        A.setNearNullSpace(PETSc.NullSpace().create(vectors=vecs))
    prefix = f"skinpc_{name.replace('-', '_')}_"
    po = PETSc.Options()
    for k, v in opts.items():
        po[prefix + k] = v
    ksp = PETSc.KSP().create()
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(A)
    ksp.setFromOptions()
    ksp.setTolerances(rtol=RTOL, atol=0.0, max_it=3000)
    br, x = b.duplicate(), b.duplicate()
    (P.multTranspose(b, br) if rotated else b.copy(br))
    best_setup = best_total = np.inf
    for _ in range(REPEATS):
        x.set(0.0)
        A.assemble()                       # counts as a new operator: the preconditioner is rebuilt
        ksp.setOperators(A)
        t0 = time.perf_counter()
        ksp.setUp()
        t1 = time.perf_counter()
        ksp.solve(br, x)
        t2 = time.perf_counter()
        best_setup, best_total = min(best_setup, t1 - t0), min(best_total, t2 - t0)
    u = b.duplicate()
    (P.mult(x, u) if rotated else x.copy(u))
    r = b.duplicate()
    A0.mult(u, r)
    r.axpy(-1.0, b)
    rec = dict(its=ksp.getIterationNumber(), reason=int(ksp.getConvergedReason()),
               true_rel_residual=float(r.norm() / b.norm()), setup_s=best_setup, total_s=best_total)
    ksp.destroy()
    A.destroy()
    for k in opts:
        po.delValue(prefix + k)
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, nargs="+", default=[5000, 19000, 80000])
    ap.add_argument("--frames", type=int, default=1)
    ap.add_argument("--systems", type=int, default=1, help="Newton systems kept per size")
    ap.add_argument("--only", nargs="*", choices=list(CANDIDATES), default=list(CANDIDATES))
    args = ap.parse_args(argv)
    for n in args.triangles:
        sim, systems = capture(n, args.frames, args.systems)
        P, rigid = vertex_frames(sim), LS.rigid_body_modes(sim.problem)
        for k, (A, b) in enumerate(systems):
            for name in args.only:
                try:
                    rec = solve_with(name, A, b, P, rigid)
                except PETSc.Error as e:
                    rec = dict(petsc_error=e.ierr)
                print(json.dumps(dict(triangles=sim.build["mesh"]["cells"], system=k, solver=name, **rec,
                                      load=os.getloadavg()[0])), flush=True)


if __name__ == "__main__":
    main()
