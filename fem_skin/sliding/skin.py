"""The skin: a membrane sliding on an animated kinematic surface (I2 skin sliding).

A triangle skin (the scene's membrane mesh) is held on a kinematic surface S_t by projection
springs (``fem_skin.sliding.springs``) to anchors stored as (kinematic face, barycentrics), so they ride
with the animation; after each solve an anchor updater (``fem_skin.sliding.anchor_updates``: the I2 2D
ray walk by default, or closest-point projection) moves the anchors to follow the skin
(skin-sliding reference §3, §5, §11).

Per solve (``Simulation.step`` calls the hooks around every substep):

1. before: the kinematic positions at this substep (frame f is reached at the END of simulation
   frame f; substeps interpolate linearly between frames f−1 and f, frame −1 being frame 0);
   every anchor's point S_t(f, β) and its face normal, held fixed during the solve; the skin
   membrane's reference normal (sign of J) per cell, the normal of the cell's face anchor;
2. the solve (backward Euler: elasticity + inertia + springs + optional gravity);
3. after: the anchor update from the converged skin positions, the anchor metrics, and the
   inversion-aware relaxation for the next solve: each skin triangle's phi = signed area ratio
   (sign from its anchor normal); phi below ``relax_phi`` scales the normal springs of its anchors
   by smoothstep(phi / relax_phi), 0 for phi ≤ 0, so an inverted element can leave the surface to
   un-invert (I2 talk: "the spring force lightens up"). A walk only follows the tangential part
   of the skin's motion, so a relaxed skin point that left its anchor's face along the normal (a
   triangle righting itself off a wall of a concave crease) would be yanked back once its spring
   stiffens again; the anchors that were relaxed in the solve and whose skin point is more than a
   face off the updated anchor are therefore re-seated to the closest point among the faces near
   it (a few face rings, never a global search), when that point lies within the skin point's own
   offset plus one face of the updated anchor on the rest surface.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import dolfinx.la as dla
from dolfinx import fem
from mpi4py import MPI

from fem_skin.fem import compat
from fem_skin.sliding import spring_kernels
from fem_skin.trimesh.closest_point import ClosestPointIndex, closest_among
from fem_skin.effects.base import Effect
from fem_skin.config.schema import SceneError
from fem_skin.sliding import frame_kernels as FK
from fem_skin.sliding import metric_kernels as MK
from fem_skin.sliding import metrics as M
from fem_skin.sliding.canonical import CanonicalNames
from fem_skin.sliding.sources import load_surface, surface_config
from fem_skin.sliding.stiffness import stiffness_map
from fem_skin.sliding.anchor_updates import UPDATERS
from fem_skin.sliding.springs import ProjectionSprings, SpringState
from fem_skin.trimesh.surface import anchor_points, unit_face_normals
from meshes.procedural import smoothstep

# A skin cell's reference normal falls back to its own rest normal below this kinematic area.
NORMAL_EPS = 1e-300
# Hop counts (dual-graph BFS) are computed for this many of the largest jumps per update.
HOP_SAMPLES = 8
# An anchor counts as on the wrong body segment only farther than this (in h̄, rest surface) from
# the seam between segments.
SEAM_BAND = 3.0
# Re-seating searches at most this many face rings around the updated anchor: a relaxed skin
# point that is farther off than that was not righting itself next to its anchor.
RESEAT_MAX_RINGS = 8
# An anchor follows its skin point only when the point's tangential offset exceeds this (in h̄):
# far below any motion a frame resolves, far above the round-off of the solve (1e-13 |u|).
STILL_DRIVE = 1e-9
# Stop codes of walks, reported per frame (fem_skin.trimesh.raywalk; NONFINITE drives count as nan).
WALK_STOPS = {2: "crease_stops", 1: "boundary_stops", 3: "degenerate_stops", 4: "max_iters_stops", 5: "nan"}


@dataclass
class Anchors:
    """(kinematic face, barycentrics) per anchor, with the face at rest for segment checks."""
    face: np.ndarray
    bary: np.ndarray
    rest_face: np.ndarray
    owned: np.ndarray

    def copy(self):
        return Anchors(self.face.copy(), self.bary.copy(), self.rest_face, self.owned)


class Skin(Effect):
    """Handles: ``surface`` (KinematicSurface), ``faces``, ``K0`` (rest positions), ``Kt``
    (current kinematic positions), ``h`` (rest mean edge), ``va``/``fa`` (vertex and face
    Anchors), ``springs``, ``phi`` (signed area ratio per local cell), ``relax_v``, ``labels``,
    ``method`` (anchor update name), ``updater``."""

    def __init__(self, ctx, cfg: dict):
        super().__init__(ctx, cfg)
        p, mesh, scene = ctx.problem, ctx.mesh, ctx.scene
        if mesh.kind != "membrane":
            raise SceneError(f"{scene.path}: [effects.skin] needs a triangle (membrane) [mesh]")
        self.problem, self.mesh, self.scene = p, mesh, scene
        self.comm = mesh.comm
        loaded = load_surface(surface_config(scene, cfg), scene, "effects.skin.surface")
        self.surface, self.labels = loaded.surface, loaded.labels
        S = self.surface
        self.faces, self.neighbors = S.faces, S.neighbors
        self.K0 = self.Kt = S.positions(0)
        self.h = S.rest_mean_edge
        t = scene.time
        self.substeps = t["substeps"]
        if t["frames"] > S.frame_count:
            raise SceneError(f"{scene.path}: key 'time.frames': {t['frames']} frames, but the kinematic "
                             f"surface {loaded.source} has only {S.frame_count}")
        self.method = cfg.get("anchor_update", "raywalk")
        self.relax_phi = cfg.get("relax_phi", 0.2)
        self.relaxation = cfg.get("relaxation", True)
        self.face_anchors = cfg.get("face_anchors", True)
        self.solves = 0
        self.frame = 0
        self.adjacency = M.face_adjacency(self.neighbors)
        self._K0c = np.ascontiguousarray(self.K0, np.float64)
        self._faces64 = np.ascontiguousarray(self.faces, np.int64)
        self._X = np.ascontiguousarray(mesh.X, np.float64)
        self.segments = (None if self.labels is None else
                         M.SegmentCheck(self.K0, self.faces, self.neighbors, self.labels, SEAM_BAND * self.h))

        # Skin points: every local vertex, and every local cell's barycenter (ghosts included).
        nd, nc = mesh.num_dofs, mesh.num_cells
        self.vblocks = np.arange(nd, dtype=np.int64)
        self.cdofs = mesh.cell_dofs[:nc].astype(np.int64)
        Xc = mesh.X[self.cdofs]
        a0 = 0.5 * np.cross(Xc[:, 1] - Xc[:, 0], Xc[:, 2] - Xc[:, 0])
        self.rest_area = np.linalg.norm(a0, axis=1)
        self.rest_normal = a0 / np.maximum(self.rest_area, NORMAL_EPS)[:, None]
        self.cell_owned = np.arange(nc) < mesh.num_cells_owned
        self._vec = dla.vector(mesh.V.dofmap.index_map, 1)

        # Area weights (lumped): a vertex gets a third of its cells' areas; with face anchors the
        # area is split half/half between vertex and face anchors, so k is per unit rest area.
        share = 0.5 if self.face_anchors else 1.0
        self.vertex_area = self._sum_cells_to_vertices(np.repeat(self.rest_area[:, None] / 3, 3, 1))
        self.kn_map = stiffness_map(cfg.get("normal_stiffness", 1e5), mesh, scene, "effects.skin.normal_stiffness")
        self.kt_map = stiffness_map(cfg.get("tangent_stiffness", 10.0), mesh, scene, "effects.skin.tangent_stiffness")
        self.kn_v = self.kn_map * self.vertex_area * share
        self.kt_v = self.kt_map * self.vertex_area * share
        self.kn_f = self.kn_map[self.cdofs].mean(1) * self.rest_area * (1 - share)
        self.kt_f = self.kt_map[self.cdofs].mean(1) * self.rest_area * (1 - share)

        # Initial anchors: closest point of each rest skin point on kinematic frame 0 (exact for
        # the default skin = kinematic rest mesh: every point lies on its own face).
        idx = ClosestPointIndex(self.K0, self.faces)
        rv, rf = idx.query(mesh.X), idx.query(Xc.mean(1))
        self.va = Anchors(rv.face, rv.bary, rv.face.copy(), self.vblocks < mesh.num_dofs_owned)
        self.fa = Anchors(rf.face, rf.bary, rf.face.copy(), self.cell_owned)
        # Anchors on edges and vertices get one name whatever the round-off (sliding.canonical).
        self.names = CanonicalNames(self.faces, self.neighbors, len(self.K0))
        self._name_anchors(unit_face_normals(self.K0, self.faces))
        self.updater = UPDATERS[self.method](self.faces, self.neighbors, len(self.K0), cfg)
        MK.compile_kernels()                      # set-up, not the first frame's time
        spring_kernels.compile_kernels()

        # Springs, reference normals, output fields.
        self.springs = ProjectionSprings(mesh, self.vblocks, np.arange(nc) if self.face_anchors else None)
        p.add_python_term(self.springs)
        W = compat.function_space(mesh.msh, "DG", 0, (3,))
        self.ref_normal = fem.Function(W, name="reference_normal")
        self._w_dofs = compat.cell_dofs(W)[:, 0]
        ctx.reference_normal = self.ref_normal
        Q1 = compat.function_space(mesh.msh, "Lagrange", 1)
        Q0 = compat.function_space(mesh.msh, "DG", 0)
        self._q1_dofs = np.empty(nd, np.int64)
        self._q1_dofs[self.cdofs.ravel()] = compat.cell_dofs(Q1)[:nc].ravel()
        self._q0_dofs = compat.cell_dofs(Q0)[:nc, 0]
        self.out = {n: fem.Function(Q1, name=n) for n in
                    ("normal_offset", "tangent_offset", "normal_stiffness", "tangent_stiffness",
                     "relaxation")}
        self.out["phi"] = fem.Function(Q0, name="phi")
        self._set_p1("normal_stiffness", self.kn_map)
        self._set_p1("tangent_stiffness", self.kt_map)

        self.relax_v = np.ones(nd)
        self.relax_f = np.ones(nc)
        self.phi = np.ones(nc)
        self.metrics = M.FrameMetrics()
        self._prepare_springs()
        self._pv_start = self.pv            # vertex anchor points when the last solve started
        self._update_relaxation(self.problem.u_blocks)

    # -- helpers -------------------------------------------------------------------------------
    def _sum_cells_to_vertices(self, cell_vals: np.ndarray) -> np.ndarray:
        """Σ over OWNED cells of per-(cell, vertex) values into local vertices, summed across
        ranks (reverse scatter) and copied to ghosts: identical to the serial sum."""
        arr = self._vec.array
        arr[:] = 0.0
        own = self.cell_owned
        arr += np.bincount(self.cdofs[own].ravel(), cell_vals[own].ravel(), minlength=len(arr))
        compat.scatter_reverse_add(self._vec)
        self._vec.scatter_forward()
        return arr.copy()

    def _set_p1(self, name, vals):
        self.out[name].x.array[self._q1_dofs] = vals

    def kinematic_positions(self, solve_index: int) -> tuple[np.ndarray, int, float]:
        """Positions at solve ``solve_index`` (frame f reached at the end of simulation frame f)."""
        frame, s = divmod(solve_index, self.substeps)
        alpha = (s + 1) / self.substeps
        if frame >= self.surface.frame_count:
            raise SceneError(f"{self.scene.path}: simulation frame {frame} is past the last kinematic "
                             f"frame {self.surface.frame_count - 1} of {self.surface.source}")
        K1 = self.surface.positions(frame)
        if frame == 0 or alpha == 1.0:
            return K1, frame, alpha
        K0 = self.surface.positions(frame - 1)
        return (1 - alpha) * K0 + alpha * K1, frame, alpha

    def _prepare_springs(self):
        """Anchor points and normals on the current kinematic positions, fixed for the solve."""
        Kt = np.ascontiguousarray(self.Kt, np.float64)
        self.face_normals = np.empty((len(self.faces), 3))
        FK.unit_face_normals(Kt, self._faces64, self.face_normals)
        self.pv, self.nv_ = self._anchor_frames(Kt, self.va)
        self.pf, self.nf_ = self._anchor_frames(Kt, self.fa)
        self.springs.vertex_state = SpringState(self.pv, self.nv_, self.kn_v * self.relax_v, self.kt_v)
        if self.face_anchors:
            self.springs.face_state = SpringState(self.pf, self.nf_, self.kn_f * self.relax_f, self.kt_f)
        # Reference normal of each skin cell: its face anchor's kinematic normal (rest normal of
        # the skin cell where the kinematic face is degenerate).
        ref = self._reference_normals()
        self.ref_normal.x.array.reshape(-1, 3)[self._w_dofs] = ref
        self.ref_normal.x.scatter_forward()
        self.problem.reference_normals = ref

    def _anchor_frames(self, Kt: np.ndarray, a: Anchors) -> tuple[np.ndarray, np.ndarray]:
        p, n = np.empty((len(a.face), 3)), np.empty((len(a.face), 3))
        FK.anchor_frames(Kt, self._faces64, self.face_normals, a.face, a.bary, p, n)
        return p, n

    def _reference_normals(self) -> np.ndarray:
        ref = np.empty_like(self.rest_normal)
        FK.reference_normals(self.face_normals[self.fa.face], self.rest_normal, ref)
        return ref

    def _update_relaxation(self, u: np.ndarray):
        """phi per skin cell against its reference normal; smooth relaxation of normal springs."""
        self.phi = np.empty(len(self.cdofs))
        FK.signed_area_ratio(self._X, np.ascontiguousarray(u), self.cdofs, self.problem.reference_normals,
                             self.rest_area, self.phi)
        if self.relaxation:
            self.relax_f = smoothstep(self.phi / self.relax_phi)
            lack = self._sum_cells_to_vertices(np.repeat((1 - self.relax_f)[:, None], 3, 1))
            self.relax_v = np.clip(1.0 - lack, 0.0, 1.0)
        self.out["phi"].x.array[self._q0_dofs] = self.phi
        self._set_p1("relaxation", self.relax_v)

    # -- hooks ---------------------------------------------------------------------------------
    def before_solve(self, t):
        self._pv_before = self._pv_start
        self.Kt, self.frame, _ = self.kinematic_positions(self.solves)
        self.solves += 1
        self._prepare_springs()
        self._pv_start = self.pv

    def predicted_motion(self) -> np.ndarray:
        """Where each vertex anchor went since the last solve: its point on the surface now minus
        its point when the last solve started (the surface's motion plus the anchor's own slide,
        which the last update made): inertia's ``predictor = "surface"``."""
        return self.pv - self._pv_before

    def after_solve(self, t):
        t0 = time.perf_counter()
        u = self.problem.u_blocks
        m = self.metrics
        xv = self.mesh.X + u
        xf = xv[self.cdofs].mean(1)
        old_v, old_f = self.va.copy(), self.fa.copy()
        res_v, res_f, nan_v, nan_f = self._update_anchors(xv, xf)
        reseat_v = reseat_f = None
        if self.relaxation:
            reseat_v = self._reseat_relaxed(self.va, xv, self.relax_v < 1.0)
            reseat_f = self._reseat_relaxed(self.fa, xf, self.relax_f < 1.0)
        self._name_anchors(self.face_normals)       # the normals of this solve's surface (Kt)
        m.anchor_update += time.perf_counter() - t0
        # metrics (not part of the timed update): this rank's parts, reduced in two collectives
        tot = _Totals()
        self._metrics(tot, old_v, self.va, res_v, xv, self.pv, self.nv_, nan_v, reseat_v)
        self._metrics(tot, old_f, self.fa, res_f, xf, self.pf, self.nf_, nan_f, reseat_f)
        dv, _ = self.springs.offsets(u)
        tot.add("spring_energy", self.springs.energy(u))
        dn = np.einsum("ij,ij->i", self.nv_, dv)
        dt = np.linalg.norm(dv - dn[:, None] * self.nv_, axis=1)
        tot.max("max_normal_offset", np.abs(dn).max(initial=0.0) / self.h)
        self._set_p1("normal_offset", dn)
        self._set_p1("tangent_offset", dt)
        # relaxation for the next solve, against the updated anchors' normals on this frame
        # (self.face_normals: those of Kt, computed before the solve)
        self.problem.reference_normals = self._reference_normals()
        self._update_relaxation(u)
        own = self.cell_owned
        tot.max("neg_min_phi", -self.phi[own].min(initial=1.0))
        tot.add("inverted", np.count_nonzero(self.phi[own] <= 0))
        tot.add("relaxed", np.count_nonzero(self.relax_v[self.va.owned] < 1))
        mx, sm = tot.reduce(self.comm)
        for k in ("max_jump", "max_jump_rest", "max_jump_3d", "max_drive", "max_drive_rest",
                  "faces_crossed_max", "max_normal_offset"):
            if k in mx:
                setattr(m, k, max(getattr(m, k), mx[k]))
        m.max_hops = max(m.max_hops, int(mx["max_hops"]))
        for k in ("reseated", "excess_jumps", "faces_crossed", "nan", *WALK_STOPS.values()):
            if k in sm:
                setattr(m, k, getattr(m, k) + int(sm[k]))
        m.spring_energy = sm["spring_energy"]
        m.min_phi = min(m.min_phi, -mx["neg_min_phi"])
        m.inverted = max(m.inverted, int(sm["inverted"]))
        m.relaxed = max(m.relaxed, int(sm["relaxed"]))
        m.updates += 1

    def _update_anchors(self, xv: np.ndarray, xf: np.ndarray):
        """Vertex and face anchors in one updater call; anchors whose update failed (non-finite
        barycentrics) keep their old place and are counted. Anchors whose skin point did not move
        along the surface (tangential drive at most STILL_DRIVE h: round-off, not motion) keep
        their place and are not passed to the updater (``_moving``)."""
        nv = len(self.va.face)
        face = np.concatenate([self.va.face, self.fa.face])
        bary = np.concatenate([self.va.bary, self.fa.bary])
        points, targets = np.concatenate([self.pv, self.pf]), np.concatenate([xv, xf])
        moving = self._moving(targets - points, np.concatenate([self.nv_, self.nf_]))
        if moving.all():                 # the usual case: no masked copies
            r = self.updater.update(self.Kt, face, bary, points, targets)
        else:
            r = _scatter_result(self.updater.update(self.Kt, face[moving], bary[moving], points[moving],
                                                    targets[moving]), moving, face, bary)
        out = []
        for a, sl in ((self.va, slice(0, nv)), (self.fa, slice(nv, None))):
            part = type(r)(*(None if v is None else v[sl] for v in
                             (r.face, r.bary, r.stop, r.faces_crossed, r.length)))
            ok = np.isfinite(part.bary).all(axis=1)
            if ok.all():                 # the usual case: plain copies, no masked scatter
                a.face[:], a.bary[:] = part.face, part.bary
            else:
                a.face[ok], a.bary[ok] = part.face[ok], part.bary[ok]
            out.append((part, int(np.count_nonzero(~ok & a.owned))))
        (res_v, nan_v), (res_f, nan_f) = out
        return res_v, res_f, nan_v, nan_f

    def _name_anchors(self, normals: np.ndarray) -> None:
        for a in (self.va, self.fa):
            self.names.apply(normals, a.face, a.bary)

    def _moving(self, drive: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Anchors whose drive has a tangential part above STILL_DRIVE h (NaN drives included:
        the updater reports them). Why: a skin point held on a static surface has a purely
        normal offset, whose tangential part is round-off; a vertex anchor handed such a drive
        picks the incident face its noise points into, and the noise differs with the partition
        (parallel sums), so the faces, their normals and the next solve would too."""
        tangential = drive - np.einsum("ij,ij->i", drive, normal)[:, None] * normal
        return ~(np.linalg.norm(tangential, axis=1) <= STILL_DRIVE * self.h)

    def _reseat_relaxed(self, a: Anchors, x: np.ndarray, relaxed: np.ndarray) -> np.ndarray:
        """Anchors whose normal spring was relaxed in the solve: closest point among the faces
        within a few rings of the updated anchor, accepted if it is within the skin point's
        offset plus one face (rest surface) of it. Returns the re-seated anchor indices."""
        idx = np.flatnonzero(relaxed)
        p = anchor_points(self.Kt, self.faces, a.face[idx], a.bary[idx])
        off = np.linalg.norm(x[idx] - p, axis=1)
        # Only skin points that really left the surface (by more than a face; springs at full
        # stiffness hold the normal offset far below that) are re-seated.
        far = off > self.h
        idx, off = idx[far], off[far]
        if len(idx) == 0:
            return idx
        rings = np.minimum(np.ceil(off / self.h).astype(int) + 1, RESEAT_MAX_RINGS)
        ptr, cand = M.face_rings(self.adjacency, a.face[idx], rings)
        q = closest_among(self.Kt, self.faces, x[idx], ptr, cand)
        rest_jump = np.linalg.norm(anchor_points(self.K0, self.faces, q.face, q.bary)
                                   - anchor_points(self.K0, self.faces, a.face[idx], a.bary[idx]), axis=1)
        ok = (rest_jump <= off + self.h) & np.isfinite(q.bary).all(axis=1)
        a.face[idx[ok]], a.bary[idx[ok]] = q.face[ok], q.bary[ok]
        return idx[ok]

    def _metrics(self, tot: "_Totals", old: Anchors, new: Anchors, res, x, p, n, nan: int, reseated):
        h, own = self.h, new.owned
        rest, d3, drive, drive_rest = (np.empty(len(own)) for _ in range(4))
        MK.anchor_jumps(self._K0c, np.ascontiguousarray(self.Kt, np.float64), self._faces64,
                        old.face, old.bary, new.face, new.bary, np.ascontiguousarray(x),
                        np.ascontiguousarray(p), np.ascontiguousarray(n), h, rest, d3, drive, drive_rest)
        jump = res.length / h if res.length is not None else rest.copy()
        if reseated is not None:
            jump[reseated] = np.maximum(jump[reseated], rest[reseated])
        tot.add("reseated", 0 if reseated is None else np.count_nonzero(own[reseated]))
        for k, v in (("max_jump", jump), ("max_jump_rest", rest), ("max_jump_3d", d3), ("max_drive", drive),
                     ("max_drive_rest", drive_rest)):
            tot.max(k, v[own].max(initial=0.0))
        tot.add("excess_jumps", np.count_nonzero((rest > drive_rest + 1.0)[own]))
        if res.faces_crossed is not None:
            tot.add("faces_crossed", res.faces_crossed[own].sum())
            tot.max("faces_crossed_max", res.faces_crossed[own].max(initial=0))
        else:
            tot.add("faces_crossed", np.count_nonzero((new.face != old.face)[own]))
        if res.stop is not None:
            stop = res.stop[own]
            for code, name in WALK_STOPS.items():
                tot.add(name, np.count_nonzero(stop == code))
        tot.add("nan", nan)
        tot.max("max_hops", M.max_hops(self.adjacency, old.face[own], new.face[own], rest[own], HOP_SAMPLES))

    def wrong_segment(self) -> int:
        """Owned anchors on another body segment than at rest, past the seam band (all ranks)."""
        if self.segments is None:
            return 0
        n = sum(self.segments.count(a.face[a.owned], a.bary[a.owned], a.rest_face[a.owned])
                for a in (self.va, self.fa))
        return self.comm.allreduce(n, op=MPI.SUM)

    def frame_stats(self) -> dict:
        m = self.metrics
        self.metrics = M.FrameMetrics()
        anchors = {k: getattr(m, k) for k in
                   ("max_jump", "max_jump_rest", "max_jump_3d", "max_drive", "max_drive_rest",
                    "excess_jumps", "reseated", "max_hops", "faces_crossed", "faces_crossed_max",
                    "crease_stops", "boundary_stops", "degenerate_stops", "max_iters_stops", "nan")}
        anchors["wrong_segment"] = self.wrong_segment()
        anchors["method"] = self.method
        anchors["kinematic_frame"] = int(self.frame)
        skin = {"spring_energy": m.spring_energy, "max_normal_offset": m.max_normal_offset,
                "min_phi": m.min_phi, "inverted": m.inverted, "relaxed_vertices": m.relaxed}
        return {"time": {"anchor_update": m.anchor_update}, "anchors": anchors, "skin": skin}

    def output_fields(self):
        return list(self.out.values())

    def finish(self, out_dir, frames_done: int):
        # The kinematic surface the skin slid on goes next to the skin's XDMF (ParaView opens both).
        from fem_skin.io.output import write_surface_series
        if self.comm.rank == 0 and self.scene.output["xdmf"]:
            n = max(frames_done, 1)
            write_surface_series(out_dir / f"{self.scene.name}_kinematic.xdmf", self.K0, self.faces,
                                 [self.surface.positions(k) for k in range(n)], self.scene.time["dt"])

    def checkpoint(self) -> dict:
        # "vertex/…": per local skin vertex, "cell/…": per local skin cell (stored in input order)
        return {"vertex/va_face": self.va.face.copy(), "vertex/va_bary": self.va.bary.copy(),
                "cell/fa_face": self.fa.face.copy(), "cell/fa_bary": self.fa.bary.copy(),
                "vertex/relax_v": self.relax_v.copy(), "cell/relax_f": self.relax_f.copy(),
                "cell/phi": self.phi.copy(), "vertex/pv_start": self._pv_start.copy(),
                "solves": self.solves, "frame": self.frame}

    def restore(self, state: dict) -> None:
        self.va.face[:], self.va.bary[:] = state["vertex/va_face"], state["vertex/va_bary"]
        self.fa.face[:], self.fa.bary[:] = state["cell/fa_face"], state["cell/fa_bary"]
        self.relax_v[:], self.relax_f[:] = state["vertex/relax_v"], state["cell/relax_f"]
        self.phi[:] = state["cell/phi"]
        self.solves, self.frame = int(state["solves"]), int(state["frame"])
        self.Kt = self.kinematic_positions(self.solves - 1)[0] if self.solves else self.K0
        self._prepare_springs()
        self._pv_start = np.asarray(state["vertex/pv_start"]) if "vertex/pv_start" in state else self.pv

    def rebind(self):
        """Re-anchor every skin point to its closest point on the current kinematic positions and
        refresh springs, reference normals and relaxation from the current skin state (a restart
        from a given skin configuration, or a test that places the skin by hand)."""
        u = self.problem.u_blocks
        xv = self.mesh.X + u
        idx = ClosestPointIndex(self.Kt, self.faces)
        for a, q in ((self.va, idx.query(xv)), (self.fa, idx.query(xv[self.cdofs].mean(1)))):
            a.face[:], a.bary[:] = q.face, q.bary
        self._name_anchors(unit_face_normals(self.Kt, self.faces))
        self._prepare_springs()
        self._update_relaxation(u)


class _Totals:
    """One solve's metric parts on this rank (maxima and sums by name), reduced over the ranks
    in two collectives instead of one per metric (each is a synchronisation of all ranks). Every
    rank adds the same names in the same order; counts stay exact in float64."""

    def __init__(self):
        self.maxima: dict[str, float] = {}
        self.sums: dict[str, float] = {}

    def max(self, name: str, value) -> None:
        self.maxima[name] = max(self.maxima.get(name, -np.inf), float(value))

    def add(self, name: str, value) -> None:
        self.sums[name] = self.sums.get(name, 0.0) + float(value)

    def reduce(self, comm) -> tuple[dict, dict]:
        out = []
        for d, op in ((self.maxima, MPI.MAX), (self.sums, MPI.SUM)):
            vals = np.array(list(d.values()), dtype=np.float64)
            if comm.size > 1:
                comm.Allreduce(MPI.IN_PLACE, vals, op=op)
            out.append(dict(zip(d, vals.tolist())))
        return out[0], out[1]


def _scatter_result(r, moving: np.ndarray, face: np.ndarray, bary: np.ndarray):
    """The UpdateResult of all anchors from the result of the moving ones: the others keep their
    (face, bary) and count as walks that stopped inside at once (stop 0, no faces, no length)."""
    def full(v, rest):
        if v is None:
            return None
        a = np.empty((len(moving),) + v.shape[1:], v.dtype)
        a[moving], a[~moving] = v, rest
        return a
    return type(r)(full(r.face, face[~moving]), full(r.bary, bary[~moving]), full(r.stop, 0),
                   full(r.faces_crossed, 0), full(r.length, 0.0))
