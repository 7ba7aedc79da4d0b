"""Run a scene: build the effects it names (and only those) and step through its frames.

``Simulation.frames()`` is the one frame loop: ``run``, the demo report, the studies and the
tests consume it. It yields a ``FrameResult`` per frame; a frame whose solve fails is yielded with
its ``failure`` and ends the iteration (the state is the one before that frame). Writing a run
into its folder (XDMF + stats.json + PNG renders, each frame durable) and continuing it from a
checkpoint is ``fem_skin.run.durable``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from pathlib import Path
from typing import Iterator

import numpy as np
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.config import fields
from fem_skin.fem import compat
from fem_skin.effects.base import Effect
from fem_skin.effects.context import BuildContext
from fem_skin.effects.registry import build_order, effect_class
from fem_skin.fem.mesh import SimMesh
from fem_skin.io.meshing import mesh_from_scene
from fem_skin.io.output import gather_input_order
from fem_skin.fem.problem import Material, Problem
from fem_skin.run import durable
from fem_skin.run.scene import Scene, SceneError, load_scene
from fem_skin.solver.newton import Solver
from fem_skin.solver.options import SolverOptions
from fem_skin.solver.options import SolverError

# A failed static solve with moving bones is retried in halves of its load step, this deep at most
MAX_LOAD_HALVINGS = 3


# A tet whose volume ratio is this close to 0 has collapsed (SNH under extreme compression
# converges to J = 6e-32, a saddle of its energy): the frame fails (Simulation.check_state).
COLLAPSED_J = 1e-8


@dataclass
class FrameResult:
    frame: int
    record: dict | None          # the frame's stats (None when it failed)
    failure: dict | None = None  # {"frame", "reason", "message", …details} of a failed solve

    @property
    def ok(self) -> bool:
        return self.failure is None


class Simulation:
    """Handles: ``effects`` (name → Effect, in build order), ``problem``, ``solver``, ``mesh``,
    ``materials``, ``build`` (what was built and how long it took)."""

    def __init__(self, scene: Scene | str | Path, comm: MPI.Comm = MPI.COMM_WORLD):
        t_start = time.perf_counter()
        self.scene = sc = scene if isinstance(scene, Scene) else load_scene(scene)
        self.comm = comm
        self.mesh = SimMesh(mesh_from_scene(sc, comm), comm)
        self.materials = self._materials()
        solver_cfg = dict(sc.solver)
        self.problem = Problem(self.mesh, quadrature_degree=solver_cfg.pop("quadrature_degree", 2))
        t = sc.time
        self.ctx = BuildContext(sc, self.mesh, self.problem, self.materials,
                                dt=fem.Constant(self.mesh.msh, PETSc.ScalarType(t["dt"] / t["substeps"])),
                                time=fem.Constant(self.mesh.msh, PETSc.ScalarType(0.0)),
                                density=self._density_field(),
                                usd_input=getattr(self.mesh.data, "usd", None))
        self.effects: dict[str, Effect] = self.ctx.effects
        built = []
        for name in build_order(sc.effects):
            t0 = time.perf_counter()
            self.effects[name] = effect_class(name)(self.ctx, sc.effects[name])
            built.append({"name": name, "build_s": time.perf_counter() - t0})
        t0 = time.perf_counter()
        self.problem.compile(projected_newton=solver_cfg.get("projected_newton", "adaptive"))
        compile_s = time.perf_counter() - t0
        try:
            self.solver = Solver(self.problem, SolverOptions(**solver_cfg))
        except ValueError as e:         # options PETSc refuses, checked before any solve
            raise SceneError(f"{sc.path}: {e}") from None
        try:
            for eff in self.effects.values():     # once: the run keeps this Solver (a resume too)
                for f in eff.line_search_filters():
                    self.solver.add_line_search_filter(f)
                for m in eff.prescribed_motions():
                    self.solver.add_prescribed_motion(m)
                if eff.solve_accuracy() is not None:
                    self.solver.require_update_below(eff.solve_accuracy())
        except ValueError as e:         # a solver method that cannot take them
            raise SceneError(f"{sc.path}: {e}") from None
        self.build = {"effects": built,
                      "forms": {"energies": list(self.problem.energies),
                                "python_terms": [term.name for term in self.problem.python_terms],
                                "compile_s": compile_s},
                      "mesh": {"cells": self.comm.allreduce(self.mesh.num_cells_owned),
                               "vertices": self.comm.allreduce(self.mesh.num_dofs_owned),
                               # which mesh exactly (gmsh may mesh a shape differently elsewhere)
                               "sha256": self.comm.bcast(
                                   self.mesh.data.fingerprint() if self.comm.rank == 0 else None),
                               # inverted tets of the mesh file, flipped on reading (and logged)
                               "reoriented": self.comm.bcast(
                                   getattr(self.mesh.data, "reoriented", 0) if self.comm.rank == 0 else None)},
                      "usd_input": self.ctx.usd_input,
                      "total_s": time.perf_counter() - t_start}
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
            if region is not None and self.comm.allreduce(len(self.mesh.region_cells(region))) == 0:
                raise SceneError(f"{self.scene.path}: key 'materials[{i}].region': region {m['region']!r} "
                                 f"has no cells in the mesh")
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
            rho.x.array[cd[self.mesh.region_cells(mat.region)]] = mat.density
        return rho

    def output_fields(self) -> list:
        return [f for eff in self.effects.values() for f in eff.output_fields()]

    # -- stepping ------------------------------------------------------------------------------
    def load_parameter(self, step: int) -> float:
        """Physical time (dynamic) or a load parameter in (0, 1] reaching 1 at the end (static)."""
        return fields.load_parameter(self.scene.time, step)

    def check_state(self, frame: int) -> None:
        """A converged frame is still no answer when its displacement is not finite, or when a
        tet has collapsed (|J| <= COLLAPSED_J: no model gives a stress there, σ = P Fᵀ / J, and
        the von Mises field is NaN): SolverError NON_FINITE / COLLAPSED_CELLS, the frame
        failed. Inverted tets (J < 0) are states the inversion-safe models represent."""
        u = self.problem.u_blocks
        where = f"{self.scene.path}: frame {frame}"
        if self.comm.allreduce(int(not np.isfinite(u[: self.mesh.num_dofs_owned]).all())):
            raise SolverError(f"{where}: the displacement is not finite", "NON_FINITE", frame, [])
        if self.mesh.dim != 3:
            return
        x = (self.mesh.X + u)[self.mesh.cell_dofs[: self.mesh.num_cells_owned]]
        X = self.mesh.X[self.mesh.cell_dofs[: self.mesh.num_cells_owned]]
        J = np.linalg.det(x[:, 1:] - x[:, :1]) / np.linalg.det(X[:, 1:] - X[:, :1])
        mine = self.mesh.cell_input[: self.mesh.num_cells_owned][np.abs(J) <= COLLAPSED_J]
        found = np.sort(np.concatenate(self.comm.allgather(mine)))
        if len(found):
            shown = ", ".join(map(str, found[:5])) + (f" (and {len(found) - 5} more)" if len(found) > 5 else "")
            raise SolverError(f"{where}: {len(found)} tets collapsed to |J| <= {COLLAPSED_J:g} "
                              f"(elements {shown}): no model gives a stress at J = 0; the answer "
                              f"is not physical (a smaller load step, a model that resists "
                              f"compression such as snh_log or neohookean, or a finer mesh)",
                              "COLLAPSED_CELLS", frame, [])

    def step(self, frame: int) -> dict:
        """One whole frame: every substep solved, the effects' frame hooks run, its record kept
        in ``stats``. Raises SolverError (the state before the failed substep restored)."""
        sub = self.scene.time["substeps"]
        iters, agg = 0, {"assembly": 0.0, "linear_solve": 0.0, "springs": 0.0}
        t0 = time.perf_counter()
        hook_time = 0.0
        effects = list(self.effects.values())
        self.solver.new_frame()
        self._halvings = 0
        for s in range(sub):
            ta, tb = self.load_parameter(frame * sub + s), self.load_parameter(frame * sub + s + 1)
            for st in self._solves(f"frame {frame} substep {s}", ta, tb, 0):
                iters += st.iterations
                agg["assembly"] += st.time_assembly
                agg["linear_solve"] += st.time_linear_solve
                agg["springs"] += st.time_springs
                hook_time += st.hooks
        self.check_state(frame)
        rec = {"frame": frame, "newton_iterations": iters, "converged": True,
               "load_halvings": self._halvings,
               "residual": st.residual, "energy": st.energy,
               "solver": {"linear_solver": st.linear_solver, "stop": st.stop},
               "time": {**agg, "hooks": hook_time, "total": time.perf_counter() - t0}}
        for eff in effects:
            _merge(rec, eff.frame_stats())
        for eff in effects:
            eff.after_frame(frame)
        self.stats.append(rec)
        return rec

    def _solves(self, step: str, t0: float, t1: float, depth: int):
        """The solve at t1 from the state at t0, the effects' hooks around it; yields its
        SolveStats (``hooks``: the hooks' seconds). A static solve with prescribed motions
        (contact's bones) that fails for any reason but a blocked motion is tried again as two
        halves, t0 → (t0 + t1)/2 → t1, down to 2^-MAX_LOAD_HALVINGS of the load step (IPC's
        answer to a step too large: a smaller one). Why: a large step can lead Newton into a
        basin whose equilibrium has tets inside out, where the InversionGuard stalls it
        (bicep_bone, time.frames = 2: frame 1 stalls; its halves converge, J ≥ 0.25 as with
        6 frames). The iterations of a failed try count in the frame's. Raises the last
        failure."""
        self.ctx.time.value = t1
        th = time.perf_counter()
        for eff in self.effects.values():
            eff.before_solve(t1)
        hooks = time.perf_counter() - th
        try:
            st = self.solver.solve(step=step + (f" (t = {t1:.6g})" if depth else ""))
        except SolverError as e:
            if (depth >= MAX_LOAD_HALVINGS or self.scene.time["mode"] != "static"
                    or not self.solver.motions or e.reason.startswith("DIVERGED_MOTION_BLOCKED")):
                e.args = (f"{self.scene.path}: {e.args[0]}",)
                raise
            self._halvings += 1
            tm = 0.5 * (t0 + t1)
            yield _failed_try(e, hooks)
            yield from self._solves(step, t0, tm, depth + 1)
            yield from self._solves(step, tm, t1, depth + 1)
            return
        th = time.perf_counter()
        for eff in self.effects.values():
            eff.after_solve(t1)
        st.hooks = hooks + time.perf_counter() - th
        yield st

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[FrameResult]:
        """Step frames start … stop−1, yielding each as it completes; a failed frame is yielded
        with its failure and ends the loop."""
        stop = self.scene.time["frames"] if stop is None else stop
        for frame in range(start, stop):
            try:
                rec = self.step(frame)
            except SolverError as e:
                yield FrameResult(frame, None, {"frame": frame, "reason": e.reason, "message": str(e),
                                                **e.details})
                return
            yield FrameResult(frame, rec)

    # -- a whole run, durable ----------------------------------------------------------------
    def run(self, out_dir: str | Path, progress: bool = True, on_frame=None,
            resume: bool = False, force: bool = False) -> list[Path]:
        """Every frame into ``out_dir``, each completed frame durable before the next starts;
        ``resume`` continues the run there, ``force`` writes into a non-empty folder that is not
        a run's (fem_skin.run.durable.DurableRun.run says how). Returns the top-level files of
        ``out_dir``."""
        return durable.DurableRun(self, out_dir).run(progress, on_frame, resume, force)

    def checkpoint(self) -> dict:
        """This rank's state after a completed frame (fem_skin.run.durable.checkpoint)."""
        return durable.checkpoint(self)

    def restore(self, state: dict) -> None:
        """Inverse of ``checkpoint``."""
        durable.restore(self, state)

    def displacement_input_order(self):
        return gather_input_order(self.mesh, self.problem.u_blocks)


def _failed_try(e: SolverError, hooks: float):
    """What a failed try adds to its frame's record: its Newton iterations and hook time."""
    return SimpleNamespace(iterations=max(len(e.residuals) - 1, 0), time_assembly=0.0,
                           time_linear_solve=0.0, time_springs=0.0, hooks=hooks)


def _merge(rec, extra):
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(rec.get(k), dict):
            rec[k].update(v)
        else:
            rec[k] = v

