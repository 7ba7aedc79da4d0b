"""Accuracy study: what each knob buys in error and costs in time, on problems with non-trivial
reference answers (studies.md §1, §2, §4–6).

``fem-skin study accuracy --out DIR [--full]`` writes ``accuracy.csv``, ``accuracy.json``,
``accuracy.png`` (error vs time per knob, log–log, observed orders), ``accuracy_pareto.png``,
``accuracy_locking.png`` and ``summary.md``.

Problems and their references:

* **Cook's membrane** (E = 1, ν = 1/3, thickness 1, dead shear load F = 0.5 in two load steps,
  SNH): u_y at (48, 52). Plane-stress membranes and tet plates (one hex layer, z = 0 a symmetry
  plane), n = 4 … 32 per
  edge (64 with ``--full``); reference: Richardson extrapolation of the three finest meshes of the
  same element kind. Check: at F = 10⁻³ (linear regime) the membrane's extrapolated u_y / F
  against the small-strain literature value 23.96.
* **Cantilever under its own weight** (L = 1, square section h = L/12, ν = 0, β = ρgAL³/EI = 4,
  four load steps): tip deflection v/L. Meshes (12k, k, k) hexes × 6 tets, k = 1 … 4 (6 with
  ``--full``); reference: the elastica value 0.42516 (the 3D answer differs by O((h/L)²));
  check: extrapolation of the FE sequence (P1 tets are far from asymptotic in bending).
  The model knob runs here, where every rotation-invariant model with the same small-strain E
  tends to the same answer.
* **Activated bicep** (scenes/bicep.toml, a = 0.4): origin–insertion length ratio L/L0 at mesh
  sizes h = 0.03, 0.0225, 0.016875 (and 0.0127 with ``--full``); reference: extrapolation.
* **Swinging bar** (dynamic, backward Euler): a stiff bar hinged at one end edge, released
  horizontally; the time its centre of mass passes under the hinge (a quarter period) at frame
  dt = 0.04 s with 1 … 8 substeps (16 with ``--full``); reference: extrapolation in the step;
  check: the rigid physical pendulum K(sin(θ₀/2))/ω.

Knobs (one at a time, the rest at their defaults): h, quadrature degree, Newton rtol,
linear-solver rtol (CG + BoomerAMG with a fixed ksp_rtol), exact / projected / adaptive Newton,
model, substeps. Locking: SNH tets in plane strain (u_z = 0) at n = 16 against P2 plain-dolfinx
references for ν → ½; plane-stress membranes beside them.

Times are the solver's (assembly, linear solve, other), FFCx compilation and mesh building
excluded; one run per setting (the machine is shared, so ±30 %).

How to read ``accuracy.png``: one panel per knob, relative error against solver time on log–log
axes, each point labelled with its setting. For h and substeps the legend gives the observed
order in h and in time. For the solver knobs (quadrature, Newton rtol, linear rtol) the error is
against the default run on the same mesh, and the dashed line is that mesh's discretisation
error: tightening a knob below it only costs time. The last panel draws the Pareto fronts of
Cook's membrane (grey: a run another beats in both time and error). ``accuracy_locking.png``:
the error of P1 against the P2 references as ν → ½, tets in plane strain beside membranes.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from forms import models as model_registry
from oracles.closed_forms import extra_of
from studies.accuracy import cook
from studies.accuracy.levels import (BETA, BICEP_H, BICEP_H_FULL, CANTILEVER_K, CANTILEVER_K_FULL,
                                     CANTILEVER_STEPS, COOK_FORCE, COOK_LINEAR_FORCE, COOK_LINEAR_N,
                                     COOK_N, COOK_N_FULL, COOK_STEPS, KNOB_BICEP_H, KNOB_K,
                                     KNOB_N, LOCKING_NU, SLENDERNESS, SWING,
                                     SWING_SUBSTEPS, SWING_SUBSTEPS_FULL)
from studies.common import (SCENES, elastic_problem, machine, richardson, run_cases, solve_record,
                            write_csv, write_json)

MODELS = sorted(model_registry.MODELS)


def options(spec):
    from fem_skin.solver.options import SolverOptions
    kw = {"rtol": spec.get("rtol", 1e-9), "max_iterations": 100,
          "projected_newton": spec.get("newton", "adaptive"),
          "linear_solver": spec.get("linear_solver", "auto")}
    if "rtol" in spec:
        kw["atol"] = 0.0                     # the knob alone decides when Newton stops
    if "ksp_rtol" in spec:
        kw["linear_solver"] = "cg-hypre"
        kw["petsc_options"] = {"ksp_rtol": spec["ksp_rtol"]}
    return SolverOptions(**kw)


def _accumulate(total, rec):
    for k in ("iterations", "assembly_s", "linear_s", "total_s"):
        total[k] = total.get(k, 0) + rec[k]
    total["converged"] = total.get("converged", True) and rec["converged"]
    total["reason"] = rec["reason"]
    return total


# -- Cook's membrane -------------------------------------------------------------------------------

def solve_cook(spec):
    from fem_skin.solver.newton import Solver
    kind, n = spec["kind"], spec["n"]
    nu = spec.get("nu", 1 / 3)
    data = cook.cook_mesh(kind, n)
    model = spec.get("model", "snh")
    p = elastic_problem(data, model, 1.0, nu, extra_of(model),
                        quadrature_degree=spec.get("quadrature", 2))
    load = cook.DeadLoad(p.mesh, cook.edge_load(data, spec.get("force", COOK_FORCE)))
    p.add_python_term(load)
    X = p.mesh.X
    p.add_dirichlet(np.flatnonzero(np.isclose(X[:, 0], 0.0)).astype(np.int32), np.zeros(3))
    if kind == "membrane" or spec.get("plane_strain"):
        p.add_dirichlet_component(2, np.arange(len(X)), 0.0)
    else:
        # z = 0 is a symmetry plane (half of a plate of twice the thickness): the plate thins
        # freely (plane stress) but cannot buckle out of its plane under the shear load, which
        # it does when free (measured: Newton then lands on different equilibria per setting).
        p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] < 1e-9), 0.0)
    p.compile(projected_newton=spec.get("newton", "adaptive"))
    solver = Solver(p, options(spec))
    steps = spec.get("steps", COOK_STEPS)
    total = {}
    for k in range(1, steps + 1):
        load.scale = k / steps
        _accumulate(total, solve_record(solver, f"load step {k}"))
        if not total["converged"]:
            break
    value = float(p.u_blocks[cook.tip_blocks(p.mesh), 1].mean()) if total["converged"] else np.nan
    return {**total, "value": value, "cells": len(data.cells), "dofs": 3 * p.mesh.num_dofs,
            "h": 48.0 / n}


# -- cantilever under its own weight ------------------------------------------------------------

def solve_cantilever(spec):
    from fem_skin.fem.mesh import grid_box
    from fem_skin.solver.newton import Solver
    k, model = spec["k"], spec.get("model", "snh")
    L, h = 1.0, 1.0 / SLENDERNESS
    data = grid_box((SLENDERNESS * k, k, k), (L, h, h))
    p = elastic_problem(data, model, 1.0, 0.0, extra_of(model),
                        quadrature_degree=spec.get("quadrature", 2))
    # β = ρ g A L³ / (E I) = 12 ρ g L³ / (E h²), ρ = E = 1.
    g_full = BETA * h ** 2 / (12 * L ** 3)
    g = fem.Constant(p.mesh.msh, PETSc.ScalarType((0.0, 0.0, 0.0)))
    p.add_energy("gravity", -ufl.dot(g, p.u) * p.dx)
    X = p.mesh.X
    p.add_dirichlet(np.flatnonzero(X[:, 0] < 1e-9).astype(np.int32), np.zeros(3))
    p.compile(projected_newton=spec.get("newton", "adaptive"))
    solver = Solver(p, options(spec))
    total = {}
    for step in range(1, CANTILEVER_STEPS + 1):
        g.value = (0.0, 0.0, -g_full * step / CANTILEVER_STEPS)
        _accumulate(total, solve_record(solver, f"load step {step}"))
        if not total["converged"]:
            break
    tip = X[:, 0] > L - 1e-9
    value = float(-p.u_blocks[tip, 2].mean() / L) if total["converged"] else np.nan
    return {**total, "value": value, "cells": len(data.cells), "dofs": 3 * p.mesh.num_dofs,
            "h": h / k}


def scene_frames(sim, total: dict):
    """Yield each completed frame of `sim`, summing its Newton iterations and time split into
    `total`; a failed frame marks `total` failed and ends the loop."""
    total.update(iterations=0, assembly_s=0.0, linear_s=0.0, total_s=0.0, converged=True,
                 reason="CONVERGED")
    for res in sim.frames():
        if not res.ok:
            total.update(converged=False, reason=res.failure["reason"])
            return
        t = res.record["time"]
        total["iterations"] += res.record["newton_iterations"]
        total["assembly_s"] += t["assembly"]
        total["linear_s"] += t["linear_solve"]
        total["total_s"] += t["total"]
        yield res


# -- activated bicep -------------------------------------------------------------------------------

def _bicep_overrides(spec):
    return {"mesh": {"params": {"h": spec["h"]}},
            "solver": {"projected_newton": spec.get("newton", False)}}


def solve_bicep(spec):
    from fem_skin.io.output import gather_input_order
    from fem_skin.run.scene import load_scene
    from fem_skin.run.simulation import Simulation
    sim = Simulation(load_scene(SCENES / "bicep.toml", _bicep_overrides(spec)), MPI.COMM_SELF)
    mesh = sim.mesh
    L0 = np.ptp(gather_input_order(mesh, mesh.X)[:, 0])
    total = {}
    for _ in scene_frames(sim, total):
        pass
    x = gather_input_order(mesh, mesh.X + sim.problem.u_blocks)
    value = float(np.ptp(x[:, 0]) / L0) if total["converged"] else np.nan
    return {**total, "value": value, "cells": len(mesh.data.cells), "dofs": 3 * mesh.num_dofs,
            "h": spec["h"]}


# -- swinging bar ----------------------------------------------------------------------------------

SWING_SCENE = """name = "swinging_bar"
[mesh]
generator = "grid_box"
params = {{ n = [10, 1, 1], size = [{length}, {height}, {height}] }}
[[materials]]
model = "snh"
youngs_modulus = {E}
poisson_ratio = 0.3
density = {density}
[time]
mode = "dynamic"
frames = {frames}
dt = {dt}
substeps = {substeps}
[effects.elasticity]
[effects.inertia]
mass = "lumped"
[effects.gravity]
g = [0.0, 0.0, -{g}]
[[effects.attachments]]
where = "(x[0] < 1e-9) and (x[2] < 1e-9)"
"""


def pendulum_quarter_period(points, cells):
    """K(sin(θ₀/2))/ω of the rigid physical pendulum with the mesh's lumped masses, hinged on
    the y-axis, released from rest: θ₀ the start angle of the centre of mass from below."""
    from scipy.special import ellipk
    vol = np.abs(np.linalg.det(points[cells[:, 1:]] - points[cells[:, :1]])) / 6
    m = np.zeros(len(points))
    np.add.at(m, cells.ravel(), np.repeat(vol / 4, 4))
    r = points[:, [0, 2]]
    com = (m[:, None] * r).sum(0) / m.sum()
    inertia = float((m * (r ** 2).sum(1)).sum())
    d = float(np.linalg.norm(com))
    omega = np.sqrt(m.sum() * SWING["g"] * d / inertia)
    theta0 = np.arctan2(com[0], -com[1])
    return float(ellipk(np.sin(theta0 / 2) ** 2) / omega), m


def solve_swing(spec, scene_dir: Path):
    from fem_skin.io.output import gather_input_order
    from fem_skin.run.scene import load_scene
    from fem_skin.run.simulation import Simulation
    path = scene_dir / f"swing_{spec['substeps']}.toml"
    path.write_text(SWING_SCENE.format(frames=25, substeps=spec["substeps"], **SWING))
    sim = Simulation(load_scene(path), MPI.COMM_SELF)
    mesh = sim.mesh
    X = gather_input_order(mesh, mesh.X)
    quarter, m = pendulum_quarter_period(X, mesh.data.cells)
    total = {}
    t_prev, x_prev, crossing = 0.0, float((m * X[:, 0]).sum() / m.sum()), np.nan
    for res in scene_frames(sim, total):
        x = gather_input_order(mesh, mesh.X + sim.problem.u_blocks)
        x_com, t_now = float((m * x[:, 0]).sum() / m.sum()), (res.frame + 1) * SWING["dt"]
        if x_com <= 0.0:
            # The centre of mass passes under the hinge between the last two frames.
            crossing = t_prev + (t_now - t_prev) * x_prev / (x_prev - x_com)
            break
        t_prev, x_prev = t_now, x_com
    return {**total, "value": crossing, "check": quarter, "cells": len(mesh.data.cells),
            "dofs": 3 * mesh.num_dofs, "h": SWING["dt"] / spec["substeps"]}


# -- locking --------------------------------------------------------------------------------------

def solve_locking(spec):
    """P1 at n = 16 under a small load (linear regime) against P2 references at n = 16/32/64."""
    plane = "stress" if spec["kind"] == "membrane" else "strain"
    res = solve_cook({**spec, "n": KNOB_N, "force": COOK_LINEAR_FORCE, "steps": 1,
                      "plane_strain": plane == "strain"})
    refs = [cook.linear_reference(n, spec["nu"], plane, force=COOK_LINEAR_FORCE)
            for n in (16, 32, 64)]
    ref, order = richardson([48 / 16, 48 / 32, 48 / 64], refs)
    return {**res, "reference": ref, "reference_order": order}


# -- the study ------------------------------------------------------------------------------------

def make_cases(full: bool = False) -> dict:
    c = {}
    for kind in ("membrane", "tet"):
        for n in COOK_N + (COOK_N_FULL if full else []):
            c[f"cook/{kind}/h/n{n}"] = {"problem": "cook", "kind": kind, "n": n, "knob": "h"}
    for n in COOK_LINEAR_N:
        c[f"cook_linear/membrane/h/n{n}"] = {"problem": "cook", "kind": "membrane", "n": n,
                                             "knob": "h", "force": COOK_LINEAR_FORCE, "steps": 1}
    base = {"problem": "cook", "kind": "tet", "n": KNOB_N}
    for q in (1, 4):
        c[f"cook/tet/quadrature/{q}"] = {**base, "knob": "quadrature", "quadrature": q}
    for rtol in (1e-1, 1e-2, 1e-4, 1e-6, 1e-8, 1e-10):
        c[f"cook/tet/newton_rtol/{rtol:g}"] = {**base, "knob": "newton_rtol", "rtol": rtol}
    for ksp in (1e-1, 1e-2, 1e-4, 1e-6, 1e-8):
        c[f"cook/tet/linear_rtol/{ksp:g}"] = {**base, "knob": "linear_rtol", "ksp_rtol": ksp}
    for mode in (False, True):
        c[f"cook/tet/newton/{mode}"] = {**base, "knob": "newton", "newton": mode}
    for k in CANTILEVER_K + (CANTILEVER_K_FULL if full else []):
        c[f"cantilever/tet/h/k{k}"] = {"problem": "cantilever", "kind": "tet", "k": k, "knob": "h"}
    for model in MODELS[1:]:
        c[f"cantilever/tet/model/{model}"] = {"problem": "cantilever", "kind": "tet", "k": KNOB_K,
                                              "knob": "model", "model": model}
    for mode in (False, True):
        c[f"cantilever/tet/newton/{mode}"] = {"problem": "cantilever", "kind": "tet",
                                              "k": KNOB_K, "knob": "newton", "newton": mode}
    for h in BICEP_H + (BICEP_H_FULL if full else []):
        c[f"bicep/tet/h/{h}"] = {"problem": "bicep", "kind": "tet", "h": h, "knob": "h"}
    for mode in ("adaptive", True):
        c[f"bicep/tet/newton/{mode}"] = {"problem": "bicep", "kind": "tet", "h": KNOB_BICEP_H,
                                         "knob": "newton", "newton": mode}
    for s in SWING_SUBSTEPS + (SWING_SUBSTEPS_FULL if full else []):
        c[f"swing/tet/substeps/{s}"] = {"problem": "swing", "kind": "tet", "substeps": s,
                                        "knob": "substeps"}
    for kind in ("tet", "membrane"):
        for nu in LOCKING_NU:
            c[f"locking/{kind}/nu/{nu}"] = {"problem": "locking", "kind": kind, "nu": nu,
                                            "knob": "nu"}
    return c


def meshes_of(cases):
    from fem_skin.run.scene import load_scene
    out = []
    for spec in cases.values():
        if spec["problem"] == "bicep":
            m = load_scene(SCENES / "bicep.toml", _bicep_overrides(spec)).mesh
            out.append((m["generator"], m["params"]))
    return out


def run(out_dir, comm: MPI.Comm = MPI.COMM_WORLD, cases: dict | None = None,
        full: bool = False) -> list | None:
    out = Path(out_dir)
    scene_dir = out / "scenes"
    if comm.rank == 0:
        scene_dir.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    t0 = time.perf_counter()
    cases = cases or make_cases(full)
    solvers = {"cook": solve_cook, "cantilever": solve_cantilever, "bicep": solve_bicep,
               "swing": lambda s: solve_swing(s, scene_dir), "locking": solve_locking}
    results = run_cases(cases, lambda name, spec: solvers[spec["problem"]](spec), comm,
                        meshes_of(cases))
    if comm.rank != 0:
        return None
    from studies.accuracy import report
    rows, refs = report.rows_with_errors(cases, results)
    write_csv(out / "accuracy.csv", rows)
    meta = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "ranks": comm.size,
            "wall_s": time.perf_counter() - t0, "full": full}
    write_json(out / "accuracy.json", {"meta": meta, "references": refs, "runs": rows})
    report.plot(out, rows, refs)
    report.write_summary(out / "summary.md", rows, refs, meta)
    return rows
