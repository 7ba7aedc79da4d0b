"""``skin``: a membrane sliding on an animated kinematic surface (``fem_skin.sliding``).

The effect adapts the skin's state (``fem_skin.sliding.skin.Skin``, its handle ``skin``) to a
run: it adds the springs to the problem and hands the reference normal to elasticity, calls the
state around every solve, and owns what a run reports and keeps: the frame's anchor and skin
metrics, the output fields, the kinematic surface's XDMF and the checkpoint.

Scene keys (``[effects.skin]``)::

    surface = { generator = "raccoon_limb", params = {...} }  # or { folder = "..." }, { xdmf = "..." },
                                     # { usd = "anim.usd", prim = "/Character/body", frames = [1001, 1036] };
                                     # omitted: the generator or USD mesh of [mesh] (skin rest = kinematic rest)
    anchor_update = "raywalk"        # a name of fem_skin.sliding.anchor_updates.UPDATERS
    normal_stiffness = 1e5           # per unit rest area; number, "expr:<expression of x>",
    tangent_stiffness = 10.0         #   "point_data:NAME" or "file:map.npy" (one value per input vertex)
    relax_phi = 0.2                  # phi where normal springs start relaxing
    relaxation = true                # false: never relax (for comparisons)
    face_anchors = true              # a spring at every face barycenter too
    max_walk_faces = 10 × faces      # edge crossings one walk may take
    solve_accuracy = 1e-4            # a solve stops only when its next Newton update is below
                                     #   this many rest edge lengths at every vertex
"""
from __future__ import annotations

import numpy as np
from dolfinx import fem

from fem_skin.config.schema import SceneError, Table, key_of, number, of_type
from fem_skin.effects.base import Effect
from fem_skin.fem import compat
from fem_skin.sliding import sources, stiffness
from fem_skin.sliding.anchor_updates import UPDATERS
from fem_skin.sliding.frame_metrics import FrameMetrics
from fem_skin.sliding.skin import Skin

# Default of ``solve_accuracy`` (in rest mean edges h): how close to its solution a solve must
# bring every skin vertex before it stops (Solver.require_update_below). The anchors follow the
# skin's tangential position, its softest direction; the load-relative rules alone stopped the
# serial and 2-rank skins of scenes/lbs_limb.toml 1.4e-3 h apart, with 1e-4 h they agree to 7e-7 h
# for about 15 % more Newton iterations (README, "Serial and MPI skins").
SOLVE_ACCURACY = 1e-4

# The frame's anchor metrics in stats.json (``anchors``), as FrameMetrics names them.
ANCHOR_STATS = ("max_jump", "max_jump_rest", "max_jump_3d", "max_drive", "max_drive_rest",
                "excess_jumps", "reseated", "max_hops", "faces_crossed", "faces_crossed_max",
                "crease_stops", "boundary_stops", "degenerate_stops", "max_iters_stops", "nan")


class SkinEffect(Effect):
    """Handles: ``skin`` (the Skin state: anchors, springs, phi, … documented there), ``out``
    (output Functions by name)."""
    NAME = "skin"
    SCHEMA = Table({}, {"surface": of_type(dict), "anchor_update": key_of(UPDATERS),
                        "normal_stiffness": of_type(int, float, str),
                        "tangent_stiffness": of_type(int, float, str),
                        "relax_phi": number(0, 1, lo_open=True), "relaxation": of_type(bool),
                        "face_anchors": of_type(bool), "max_walk_faces": number(1, integer=True),
                        "solve_accuracy": number(0, 1, lo_open=True)})
    # Before elasticity: the skin provides the membrane reference normal that signs J.
    ORDER = 25

    @classmethod
    def check(cls, scene, cfg, file):
        sources.check_surface_config(scene, cfg, file, "effects.skin.surface")
        for key in ("normal_stiffness", "tangent_stiffness"):
            stiffness.check_spec(cfg.get(key), scene, file, f"effects.skin.{key}")

    def __init__(self, ctx, cfg: dict):
        super().__init__(ctx, cfg)
        mesh, scene = ctx.mesh, ctx.scene
        if mesh.kind != "membrane":
            raise SceneError(f"{scene.path}: [effects.skin] needs a triangle (membrane) [mesh]")
        self.scene = scene
        s = self.skin = Skin(ctx.problem, mesh, scene, cfg)
        if s.usd is not None:
            _check_time_step(scene, s.usd)
            ctx.usd_input = s.usd             # its time codes are the run's
        ctx.problem.add_python_term(s.springs)
        ctx.reference_normal = s.ref_normal
        # Output fields: P1 per skin vertex, DG0 per skin cell.
        Q1 = compat.function_space(mesh.msh, "Lagrange", 1)
        Q0 = compat.function_space(mesh.msh, "DG", 0)
        nc = mesh.num_cells
        self._q1_dofs = np.empty(mesh.num_dofs, np.int64)
        self._q1_dofs[s.cdofs.ravel()] = compat.cell_dofs(Q1)[:nc].ravel()
        self._q0_dofs = compat.cell_dofs(Q0)[:nc, 0]
        self.out = {n: fem.Function(Q1, name=n) for n in
                    ("normal_offset", "tangent_offset", "normal_stiffness", "tangent_stiffness",
                     "relaxation")}
        self.out["phi"] = fem.Function(Q0, name="phi")
        self._set_p1("normal_stiffness", s.kn_map)
        self._set_p1("tangent_stiffness", s.kt_map)
        self._refresh_fields()
        self.metrics = FrameMetrics()
        self.accuracy = cfg.get("solve_accuracy", SOLVE_ACCURACY) * s.h

    def solve_accuracy(self) -> float:
        return self.accuracy

    def _set_p1(self, name, vals):
        self.out[name].x.array[self._q1_dofs] = vals

    def _refresh_fields(self):
        """The output fields that change with the skin: offsets, phi and relaxation."""
        s = self.skin
        self._set_p1("normal_offset", s.normal_offset)
        self._set_p1("tangent_offset", s.tangent_offset)
        self.out["phi"].x.array[self._q0_dofs] = s.phi
        self._set_p1("relaxation", s.relax_v)

    # -- hooks ---------------------------------------------------------------------------------
    def before_solve(self, t):
        self.skin.prepare_solve()

    def predicted_motion(self) -> np.ndarray:
        """Inertia's ``predictor = "surface"``: Skin.predicted_motion."""
        return self.skin.predicted_motion()

    def after_solve(self, t):
        self.metrics.add(self.skin.update())
        self._refresh_fields()

    # -- what a run reports and writes -----------------------------------------------------------
    def frame_stats(self) -> dict:
        m, s = self.metrics, self.skin
        self.metrics = FrameMetrics()
        anchors = {k: getattr(m, k) for k in ANCHOR_STATS}
        anchors["wrong_segment"] = s.wrong_segment()
        anchors["method"] = s.method
        anchors["kinematic_frame"] = int(s.frame)
        skin = {"spring_energy": m.spring_energy, "max_normal_offset": m.max_normal_offset,
                "min_phi": m.min_phi, "inverted": m.inverted, "relaxed_vertices": m.relaxed}
        return {"time": {"anchor_update": m.anchor_update}, "anchors": anchors, "skin": skin}

    def output_fields(self):
        return list(self.out.values())

    def output_files(self):
        # the kinematic series: meshio's XDMF and the HDF5 file beside it
        stem = f"{self.scene.name}_kinematic"
        return [f"{stem}.xdmf", f"{stem}.h5"] if self.scene.output["xdmf"] else []

    def finish(self, out_dir, frames_done: int):
        # The kinematic surface the skin slid on goes next to the skin's XDMF (ParaView opens both).
        from fem_skin.io.output import write_surface_series
        s = self.skin
        if s.comm.rank == 0 and self.scene.output["xdmf"]:
            n = max(frames_done, 1)
            write_surface_series(out_dir / f"{self.scene.name}_kinematic.xdmf", s.K0, s.faces,
                                 [s.surface.positions(k) for k in range(n)], self.scene.time["dt"])

    # -- resume --------------------------------------------------------------------------------------
    def checkpoint(self) -> dict:
        # "vertex/…": per local skin vertex, "cell/…": per local skin cell (stored in input order)
        s = self.skin
        return {"vertex/va_face": s.va.face.copy(), "vertex/va_bary": s.va.bary.copy(),
                "cell/fa_face": s.fa.face.copy(), "cell/fa_bary": s.fa.bary.copy(),
                "vertex/relax_v": s.relax_v.copy(), "cell/relax_f": s.relax_f.copy(),
                "cell/phi": s.phi.copy(), "vertex/pv_start": s.pv_start.copy(),
                "solves": s.solves, "frame": s.frame}

    def restore(self, state: dict) -> None:
        s = self.skin
        s.va.face[:], s.va.bary[:] = state["vertex/va_face"], state["vertex/va_bary"]
        s.fa.face[:], s.fa.bary[:] = state["cell/fa_face"], state["cell/fa_bary"]
        s.relax_v[:], s.relax_f[:] = state["vertex/relax_v"], state["cell/relax_f"]
        s.phi[:] = state["cell/phi"]
        s.resume(int(state["solves"]), int(state["frame"]), state.get("vertex/pv_start"))


def _check_time_step(scene, usd: dict) -> None:
    """A dynamic skin on a USD animation steps one time code per frame: dt = 1 / timeCodesPerSecond
    (else its inertia would play the animation at another speed)."""
    t = scene.time
    rate = usd["time_codes_per_second"]
    if t["mode"] == "dynamic" and abs(t["dt"] * rate - 1.0) > 1e-9:
        given = "" if "dt" in scene.raw.get("time", {}) else " (the default)"
        raise SceneError(f"{scene.path}: key 'time.dt' = {t['dt']:.9g}{given}, but {usd['file']} plays "
                         f"at {rate:g} time codes per second: set time.dt = {1.0 / rate!r} "
                         f"(one time code per frame)")


EFFECT = SkinEffect
