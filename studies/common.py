"""Shared helpers of the studies, the demo and the benchmarks: the repository's paths, the plotting
backend, round-robin cases over ranks, per-cell geometry, the independent penetration check, glyph
renders, CSV/JSON writers, direct problems and Richardson extrapolation."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.trimesh.topology import boundary_triangles
from fem_skin.run.renders import cell_gradients  # noqa: F401 (the studies' name for it)
from fem_skin.io.png import pyplot  # noqa: F401  (the one Agg helper; studies import it from here)

ROOT = Path(__file__).resolve().parent.parent     # the repository
SCENES = ROOT / "scenes"


def prepare_meshes(meshes, comm: MPI.Comm):
    """Generate (or find cached) gmsh meshes once, collectively, before cases split over ranks
    (rank 0 runs gmsh, so two ranks never write the same cache file)."""
    from meshes import gmsh_shapes
    for generator, params in meshes:
        if generator in gmsh_shapes.BUILDERS:
            gmsh_shapes.generate(generator, comm=comm, **params)


def run_cases(cases: dict, solve, comm: MPI.Comm, meshes=()) -> dict:
    """solve(name, spec) for each case on the rank that owns it (round-robin, COMM_SELF
    solves); the results, in case order, on rank 0 (None elsewhere). `meshes`, a list of
    (generator, params), are generated collectively first."""
    prepare_meshes(meshes, comm)
    mine = {}
    for i, (name, spec) in enumerate(cases.items()):
        if i % comm.size == comm.rank:
            t0 = time.perf_counter()
            mine[name] = solve(name, spec)
            mine[name]["wall_s"] = time.perf_counter() - t0
    parts = comm.gather(mine, root=0)
    if comm.rank != 0:
        return None
    merged = {k: v for p in parts for k, v in p.items()}
    return {name: merged[name] for name in cases}


def tet_volumes(x_cells: np.ndarray) -> np.ndarray:
    return np.linalg.det(x_cells[:, 1:] - x_cells[:, :1]) / 6.0


def penetration(x: np.ndarray, bones, t: float) -> float:
    """Deepest muscle vertex inside any bone at time t (0 when none is inside): a vertex is inside
    where its generalised winding number against the posed bone exceeds ½, and its depth is its
    distance to that bone's surface. Independent of the contact barrier it checks."""
    from fem_skin.trimesh.closest_point import closest_point
    from fem_skin.contact.bones import winding_number
    depth = 0.0
    for b in bones:
        xb = b.vertices(t)
        inside = winding_number(x, xb, b.faces) > 0.5
        if inside.any():
            depth = max(depth, float(closest_point(xb, b.faces, x[inside]).distance.max()))
    return depth


def render_fibers(path: Path, points: np.ndarray, cells: np.ndarray, fibers: np.ndarray,
                  title: str, view=(22.0, -65.0), max_glyphs: int = 500, color_by=None,
                  color_label: str = ""):
    """Translucent boundary surface with headless fiber glyphs at the cell centroids.

    `points` and `fibers` are the (deformed) input-order vertices and per-cell fiber directions
    (already pushed forward, F d / |F d|). Glyphs are coloured by |d_x| (alignment with the muscle
    axis) unless `color_by` (per cell) is given.
    """
    plt = pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tris = boundary_triangles(cells)
    c = points[cells].mean(axis=1)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(c), size=min(max_glyphs, len(c)), replace=False)
    size = (points.max(0) - points.min(0)).max()
    length = 0.6 * np.cbrt(np.abs(tet_volumes(points[cells])).mean()) * 2.5
    length = min(length, 0.05 * size) if length > 0 else 0.03 * size
    d = fibers[pick] * length / 2
    val = np.abs(fibers[pick, 0]) if color_by is None else np.asarray(color_by)[pick]
    fig = plt.figure(figsize=(6.4, 4.8), dpi=100)
    ax = fig.add_subplot(111, projection="3d")
    ax.add_collection3d(Poly3DCollection(points[tris], facecolors=(0.75, 0.72, 0.68, 0.12),
                                         edgecolors=(0.4, 0.4, 0.4, 0.08), linewidths=0.2))
    norm = plt.Normalize(val.min(), max(val.max(), val.min() + 1e-12))
    cols = plt.cm.plasma(norm(val))
    ax.quiver(*(c[pick] - d).T, *(2 * d).T, colors=cols, arrow_length_ratio=0.0, linewidths=1.1)
    sm = plt.cm.ScalarMappable(norm=norm, cmap="plasma")
    fig.colorbar(sm, ax=ax, shrink=0.55, label=color_label or "|fiber · x̂|")
    lo, hi = points.min(0), points.max(0)
    mid, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - r, mid[0] + r); ax.set_ylim(mid[1] - r, mid[1] + r)
    ax.set_zlim(mid[2] - r, mid[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(*view)
    ax.set_axis_off()
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_csv(path: Path, rows: list[dict]):
    keys = list(rows[0])
    lines = [",".join(keys)] + [",".join(_fmt(r[k]) for k in keys) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def _fmt(v):
    return f"{v:.8g}" if isinstance(v, float) else str(v)


# -- direct problems (no scene): the models and accuracy studies ----------------------------------

def elastic_problem(data, model: str, E: float, nu: float, extra=None, comm=MPI.COMM_SELF,
                    quadrature_degree: int = 2):
    """A Problem with one material over the whole mesh `data` (MeshData), not yet compiled."""
    from fem_skin.fem.mesh import SimMesh
    from fem_skin.fem.problem import Material, Problem
    p = Problem(SimMesh(data, comm), quadrature_degree=quadrature_degree)
    p.add_elasticity([Material(model, E, nu, extra=dict(extra or {}))])
    return p


def internal_force(p) -> np.ndarray:
    """∂Π/∂u per owned block with the Dirichlet rows kept: where the body is held, the reaction."""
    from petsc4py import PETSc
    from fem_skin.fem.compat import fpetsc
    b = fpetsc.create_vector(p.R_c)
    fpetsc.assemble_vector(b, p.R_c)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    out = b.getArray().reshape(-1, 3).copy()
    b.destroy()
    return out


def solve_record(solver, step) -> dict:
    """One solve as a flat record: converged, reason, iterations and the wall-time split."""
    from petsc4py import PETSc
    from fem_skin.solver.options import SolverError
    t0 = time.perf_counter()
    failed = {"converged": False, "assembly_s": 0.0, "linear_s": 0.0}
    try:
        st = solver.solve(step)
    except SolverError as e:
        return {**failed, "reason": e.reason, "iterations": max(len(e.residuals) - 1, 0),
                "total_s": time.perf_counter() - t0}
    except (PETSc.Error, np.linalg.LinAlgError) as e:
        # A non-finite state reached PETSc or the Hessian projection mid-solve (no SolverError
        # raised): a failure of this case, recorded with what broke.
        what = f"PETSC_ERROR_{e.ierr}" if isinstance(e, PETSc.Error) else f"LINALG_ERROR ({e})"
        return {**failed, "reason": what, "iterations": -1, "total_s": time.perf_counter() - t0}
    return {"converged": True, "reason": st.reason, "iterations": st.iterations,
            "assembly_s": st.time_assembly, "linear_s": st.time_linear_solve,
            "total_s": st.time_total}


def write_json(path: Path, data):
    import json
    path.write_text(json.dumps(data, indent=1, default=float))


def machine() -> str:
    """CPU model and core count, for the figures' captions."""
    import os
    import platform
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} cores"


def richardson(h, f) -> tuple[float, float]:
    """(f∞, observed order p) of f = f∞ + C hᵖ through the three finest points of a sequence
    (any refinement ratios; Celik et al. 2008). Non-monotone sequences give (finest f, nan)."""
    from scipy.optimize import brentq
    h, f = np.asarray(h, float), np.asarray(f, float)
    keep = np.isfinite(f)
    h, f = h[keep], f[keep]
    if len(h) < 3:
        return (float(f[np.argmin(h)]) if len(h) else np.nan), np.nan
    i = np.argsort(h)[:3]
    (h1, h2, h3), (f1, f2, f3) = h[i], f[i]
    e21, e32 = f2 - f1, f3 - f2
    if e21 == 0 or e32 / e21 <= 0:
        return float(f1), np.nan

    def mismatch(p):
        return (h3 ** p - h2 ** p) / (h2 ** p - h1 ** p) - e32 / e21

    lo, hi = 0.05, 8.0
    if mismatch(lo) * mismatch(hi) > 0:
        return float(f1), np.nan
    p = brentq(mismatch, lo, hi, xtol=1e-12)
    C = e21 / (h2 ** p - h1 ** p)
    return float(f1 - C * h1 ** p), float(p)
