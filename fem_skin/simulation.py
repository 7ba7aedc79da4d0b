"""Run a scene: build the problem from the effects it names, step through its frames, write
XDMF + stats.json + PNG renders."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from dolfinx import fem
from dolfinx.io import XDMFFile
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin import compat, effects
from fem_skin.meshing import mesh_from_scene
from fem_skin.mesh import SimMesh
from fem_skin.output import StagedOutput, boundary_triangles, gather_input_order, render_png, write_json
from fem_skin.problem import Material, Problem
from fem_skin.scene import Scene, SceneError, load_scene
from fem_skin.solver import Solver, SolverOptions

# Effects are built in this order whatever order the scene lists them in: the rest maps first
# (retargeting, then activation along the retargeted fibers), so elasticity can wrap its energy
# in them; skin before elasticity (it provides the membrane reference normal that signs J);
# then elasticity, so later effects can see the materials.
BUILD_ORDER = ["retarget", "activation", "skin", "elasticity"]


class Simulation:
    def __init__(self, scene: Scene | str | Path, comm: MPI.Comm = MPI.COMM_WORLD):
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.comm = comm
        sc = self.scene
        self.mesh = SimMesh(mesh_from_scene(sc, comm), comm)
        self.materials = self._materials()
        solver_cfg = dict(sc.solver)
        q = solver_cfg.pop("quadrature_degree", 2)
        self.problem = Problem(self.mesh, quadrature_degree=q)
        t = sc.time
        self.ctx = effects.Context(sc, self.problem, self.mesh, self.materials,
                                   dt=fem.Constant(self.mesh.msh, PETSc.ScalarType(t["dt"] / t["substeps"])),
                                   time=fem.Constant(self.mesh.msh, PETSc.ScalarType(0.0)),
                                   density=self._density_field())
        order = {n: i for i, n in enumerate(BUILD_ORDER)}
        names = sorted(sc.effects, key=lambda n: (order.get(n, len(order)), list(sc.effects).index(n)))
        for name in names:
            effects.EFFECTS[name].build(self.ctx, sc.effects[name])
        self.problem.compile(projected_newton=solver_cfg.get("projected_newton", "adaptive"))
        self.solver = Solver(self.problem, SolverOptions(**solver_cfg))
        self.stats: list[dict] = []

    def _materials(self) -> list[Material]:
        out = []
        for i, m in enumerate(self.scene.materials):
            region = m.get("region")
            if isinstance(region, str):
                if region not in self.mesh.names:
                    raise SceneError(f"{self.scene.path}: key 'materials[{i}].region': the mesh has no "
                                     f"region {region!r} (regions: {sorted(self.mesh.names)})")
                region = self.mesh.names[region]
            extra = {k: v for k, v in m.items() if k not in
                     ("model", "youngs_modulus", "poisson_ratio", "density", "region")}
            out.append(Material(m["model"], m["youngs_modulus"], m["poisson_ratio"],
                                m.get("density", 1.0), region, extra))
        if len(out) > 1 and any(mat.region is None for mat in out):
            raise SceneError(f"{self.scene.path}: with several materials every one needs a 'region'")
        return out

    def _density_field(self):
        Q = compat.function_space(self.mesh.msh, "DG", 0)
        rho = fem.Function(Q, name="density")
        cd = compat.cell_dofs(Q)[:, 0]
        for mat in self.materials:
            cells = self.mesh.region_cells(mat.region)
            rho.x.array[cd[cells]] = mat.density
        return rho

    # -- stepping ------------------------------------------------------------------------------
    def step(self, frame: int) -> dict:
        t_cfg = self.scene.time
        sub = t_cfg["substeps"]
        dt = t_cfg["dt"] / sub
        iters, agg = 0, {"assembly": 0.0, "linear_solve": 0.0, "springs": 0.0}
        t0 = time.perf_counter()
        hook_time = 0.0
        for s in range(sub):
            step = frame * sub + s + 1
            # Dynamic: physical time. Static: a load parameter in (0, 1], reaching 1 at the end.
            t = step * dt if t_cfg["mode"] == "dynamic" else step / (t_cfg["frames"] * sub)
            self.ctx.time.value = t
            th = time.perf_counter()
            for hook in self.ctx.before_solve:
                hook(t)
            hook_time += time.perf_counter() - th
            self.problem.apply_bcs_to_state()
            st = self.solver.solve(step=f"frame {frame} substep {s}")
            iters += st.iterations
            agg["assembly"] += st.time_assembly
            agg["linear_solve"] += st.time_linear_solve
            agg["springs"] += st.time_springs
            th = time.perf_counter()
            for hook in self.ctx.after_solve:
                hook(t)
            hook_time += time.perf_counter() - th
        rec = {"frame": frame, "newton_iterations": iters, "converged": True,
               "residual": st.residual, "energy": st.energy,
               "time": {**agg, "hooks": hook_time, "total": time.perf_counter() - t0}}
        for extra in self.ctx.frame_stats:
            _merge(rec, extra())
        return rec

    def run(self, out_dir: str | Path, progress: bool = True) -> list[dict]:
        sc = self.scene
        out = StagedOutput(out_dir, self.comm)
        frames = sc.time["frames"]
        try:
            xdmf = None
            if sc.output["xdmf"]:
                xdmf = XDMFFile(self.comm, str(out.path(f"{sc.name}.xdmf")), "w")
                xdmf.write_mesh(self.mesh.msh)
            bar = _progress(frames, sc.name, progress and self.comm.rank == 0)
            png = {f % frames for f in sc.output["png_frames"]}
            self._write_frame(xdmf, out, -1, 0.0, png_title=None)
            for frame in range(frames):
                rec = self.step(frame)
                ti = time.perf_counter()
                self._write_frame(xdmf, out, frame, float(self.ctx.time.value),
                                  png_title=f"{sc.name}: frame {frame}" if frame in png else None)
                rec["time"]["io"] = time.perf_counter() - ti
                self.stats.append(rec)
                bar.update(1)
                bar.set_postfix(newton=rec["newton_iterations"], res=f"{rec['residual']:.1e}")
            bar.close()
            if xdmf is not None:
                xdmf.close()
            for finish in self.ctx.finish:
                finish(out, len(self.stats))
            write_json(out.path("stats.json"), {"scene": str(sc.path), "frames": self.stats,
                                                "ranks": self.comm.size}, self.comm)
        except BaseException:
            if xdmf is not None:
                xdmf.close()
            out.abort()
            raise
        return out.commit()

    def _write_frame(self, xdmf, out, frame, t, png_title):
        if xdmf is not None and frame >= 0:
            xdmf.write_function(self.problem.u, t)
            for f in self.ctx.output_fields:
                xdmf.write_function(f, t)
        if png_title:
            pts = gather_input_order(self.mesh, self.mesh.X + self.problem.u_blocks)
            if self.comm.rank == 0:
                tris = boundary_triangles(self.mesh.data.cells)
                render_png(out.path(f"{self.scene.name}_frame{frame:04d}.png"), pts, tris, png_title,
                           view=tuple(self.scene.output.get("png_view", (25.0, -60.0))))

    def displacement_input_order(self):
        return gather_input_order(self.mesh, self.problem.u_blocks)


def _merge(rec, extra):
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(rec.get(k), dict):
            rec[k].update(v)
        else:
            rec[k] = v


class _NoBar:
    def update(self, n): pass
    def set_postfix(self, **k): pass
    def close(self): pass


def _progress(total, name, enabled):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm
    return tqdm(total=total, desc=name, unit="frame", file=sys.stderr, dynamic_ncols=True)
