"""Run a scene: build the effects it names (and only those), step through its frames, write
XDMF + stats.json + PNG renders.

``Simulation.frames()`` is the one frame loop: ``run``, the demo report, the studies and the
tests consume it. It yields a ``FrameResult`` per frame; a frame whose solve fails is yielded with
its ``failure`` and ends the iteration (the state is the one before that frame).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.effects.base import Effect
from fem_skin.effects.context import BuildContext
from fem_skin.effects.registry import build_order, effect_class
from fem_skin.fem.mesh import SimMesh
from fem_skin.io.meshing import mesh_from_scene
from fem_skin.io.output import gather_input_order, write_json
from fem_skin.fem.problem import Material, Problem
from fem_skin.run.renders import FrameRenders
from fem_skin.io.run_folder import ResumeError, RunFolder, field_layout, gather_field, scene_hash
from fem_skin.run.scene import Scene, SceneError, load_scene
from fem_skin.solver.newton import Solver, SolverOptions
from fem_skin.solver.options import SolverError


@dataclass
class FrameResult:
    frame: int
    record: dict | None          # the frame's stats (None when it failed)
    failure: dict | None = None  # {"frame", "reason", "message"} of a failed solve

    @property
    def ok(self) -> bool:
        return self.failure is None


class Interrupted(BaseException):
    """A termination signal (SIGTERM) turned into an exception so a run records it (the CLI
    installs the handler); SIGINT arrives as KeyboardInterrupt."""

    def __init__(self, signal_name: str):
        super().__init__(signal_name)
        self.signal_name = signal_name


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
                                density=self._density_field())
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
        for eff in self.effects.values():
            for f in eff.line_search_filters():
                self.solver.add_line_search_filter(f)
        self.build = {"effects": built,
                      "forms": {"energies": list(self.problem.energies),
                                "python_terms": [term.name for term in self.problem.python_terms],
                                "compile_s": compile_s},
                      "mesh": {"cells": self.comm.allreduce(self.mesh.num_cells_owned),
                               "vertices": self.comm.allreduce(self.mesh.num_dofs_owned),
                               # inverted tets of the mesh file, flipped on reading (and logged)
                               "reoriented": self.comm.bcast(
                                   getattr(self.mesh.data, "reoriented", 0) if self.comm.rank == 0 else None)},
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
        t_cfg = self.scene.time
        sub = t_cfg["substeps"]
        if t_cfg["mode"] == "dynamic":
            return step * t_cfg["dt"] / sub
        return step / (t_cfg["frames"] * sub)

    def step(self, frame: int) -> dict:
        """One whole frame: every substep solved, the effects' frame hooks run, its record kept
        in ``stats``. Raises SolverError (the state before the failed substep restored)."""
        sub = self.scene.time["substeps"]
        iters, agg = 0, {"assembly": 0.0, "linear_solve": 0.0, "springs": 0.0}
        t0 = time.perf_counter()
        hook_time = 0.0
        effects = list(self.effects.values())
        self.solver.new_frame()
        for s in range(sub):
            t = self.load_parameter(frame * sub + s + 1)
            self.ctx.time.value = t
            th = time.perf_counter()
            for eff in effects:
                eff.before_solve(t)
            hook_time += time.perf_counter() - th
            try:
                st = self.solver.solve(step=f"frame {frame} substep {s}")
            except SolverError as e:
                e.args = (f"{self.scene.path}: {e.args[0]}",)
                raise
            iters += st.iterations
            agg["assembly"] += st.time_assembly
            agg["linear_solve"] += st.time_linear_solve
            agg["springs"] += st.time_springs
            th = time.perf_counter()
            for eff in effects:
                eff.after_solve(t)
            hook_time += time.perf_counter() - th
        rec = {"frame": frame, "newton_iterations": iters, "converged": True,
               "residual": st.residual, "energy": st.energy,
               "solver": {"linear_solver": st.linear_solver, "stop": st.stop},
               "time": {**agg, "hooks": hook_time, "total": time.perf_counter() - t0}}
        for eff in effects:
            _merge(rec, eff.frame_stats())
        for eff in effects:
            eff.after_frame(frame)
        self.stats.append(rec)
        return rec

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[FrameResult]:
        """Step frames start … stop−1, yielding each as it completes; a failed frame is yielded
        with its failure and ends the loop."""
        stop = self.scene.time["frames"] if stop is None else stop
        for frame in range(start, stop):
            try:
                rec = self.step(frame)
            except SolverError as e:
                yield FrameResult(frame, None, {"frame": frame, "reason": e.reason, "message": str(e)})
                return
            yield FrameResult(frame, rec)

    # -- a whole run ---------------------------------------------------------------------------
    def run(self, out_dir: str | Path, progress: bool = True, on_frame=None,
            resume: bool = False) -> list[Path]:
        """Every frame into ``out_dir`` (layout: fem_skin.io.run_folder), each completed frame
        durable before the next starts: its HDF5 file, a checkpoint, the XDMF index and
        stats.json. ``on_frame(FrameResult)`` is called after each frame is written.
        ``resume``: continue the run in ``out_dir`` from its last completed frame (the scene must
        be the same; a completed run is left as it is).

        A failed solve keeps the frames before it, records the failure in stats.json and raises
        SolverError; an interrupt (KeyboardInterrupt, ``Interrupted``) records it likewise and
        is re-raised. Returns the top-level files of ``out_dir``."""
        sc = self.scene
        frames = sc.time["frames"]
        folder = RunFolder(out_dir, sc.name, self.comm)
        renders = FrameRenders(self, folder)    # a png_field the scene lacks stops here
        key = scene_hash(sc)
        prev = folder.open(resume)
        if prev is not None and prev.get("status") == "complete" and prev.get("scene_hash") == key:
            self.stats = list(prev["frames"])
            if self.comm.rank == 0:
                print(f"{folder.dir}: all {frames} frames were completed already; nothing to do",
                      file=sys.stderr)
            return folder.listing()
        start = self._resume(folder, prev, key) if prev is not None else 0
        self._run_info = {"scene_hash": key, "resumed_from": start if resume else None}
        layouts = self._output_layouts() if sc.output["xdmf"] else []
        if layouts and self.comm.rank == 0:
            folder.write_mesh(self.mesh.data.points, self.mesh.data.cells)
        if self.comm.rank == 0 and progress:
            print(_build_summary(self.build), file=sys.stderr)
        if start == 0:
            write_json(folder.stats_path, self._stats_record("running", None), self.comm)
        failure = None
        from tqdm import tqdm
        try:
            with tqdm(total=frames, initial=start, desc=sc.name, unit="frame", file=sys.stderr,
                      dynamic_ncols=True, disable=not (progress and self.comm.rank == 0)) as bar:
                for res in self.frames(start):
                    if not res.ok:
                        failure = res.failure
                        if on_frame is not None:
                            on_frame(res)
                        break
                    ti = time.perf_counter()
                    t = float(self.ctx.time.value)
                    res.record["sim_time"] = t
                    self._write_frame(folder, layouts, res.frame, t)
                    renders.keep(res.frame)
                    folder.save_checkpoint(res.frame, self.checkpoint(), self.mesh)
                    res.record["time"]["io"] = time.perf_counter() - ti
                    folder.commit(self._stats_record("running", None),
                                  self._index_args(layouts) if layouts else None)
                    bar.update(1)
                    if on_frame is not None:
                        on_frame(res)
                    bar.set_postfix(newton=res.record["newton_iterations"], res=f"{res.record['residual']:.1e}")
        except (KeyboardInterrupt, Interrupted) as e:
            # No collective calls here: the ranks may be anywhere. stats.json on disk names the
            # frames whose files and checkpoints are complete; only the failure is added.
            name = e.signal_name if isinstance(e, Interrupted) else "SIGINT"
            folder.record_interrupt(name, sc.path, {**self._stats_record("running", None),
                                                    "frames_completed": 0, "frames": []})
            raise
        renders.finish()            # every kept frame on one colour range and one set of axes
        for eff in self.effects.values():
            eff.finish(folder.dir, len(self.stats))
        complete = failure is None
        write_json(folder.stats_path, self._stats_record("complete" if complete else "failed", failure),
                   self.comm)
        if complete:
            folder.drop_checkpoints()
        files = folder.listing()
        if failure is not None:
            raise SolverError(failure["message"], failure["reason"], failure["frame"], [])
        return files

    def _resume(self, folder: RunFolder, prev: dict, key: str) -> int:
        """Check that ``prev`` (the folder's stats.json) is this scene's run and restore the
        state after its last completed frame; returns the frame to continue from."""
        where = f"{folder.dir}: --resume"
        if prev.get("scene_hash") != key:
            raise ResumeError(f"{where}: the folder holds a run of another scene or other --set "
                              f"overrides ({prev.get('scene')}, scene hash "
                              f"{str(prev.get('scene_hash'))[:12]}; now {self.scene.path}, {key[:12]}); "
                              f"run without --resume to start over, or choose another --out")
        done = int(prev["frames_completed"])
        if done > 0:
            self.restore(folder.load_checkpoint(done - 1, self.mesh))
        self.stats = list(prev["frames"][:done])
        return done

    def _stats_record(self, status: str, failure) -> dict:
        return {"scene": str(self.scene.path), **self._run_info, "ranks": self.comm.size,
                "build": self.build, "frames_requested": self.scene.time["frames"],
                "frames_completed": len(self.stats), "status": status, "failure": failure,
                "frames": self.stats}

    def _output_layouts(self) -> list:
        """(Function, FieldLayout) of the displacement and every effect's output field."""
        out, names = [], set()
        for f in [self.problem.u, *self.output_fields()]:
            name = "displacement" if f is self.problem.u else f.name
            while name in names:
                name += "_"
            names.add(name)
            out.append((f, field_layout(self.mesh, f, name)))
        return out

    def _index_args(self, layouts):
        data = self.mesh.data
        frames = [(r["frame"], r["sim_time"]) for r in self.stats]
        return data.cells.shape, len(data.points), [fl for _, fl in layouts], frames

    def _write_frame(self, folder: RunFolder, layouts, frame: int, t: float):
        if layouts:
            data = self.mesh.data
            counts = {"Node": len(data.points), "Cell": len(data.cells)}
            arrays = {fl.name: gather_field(fl, f, self.comm, counts[fl.center]) for f, fl in layouts}
            if self.comm.rank == 0:
                folder.write_frame(frame, t, arrays)

    # -- checkpoints -----------------------------------------------------------------------------
    def checkpoint(self) -> dict:
        """This rank's state after a completed frame: everything the next frame reads (the
        displacement, each effect's checkpoint, what the solver keeps across frames). Keys
        "vertex/…" and "cell/…" are per local vertex / cell (fem_skin.io.run_folder stores them in
        input order), the others are the same on every rank."""
        state = {"vertex/u": self.problem.u.x.array.reshape(-1, 3).copy(),
                 "time": float(self.ctx.time.value),
                 **{f"solver.{k}": v for k, v in self.solver.state().items()}}
        for name, eff in self.effects.items():
            for k, v in eff.checkpoint().items():
                kind, _, rest = k.rpartition("/")
                state[f"{kind}/{name}.{rest}" if kind else f"{name}.{rest}"] = v
        return state

    def restore(self, state: dict) -> None:
        """Inverse of ``checkpoint``."""
        self.problem.u.x.array[:] = np.asarray(state["vertex/u"]).ravel()
        self.problem.u.x.scatter_forward()
        self.ctx.time.value = float(state["time"])
        # the one Solver of the run is kept across frames: only what it carries is restored
        self.solver.restore_state({k[len("solver."):]: v for k, v in state.items()
                                   if k.startswith("solver.")})
        for name, eff in self.effects.items():
            mine = {}
            for k, v in state.items():
                kind, _, rest = k.rpartition("/")
                if rest.startswith(name + "."):
                    mine[f"{kind}/{rest[len(name) + 1:]}" if kind else rest[len(name) + 1:]] = v
            eff.restore(mine)

    def displacement_input_order(self):
        return gather_input_order(self.mesh, self.problem.u_blocks)


def _build_summary(build: dict) -> str:
    effects = ", ".join(f"{e['name']} ({e['build_s']:.2f} s)" for e in build["effects"])
    forms = build["forms"]
    terms = ", ".join(forms["energies"] + forms["python_terms"])
    return f"built effects: {effects}; energies: {terms} (compiled in {forms['compile_s']:.2f} s)"


def _merge(rec, extra):
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(rec.get(k), dict):
            rec[k].update(v)
        else:
            rec[k] = v

