"""Models study: every constitutive model on the same problems, tets and membranes, same (E, ν).
Does each model meet its closed form, which keep volume as ν → ½, which survive large rotation
and inverted elements, and what does each cost in Newton iterations?

``fem-skin study models --out DIR`` writes ``models_*.csv``, ``models.json``, ``models.png``,
``models_robustness.png`` and ``summary.md``. Problems (E = 1, ν = 0.3 unless varied; biphasic
with stiff_youngs_modulus = 5, stretch_threshold = 1.2):

* uniaxial stretch and compression, λ from 1 up to 3 and down to 0.1 in steps (continuation),
  rollers on three faces, the rest traction-free: lateral stretch t, J and P₁₁ (the reaction on
  the pulled face) against each model's closed form (oracles/closed_forms.py); compression to
  10 % is the last step down;
* simple shear F = I + γ e₁e₂ᵀ to γ = 1 on the whole boundary: P₁₂ against dΨ/dγ;
* large rotation, no strain: a bar whose end faces turn rigidly by θ up to 180° (tets about the
  bar axis, membranes in their plane); the energy above rest must stay ≈ 0;
* volume preservation: J at λ = 1.5 and 0.7 for ν ∈ {0.3, 0.45, 0.49, 0.499, 0.4999};
* inversion: 1,000 random inverted single elements per model (random signed stretches with
  det F < 0, random rotations; the minimal statically determinate supports): recovered / stays
  inverted / refused, with iterations.

Energies are reported above each model's rest energy Ψ(I) (SNH's μ²/2λ', SNH-log's negative
offset), per unit rest volume (area). All meshes are homogeneous patch tests, so P1 is exact:
any gap to the closed form is the solver's or the model's, not the mesh's.

How to read ``models.png``: one row per element kind (tets, membranes). From the left: P₁₁ and
the traction-free lateral stretch against λ (lines the closed form, circles the FEM: a circle off
its line is a gap), P₁₂ under simple shear, and |J − 1| at λ = 1.5 against 0.5 − ν on log–log
axes (a model that keeps volume falls with 0.5 − ν). ``models_robustness.png``: the energy above
rest of the rigidly turned bar (it should stay at the floor), the outcome of the random inverted
elements per model, and the mean Newton iterations per model and problem.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from forms import models as model_registry
from oracles import closed_forms as cf
from studies.common import (elastic_problem, internal_force, machine, run_cases, solve_record,
                            write_csv, write_json)

E, NU = 1.0, 0.3
MODELS = list(model_registry.MODELS)
KINDS = ("tet", "membrane")
STRETCH_UP = [1.1, 1.2, 1.3, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0]
STRETCH_DOWN = [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1]
SHEAR = [0.1, 0.2, 0.4, 0.6, 0.8, 1.0]
ANGLES_DEG = [30, 60, 90, 120, 150, 180]
NUS = [0.3, 0.45, 0.49, 0.499, 0.4999]
VOLUME_STRETCHES = ([1.1, 1.2, 1.3, 1.4, 1.5], [0.9, 0.8, 0.7])
INVERSIONS = 1000
TOL = 1e-9


def options(**kw):
    from fem_skin.solver.options import SolverOptions
    # Direct LU on these tiny problems: the comparison is of the models, not of the linear
    # solvers (measured: "auto"'s LDLᵀ failed the set-up on 946 of 1,000 inverted co-rotated
    # tets, DIVERGED_PCSETUP_FAILED, where LU recovers them).
    return SolverOptions(**{"rtol": 1e-11, "atol": 1e-12, "max_iterations": 100,
                            "linear_solver": "mumps", **kw})


def dim_of(kind):
    return 3 if kind == "tet" else 2


# -- uniaxial --------------------------------------------------------------------------------------

def _uniaxial_mesh(kind):
    from fem_skin.fem.mesh import grid_box, grid_sheet
    return grid_box((2, 1, 1)) if kind == "tet" else grid_sheet((2, 2))


def uniaxial_path(model, kind, nu, stretches, E=E):
    """Continuation along `stretches` (from 1) with rollers on x = 0, y = 0 (z = 0; a sheet's z
    everywhere) and u_x = λ − 1 on x = 1: one row per step, stopping at the first failure."""
    from fem_skin.solver.newton import Solver
    p = elastic_problem(_uniaxial_mesh(kind), model, E, nu, cf.extra_of(model))
    X = p.mesh.X
    pull = fem.Constant(p.mesh.msh, 0.0)
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] < TOL), 0.0)
    p.add_dirichlet_component(0, np.flatnonzero(X[:, 0] > 1 - TOL), pull)
    p.add_dirichlet_component(1, np.flatnonzero(X[:, 1] < TOL), 0.0)
    p.add_dirichlet_component(2, np.flatnonzero(X[:, 2] < TOL) if kind == "tet"
                              else np.arange(len(X)), 0.0)
    p.compile()
    solver = Solver(p, options())
    d = dim_of(kind)
    rest = cf.rest_energy(model, d, E, nu, cf.extra_of(model))
    top, face = X[:, 1] > 1 - TOL, X[:, 0] > 1 - TOL
    rows = []
    for s in stretches:
        pull.value = s - 1.0
        rec = solve_record(solver, f"stretch {s}")
        t_ref, P_ref = cf.uniaxial_closed_form(model, d, s, E, nu, cf.extra_of(model))
        row = {"model": model, "kind": kind, "nu": nu, "stretch": s, **rec,
               "lateral_stretch": np.nan, "J": np.nan, "P11": np.nan,
               "energy_above_rest": np.nan, "lateral_spread": np.nan,
               "lateral_stretch_closed_form": t_ref, "J_closed_form": s * t_ref ** (d - 1),
               "P11_closed_form": P_ref, "energy_above_rest_closed_form":
                   cf.psi_sigma(model, [s] + [t_ref] * (d - 1), E, nu, cf.extra_of(model)) - rest}
        if rec["converged"]:
            t = 1 + p.u_blocks[top, 1].mean()
            # A homogeneous state has one lateral displacement on the whole y = 1 face; a
            # spread means the mesh found a lower, non-homogeneous state (localisation).
            row.update(lateral_stretch=t, J=s * t ** (d - 1),
                       lateral_spread=float(np.ptp(p.u_blocks[top, 1])),
                       P11=internal_force(p)[face, 0].sum(),   # rest face area (length) is 1
                       energy_above_rest=p.energy() - rest)
        rows.append(row)
        if not rec["converged"]:
            break
    return rows


def solve_uniaxial(name, spec):
    model, kind = spec["model"], spec["kind"]
    return {"rows": uniaxial_path(model, kind, NU, STRETCH_UP)
            + uniaxial_path(model, kind, NU, STRETCH_DOWN)}


def solve_volume(name, spec):
    model, kind, nu = spec["model"], spec["kind"], spec["nu"]
    up, down = VOLUME_STRETCHES
    rows = uniaxial_path(model, kind, nu, up) + uniaxial_path(model, kind, nu, down)
    return {"rows": [r for r in rows if r["stretch"] in (1.5, 0.7)]}


# -- simple shear ------------------------------------------------------------------------------------

def homogeneous_boundary_problem(model, kind, data):
    """Problem whose whole boundary follows a prescribed displacement field g (returned);
    a sheet's z is held everywhere (its interior has no out-of-plane stiffness at rest)."""
    from fem_skin.trimesh.topology import boundary_triangles
    p = elastic_problem(data, model, E, NU, cf.extra_of(model))
    X = p.mesh.X
    cells = p.mesh.data.cells
    if kind == "tet":
        on_boundary = np.unique(boundary_triangles(cells))
    else:
        edges = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), 1)
        uniq, count = np.unique(edges, axis=0, return_counts=True)
        on_boundary = np.unique(uniq[count == 1])
    blocks = p.mesh.dofs_of_input_vertices(on_boundary)
    g = fem.Function(p.V)
    p.add_dirichlet(blocks, g)
    if kind == "membrane":
        p.add_dirichlet_component(2, np.arange(len(X)), 0.0)
    p.compile()
    return p, g, X


def solve_shear(name, spec):
    from fem_skin.fem.mesh import grid_box, grid_sheet
    from fem_skin.solver.newton import Solver
    model, kind = spec["model"], spec["kind"]
    data = grid_box((2, 2, 2)) if kind == "tet" else grid_sheet((2, 2))
    p, g, X = homogeneous_boundary_problem(model, kind, data)
    solver = Solver(p, options())
    d = dim_of(kind)
    rest = cf.rest_energy(model, d, E, NU, cf.extra_of(model))
    top = X[:, 1] > 1 - TOL
    rows = []
    for gamma in SHEAR:
        shift = np.zeros_like(X)
        shift[:, 0] = gamma * X[:, 1]
        g.x.array[:] = shift.ravel()
        rec = solve_record(solver, f"shear {gamma}")
        psi_ref, P12_ref = cf.shear_closed_form(model, d, gamma, E, NU, cf.extra_of(model))
        row = {"model": model, "kind": kind, "gamma": gamma, **rec, "P12": np.nan,
               "energy_above_rest": np.nan, "P12_closed_form": P12_ref,
               "energy_above_rest_closed_form": psi_ref}
        if rec["converged"]:
            # Σ of the reactions on y = 1: ∫ P e_y over the face (side strips cancel pairwise).
            row.update(P12=internal_force(p)[top, 0].sum(), energy_above_rest=p.energy() - rest)
        rows.append(row)
        if not rec["converged"]:
            break
    return {"rows": rows}


# -- large rotation --------------------------------------------------------------------------------

def _rotation(theta, axis):
    c, s = np.cos(theta), np.sin(theta)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def solve_rotation(name, spec):
    """Bar [0, 3] × [0, 1] (× [0, 1]) whose end faces turn rigidly by θ: tets about the bar axis,
    membranes about z. The interior must follow as a rigid body."""
    from fem_skin.fem.mesh import grid_box, grid_sheet
    from fem_skin.solver.newton import Solver
    model, kind = spec["model"], spec["kind"]
    if kind == "tet":
        data, axis, centre = grid_box((6, 3, 3), (3.0, 1.0, 1.0)), "x", np.array([0, 0.5, 0.5])
    else:
        data, axis, centre = grid_sheet((6, 2), (3.0, 1.0)), "z", np.array([1.5, 0.5, 0.0])
    p = elastic_problem(data, model, E, NU, cf.extra_of(model))
    X = p.mesh.X
    ends = np.flatnonzero((X[:, 0] < TOL) | (X[:, 0] > 3 - TOL)).astype(np.int32)
    g = fem.Function(p.V)
    p.add_dirichlet(ends, g)
    if kind == "membrane":
        p.add_dirichlet_component(2, np.arange(len(X)), 0.0)
    p.compile()
    solver = Solver(p, options())
    d = dim_of(kind)
    volume = float(p.cellkin.measure.sum())
    rest = cf.rest_energy(model, d, E, NU, cf.extra_of(model)) * volume
    rows = []
    for deg in ANGLES_DEG:
        R = _rotation(np.radians(deg), axis)
        rigid = (X - centre) @ R.T + centre - X
        g.x.array[:] = rigid.ravel()
        rec = solve_record(solver, f"rotation {deg}")
        row = {"model": model, "kind": kind, "angle_deg": deg, **rec,
               "energy_above_rest": np.nan, "max_deviation_from_rigid": np.nan}
        if rec["converged"]:
            row.update(energy_above_rest=(p.energy() - rest) / volume,
                       max_deviation_from_rigid=float(np.abs(p.u_blocks - rigid).max()))
        rows.append(row)
        if not rec["converged"]:
            break
    return {"rows": rows}


# -- inversion -----------------------------------------------------------------------------------

def random_inverted_gradients(n, dim, rng):
    """n random F with det F < 0: signed stretches |σ| ∈ [0.2, 2] with an odd number of
    negative signs, between random rotations."""
    mags = rng.uniform(0.2, 2.0, (n, dim))
    signs = np.ones((n, dim))
    for i in range(n):
        k = rng.choice([1, 3]) if dim == 3 else 1
        signs[i, rng.choice(dim, size=k, replace=False)] = -1
    out = np.empty((n, dim, dim))
    for i in range(n):
        Q1, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
        Q2, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
        Q1 *= np.sign(np.linalg.det(Q1))
        Q2 *= np.sign(np.linalg.det(Q2))
        out[i] = Q1 @ np.diag(mags[i] * signs[i]) @ Q2.T
    return out


def _frame_positions(x):
    """Rigidly move a deformed simplex so vertex 0 is at the origin, vertex 1 on +x, vertex 2 in
    the xy-plane (y > 0): the positions the statically determinate supports allow."""
    e1 = x[1] - x[0]
    e1 /= np.linalg.norm(e1)
    if len(x) == 3:
        e2 = np.array([-e1[1], e1[0], 0.0])
        return (x - x[0]) @ np.array([e1, e2, [0, 0, 1.0]]).T
    w = x[2] - x[0]
    e2 = w - (w @ e1) * e1
    e2 /= np.linalg.norm(e2)
    return (x - x[0]) @ np.array([e1, e2, np.cross(e1, e2)]).T


OUTCOMES = ("recovered", "inverted", "collapsed", "stressed", "failed", "refused")


def classify(J, energy_above_rest):
    """A converged end state: back at rest (J > 0, no strain energy), still inverted, collapsed
    onto a point or a plane (|J| ≈ 0, the F = 0 equilibrium of simple SNH), or another stressed
    equilibrium. Solves that fail are "failed", inverted starts a model refuses "refused"."""
    if abs(J) < 1e-8:
        return "collapsed"
    if J < 0:
        return "inverted"
    return "recovered" if energy_above_rest < 1e-8 else "stressed"


def solve_inversion(name, spec):
    from fem_skin.fem.mesh import MeshData
    from fem_skin.solver.newton import Solver
    model, kind, count = spec["model"], spec["kind"], spec.get("count", INVERSIONS)
    d = dim_of(kind)
    if kind == "tet":
        Xr = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    else:
        Xr = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    p = elastic_problem(MeshData(Xr, np.arange(d + 1)[None], np.ones(1, np.int32)), model, E, NU,
                        cf.extra_of(model))
    X = p.mesh.X
    vid = [int(np.flatnonzero(np.all(np.isclose(X, v), axis=1))[0]) for v in Xr]
    # Vertex 0 fixed, vertex 1 on the x-axis, vertex 2 in the xy-plane (a sheet: every z held).
    p.add_dirichlet(np.array([vid[0]], np.int32), np.zeros(3))
    p.add_dirichlet_component(1, np.array([vid[1]]), 0.0)
    p.add_dirichlet_component(2, np.array(vid[1:] if kind == "membrane" else vid[1:3]), 0.0)
    p.compile()
    solver = Solver(p, options())
    rest = cf.rest_energy(model, d, E, NU, cf.extra_of(model)) * float(p.cellkin.measure.sum())
    rng = np.random.default_rng(spec.get("seed", 1))
    Fs = random_inverted_gradients(count, d, rng)
    rows = []
    for i, F in enumerate(Fs):
        Fe = np.eye(3)
        Fe[:d, :d] = F
        x = _frame_positions(Xr @ Fe.T)
        p.u.x.array[:] = 0.0
        p.u_blocks[vid] = x - Xr
        p.u.x.scatter_forward()
        rec = solve_record(solver, f"inverted sample {i}")
        if not rec["converged"] and rec["reason"] != "NONFINITE_START":
            # A failed factorisation can leave the KSP unusable (later solves report
            # ITERATING): every sample after a failure starts with a fresh solver.
            solver = Solver(p, options())
        outcome = "refused" if rec["reason"] == "NONFINITE_START" else "failed"
        J = np.nan
        if rec["converged"]:
            xc = Xr + p.u_blocks[vid]
            J = float(np.linalg.det((xc[1:] - xc[0])[:, :d]))
            outcome = classify(J, p.energy() - rest)
        rows.append({"model": model, "kind": kind, "sample": i, "outcome": outcome,
                     "converged": rec["converged"],
                     "J_final": J, "iterations": rec["iterations"], "reason": rec["reason"],
                     "total_s": rec["total_s"]})
    return {"rows": rows}


# -- the study -------------------------------------------------------------------------------------

SOLVERS = {"uniaxial": solve_uniaxial, "shear": solve_shear, "rotation": solve_rotation,
           "volume": solve_volume, "inversion": solve_inversion}


def make_cases(models=MODELS, kinds=KINDS, nus=NUS, inversions=INVERSIONS) -> dict:
    cases = {}
    for kind in kinds:
        for model in models:
            base = {"model": model, "kind": kind}
            for problem in ("uniaxial", "shear", "rotation"):
                cases[f"{problem}/{kind}/{model}"] = {"problem": problem, **base}
            for nu in nus:
                cases[f"volume/{kind}/{model}/{nu}"] = {"problem": "volume", "nu": nu, **base}
            cases[f"inversion/{kind}/{model}"] = {"problem": "inversion", "count": inversions,
                                                  **base}
    return cases


def solve_case(name, spec):
    return SOLVERS[spec["problem"]](name, spec)


def collect(results: dict) -> dict:
    """Rows per problem, plus the cost table (iterations and time per model per problem)."""
    tables = {k: [] for k in SOLVERS}
    cost = {}
    for name, res in results.items():
        problem = name.split("/")[0]
        tables[problem].extend(res["rows"])
        for r in res["rows"]:
            key = (problem, r["kind"], r["model"])
            c = cost.setdefault(key, {"problem": problem, "kind": r["kind"], "model": r["model"],
                                      "solves": 0, "failed": 0, "iterations": 0, "time_s": 0.0})
            c["solves"] += 1
            c["failed"] += not r["converged"]
            c["iterations"] += r["iterations"]
            c["time_s"] += r["total_s"]
    for c in cost.values():
        c["mean_iterations"] = c["iterations"] / max(c["solves"], 1)
    tables["cost"] = list(cost.values())
    return tables


def run(out_dir, comm: MPI.Comm = MPI.COMM_WORLD, cases: dict | None = None,
        full: bool = False) -> dict | None:
    out = Path(out_dir)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    t0 = time.perf_counter()
    # --full: ten times the inversion samples.
    cases = cases or make_cases(inversions=INVERSIONS * (10 if full else 1))
    results = run_cases(cases, solve_case, comm)
    if comm.rank != 0:
        return None
    tables = collect(results)
    for name, rows in tables.items():
        if rows:
            write_csv(out / f"models_{name}.csv", rows)
    meta = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "ranks": comm.size,
            "wall_s": time.perf_counter() - t0, "E": E, "nu": NU, "biphasic": cf.BIPHASIC}
    findings = conclusions(tables)
    write_json(out / "models.json", {"meta": meta, "findings": findings, **tables})
    from studies.models import report
    report.plot(out, tables)
    report.write_summary(out / "summary.md", tables, findings, meta)
    return tables


def conclusions(tables) -> dict:
    """The numbers the summary's sentences rest on."""
    f = {}
    uni = [r for r in tables["uniaxial"] if r["converged"] and np.isfinite(r["P11_closed_form"])
           and r["lateral_spread"] < 1e-8]
    f["non_homogeneous"] = {f"{r['kind']}/{r['model']}@{r['stretch']}":
                            {"energy_above_rest": r["energy_above_rest"],
                             "homogeneous_closed_form": r["energy_above_rest_closed_form"]}
                            for r in tables["uniaxial"]
                            if r["converged"] and r["lateral_spread"] >= 1e-8}
    f["uniaxial_max_rel_error"] = {
        f"{k}/{m}": max((abs(r["P11"] - r["P11_closed_form"]) / max(abs(r["P11_closed_form"]), 1e-12)
                         for r in uni if r["kind"] == k and r["model"] == m), default=np.nan)
        for k in KINDS for m in MODELS}
    f["uniaxial_failures"] = {f"{r['kind']}/{r['model']}": {"stretch": r["stretch"],
                                                          "reason": r["reason"]}
                              for r in tables["uniaxial"] if not r["converged"]}
    f["no_closed_form"] = sorted({f"{r['kind']}/{r['model']}@{r['stretch']}"
                                  for r in tables["uniaxial"]
                                  if not np.isfinite(r["P11_closed_form"])})
    comp = {f"{r['kind']}/{r['model']}": r for r in tables["uniaxial"]
            if r["stretch"] == 0.1 and r["converged"]}
    f["compression_10pct"] = {k: {"J": r["J"], "lateral_stretch": r["lateral_stretch"],
                                  "P11": r["P11"]} for k, r in comp.items()}
    vol = tables["volume"]
    f["volume_J_at_1.5_nu_0.4999"] = {f"{r['kind']}/{r['model']}": r["J"] for r in vol
                                      if r["stretch"] == 1.5 and r["nu"] == 0.4999}
    f["rotation_max_energy_above_rest"] = {}
    for r in tables["rotation"]:
        k = f"{r['kind']}/{r['model']}"
        v = abs(r["energy_above_rest"]) if r["converged"] else np.inf
        f["rotation_max_energy_above_rest"][k] = max(f["rotation_max_energy_above_rest"].get(k, 0), v)
    inv = {}
    for r in tables["inversion"]:
        c = inv.setdefault(f"{r['kind']}/{r['model']}", {**dict.fromkeys(OUTCOMES, 0),
                                                         "iterations": []})
        c[r["outcome"]] += 1
        if r["converged"]:
            c["iterations"].append(r["iterations"])
    for c in inv.values():
        its = c.pop("iterations")
        c["median_iterations"] = float(np.median(its)) if its else np.nan
        c["max_iterations"] = int(max(its)) if its else 0
    f["inversion"] = inv
    reasons = {}
    for r in tables["inversion"]:
        if r["outcome"] == "failed":
            key = f"{r['kind']}/{r['model']}: {r['reason'].split(' (')[0]}"
            reasons[key] = reasons.get(key, 0) + 1
    f["inversion_failures"] = reasons
    return f
