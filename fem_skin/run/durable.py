"""Durable runs: a Simulation's frames into a run folder, every completed frame on disk before the
next starts, and a run continued from its last completed frame (``--resume``).

``DurableRun.run`` is ``Simulation.run``: per frame it writes the frame's fields (HDF5), keeps its
render, saves a checkpoint and then commits stats.json and the XDMF index, so stats.json never
names a frame whose files are incomplete (layout and atomic writes: fem_skin.io.run_folder). A
failed solve or an interrupt is recorded in stats.json with the frames before it.

``checkpoint`` / ``restore`` say what a checkpoint holds: the displacement, the time, the solver's
``state()`` and each effect's checkpoint, their keys prefixed with the owner's name.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from fem_skin.io.provenance import code_commit
from fem_skin.io.run_folder import ResumeError, RunFolder, field_layout, gather_field, scene_hash
from fem_skin.run.hold import hold
from fem_skin.run.interrupt import Interrupted
from fem_skin.run.renders import FrameRenders
from fem_skin.config.schema import SceneError
from fem_skin.solver.options import SolverError


# -- what a checkpoint holds -----------------------------------------------------------------------
def checkpoint(sim) -> dict:
    """This rank's state of ``sim`` (a Simulation) after a completed frame: everything the next
    frame reads (the displacement, each effect's checkpoint, what the solver keeps across
    frames). Keys "vertex/…" and "cell/…" are per local vertex / cell (fem_skin.io.run_folder
    stores them in input order), the others are the same on every rank."""
    state = {"vertex/u": sim.problem.u.x.array.reshape(-1, 3).copy(),
             "time": float(sim.ctx.time.value),
             **_prefixed("solver", sim.solver.state())}
    for name, eff in sim.effects.items():
        state.update(_prefixed(name, eff.checkpoint()))
    return state


def restore(sim, state: dict) -> None:
    """Inverse of ``checkpoint``. The one Solver of a run is kept across frames
    (``Solver.new_frame`` drops what a checkpoint cannot hold), so only what it carries is
    restored into it (``Solver.restore_state``)."""
    sim.problem.u.x.array[:] = np.asarray(state["vertex/u"]).ravel()
    sim.problem.u.x.scatter_forward()
    sim.ctx.time.value = float(state["time"])
    sim.solver.restore_state(_owned_by("solver", state))
    for name, eff in sim.effects.items():
        eff.restore(_owned_by(name, state))


def _prefixed(owner: str, state: dict) -> dict:
    """``owner``'s state under checkpoint keys: "kind/key" → "kind/owner.key", "key" → "owner.key"."""
    out = {}
    for k, v in state.items():
        kind, _, rest = k.rpartition("/")
        out[f"{kind}/{owner}.{rest}" if kind else f"{owner}.{rest}"] = v
    return out


def _owned_by(owner: str, state: dict) -> dict:
    """Inverse of ``_prefixed``: the entries of ``state`` that belong to ``owner``."""
    mine = {}
    for k, v in state.items():
        kind, _, rest = k.rpartition("/")
        if rest.startswith(owner + "."):
            mine[f"{kind}/{rest[len(owner) + 1:]}" if kind else rest[len(owner) + 1:]] = v
    return mine


# -- a run into a folder ---------------------------------------------------------------------------
# The failure reason of a run that ended on something other than a solve (``failure.reason``).
END_REASONS = {SceneError: "INPUT_ERROR", OSError: "IO_ERROR", MemoryError: "OUT_OF_MEMORY"}


class DurableRun:
    """``sim`` (a Simulation) run into ``out_dir`` (layout: fem_skin.io.run_folder)."""

    def __init__(self, sim, out_dir: str | Path):
        self.sim = sim
        self.folder = RunFolder(out_dir, sim.scene.name, sim.comm)
        self.run_info: dict = {}

    def run(self, progress: bool = True, on_frame=None, resume: bool = False,
            force: bool = False) -> list[Path]:
        """Every frame, each durable before the next starts; ``on_frame(FrameResult)`` is
        called after each frame is written. ``resume``: continue the run in the folder from its
        last completed frame (the scene must be the same; a completed run is left as it is).
        ``force``: write into a non-empty folder that is not a fem-skin run folder.

        Every way the run ends after the folder is opened leaves a final status in stats.json:
        ``complete``; ``failed`` with the failure (a failed solve, a frame that is no answer, an
        input error found while running, an I/O error such as a full disk), re-raised as
        SolverError, SceneError or OSError; ``interrupted`` (KeyboardInterrupt, ``Interrupted``),
        re-raised. Returns the top-level files of the folder."""
        sim, folder = self.sim, self.folder
        sc, comm = sim.scene, sim.comm
        frames = sc.time["frames"]
        renders = FrameRenders(sim, folder)     # a png_field the scene lacks stops here
        key = scene_hash(sc)
        prev = folder.open(resume, force, sc.inputs())
        if prev is not None and prev.get("status") == "complete" and prev.get("scene_hash") == key:
            sim.stats = list(prev["frames"])
            if comm.rank == 0:
                print(f"{folder.dir}: all {frames} frames were completed already; nothing to do",
                      file=sys.stderr)
            return folder.listing()
        start = self._resume(prev, key) if prev is not None else 0
        self.run_info = {"scene_hash": key, "resumed_from": start if resume else None}
        # The frame files are what the XDMF index and a USD export both read.
        layouts = self._output_layouts() if sc.output["xdmf"] or sc.output["usd"] else []
        index = bool(layouts) and sc.output["xdmf"]
        # What the run writes, in the manifest before it is written (fem_skin.io.run_folder).
        folder.claim(folder.stats_path, *([folder.index] if index else []),
                     *([folder.mesh_file] if layouts else []),
                     *([self._usd_path()] if sc.output["usd"] else []),
                     *renders.outputs(), *[folder.dir / f for e in sim.effects.values()
                                           for f in e.output_files()])
        folder.claim_dirs(*([folder.frames_dir] if layouts else []), folder.ckpt_dir,
                          *([renders.dir] if renders.frames else []))
        if start < frames:
            folder.claim(*folder.frame_files(start, bool(layouts)), *renders.kept_files(start))
        initial = {**self._stats_record("running", None), "frames_completed": 0, "frames": []}
        failure = None
        try:
            folder.write_stats(self._stats_record("running", None))
            if layouts and comm.rank == 0:
                folder.write_mesh(sim.mesh.data)
            if comm.rank == 0 and progress:
                print(_build_summary(sim.build), file=sys.stderr)
            from tqdm import tqdm
            with tqdm(total=frames, initial=start, desc=sc.name, unit="frame", file=sys.stderr,
                      dynamic_ncols=True, disable=not (progress and comm.rank == 0)) as bar:
                for res in sim.frames(start):
                    if res.ok:
                        res.failure = self._make_durable(res, layouts, renders)
                    if not res.ok:
                        failure = res.failure
                        if on_frame is not None:
                            on_frame(res)
                        break
                    bar.update(1)
                    if on_frame is not None:
                        on_frame(res)
                    hold(f"frame-{res.frame}", comm.rank)     # tests only (fem_skin.run.hold)
                    bar.set_postfix(newton=res.record["newton_iterations"], res=f"{res.record['residual']:.1e}")
            renders.finish()            # every kept frame on one colour range and one set of axes
            for eff in sim.effects.values():
                eff.finish(folder.dir, len(sim.stats))
        except (KeyboardInterrupt, Interrupted) as e:
            # No collective calls here: the ranks may be anywhere. stats.json on disk names the
            # frames whose files and checkpoints are complete; only the failure is added.
            name = e.signal_name if isinstance(e, Interrupted) else "SIGINT"
            mpi = "" if comm.size == 1 else " (mpirun passes SIGINT and SIGTERM to the ranks as SIGTERM)"

            def message(frame):
                where = (f"during frame {frame}" if frame < frames
                         else "after the last frame (renders and outputs)")
                return f"{sc.path}: interrupted by {name} {where}{mpi}"
            folder.record_end("interrupted", "INTERRUPTED", message, initial)
            raise
        except Exception as e:
            reason = next((r for t, r in END_REASONS.items() if isinstance(e, t)), "ERROR")
            text = str(e) if reason != "ERROR" else f"{type(e).__name__}: {e}"
            folder.record_end("failed", reason, lambda frame: text, initial)
            raise
        complete = failure is None
        final = self._stats_record("complete" if complete else "failed", failure)
        folder.write_stats(final)
        if complete:
            folder.drop_checkpoints(final)
        if sc.output["usd"] and sim.stats:
            self._export_usd()
        files = folder.listing()
        if failure is not None:
            raise SolverError(failure["message"], failure["reason"], failure["frame"], [])
        return files

    def _make_durable(self, res, layouts, renders: FrameRenders) -> dict | None:
        """A completed frame onto disk, in the order that keeps the folder consistent: its
        fields, its render, its checkpoint, then stats.json and the XDMF index naming it (and,
        ahead, what the next frame writes). A frame whose fields are not finite is not written:
        its failure is returned (and its record dropped)."""
        sim, folder = self.sim, self.folder
        ti = time.perf_counter()
        t = float(sim.ctx.time.value)
        res.record["sim_time"] = t
        bad = self._write_frame(layouts, res.frame, t)
        if bad is not None:
            sim.stats.pop()
            return {"frame": res.frame, "reason": "NON_FINITE_FIELD",
                    "message": f"{sim.scene.path}: frame {res.frame}: {bad}"}
        renders.keep(res.frame)
        folder.save_checkpoint(res.frame, checkpoint(sim), sim.mesh)
        res.record["time"]["io"] = time.perf_counter() - ti
        nxt = res.frame + 1
        ahead = ([*folder.frame_files(nxt, bool(layouts)), *renders.kept_files(nxt)]
                 if nxt < sim.scene.time["frames"] else [])
        folder.commit(self._stats_record("running", None),
                      self._index_args(layouts) if layouts and sim.scene.output["xdmf"] else None, ahead)
        return None

    def _resume(self, prev: dict, key: str) -> int:
        """Check that ``prev`` (the folder's stats.json) is this scene's run and restore the
        state after its last completed frame; returns the frame to continue from."""
        sim, folder = self.sim, self.folder
        where = f"{folder.dir}: --resume"
        if prev.get("scene_hash") != key:
            raise ResumeError(f"{where}: the folder holds a run of another scene or other --set "
                              f"overrides ({prev.get('scene')}, scene hash "
                              f"{str(prev.get('scene_hash'))[:12]}; now {sim.scene.path}, {key[:12]}); "
                              f"run without --resume to start over, or choose another --out")
        done = int(prev["frames_completed"])
        if done > 0:
            try:
                restore(sim, folder.load_checkpoint(done - 1, sim.mesh))
            except ResumeError:
                raise
            except (KeyError, ValueError, IndexError, TypeError) as e:
                raise ResumeError(f"{where}: checkpoint {folder.dir / 'checkpoint'} of frame "
                                  f"{done - 1} does not hold this scene's state "
                                  f"({type(e).__name__}: {e}); start over in a new --out, or with "
                                  f"--force") from None
        sim.stats = list(prev["frames"][:done])
        return done

    def _stats_record(self, status: str, failure) -> dict:
        sim = self.sim
        # name, time and scene_config (the validated scene with its overrides) let an export
        # rebuild what the run had (bones at each frame's time, time codes) from the folder alone.
        return {"scene": str(sim.scene.path), "name": sim.scene.name, **self.run_info,
                "commit": code_commit(), "ranks": sim.comm.size,
                "build": sim.build, "time": sim.scene.time, "scene_config": sim.scene.raw,
                "frames_requested": sim.scene.time["frames"],
                "frames_completed": len(sim.stats), "status": status, "failure": failure,
                "frames": sim.stats}

    def _usd_path(self) -> Path:
        return self.folder.dir / f"{self.sim.scene.name}.usd"

    def _export_usd(self) -> None:
        """``[output] usd = true``: DIR/NAME.usd from the folder's kept frames, as
        ``fem-skin export DIR --usd DIR/NAME.usd`` writes it (rank 0; an error on every rank)."""
        comm, err = self.sim.comm, None
        if comm.rank == 0:
            from fem_skin.io.usd_export import export_usd
            try:
                export_usd(self.folder.dir, self._usd_path())
            except SceneError as e:
                err = str(e)
        err = comm.bcast(err, root=0)
        if err:
            raise SceneError(err)

    def _output_layouts(self) -> list:
        """(Function, FieldLayout) of the displacement and every effect's output field."""
        sim = self.sim
        out, names = [], set()
        for f in [sim.problem.u, *sim.output_fields()]:
            name = "displacement" if f is sim.problem.u else f.name
            while name in names:
                name += "_"
            names.add(name)
            out.append((f, field_layout(sim.mesh, f, name)))
        return out

    def _index_args(self, layouts):
        data = self.sim.mesh.data
        frames = [(r["frame"], r["sim_time"]) for r in self.sim.stats]
        return data.cells.shape, len(data.points), [fl for _, fl in layouts], frames

    def _write_frame(self, layouts, frame: int, t: float) -> str | None:
        """Rank 0 writes the frame's fields; what is wrong with them when one is not finite
        (nothing written), on every rank."""
        if not layouts:
            return None
        sim = self.sim
        data = sim.mesh.data
        counts = {"Node": len(data.points), "Cell": len(data.cells)}
        arrays = {fl.name: gather_field(fl, f, sim.comm, counts[fl.center]) for f, fl in layouts}
        bad = None
        if sim.comm.rank == 0:
            for (_, fl), (name, a) in zip(layouts, arrays.items()):
                rows = np.flatnonzero(~np.isfinite(np.asarray(a).reshape(len(a), -1)).all(axis=1))
                if len(rows):
                    what = "vertices" if fl.center == "Node" else "elements"
                    bad = (f"field {name!r} is not finite at {len(rows)} {what} (the first: "
                           f"{', '.join(map(str, rows[:5]))}); the frame is not written")
                    break
            if bad is None:
                self.folder.write_frame(frame, t, arrays, {fl.name: fl.center for _, fl in layouts})
        return sim.comm.bcast(bad, root=0)


def _build_summary(build: dict) -> str:
    effects = ", ".join(f"{e['name']} ({e['build_s']:.2f} s)" for e in build["effects"])
    forms = build["forms"]
    terms = ", ".join(forms["energies"] + forms["python_terms"])
    return f"built effects: {effects}; energies: {terms} (compiled in {forms['compile_s']:.2f} s)"
