"""The skin's state: a membrane sliding on an animated kinematic surface (I2 skin sliding).

A triangle skin (the scene's membrane mesh) is held on a kinematic surface S_t by projection
springs (``fem_skin.sliding.springs``) to anchors stored as (kinematic face, barycentrics)
(``fem_skin.sliding.anchors``), so they ride with the animation; after each solve an anchor
updater (``fem_skin.sliding.anchor_updates``: the I2 2D ray walk by default, or closest-point
projection) moves the anchors to follow the skin (skin-sliding reference §3, §5, §11).

``Skin`` holds that state and the two steps around every solve; the ``skin`` effect
(``fem_skin.effects.skin``) calls them from its hooks and reports, writes and checkpoints it.

1. ``prepare_solve``: the kinematic positions at this substep (frame f is reached at the END of
   simulation frame f; substeps interpolate linearly between frames f−1 and f, frame −1 being
   frame 0); every anchor's point S_t(f, β) and its face normal, held fixed during the solve;
   the skin membrane's reference normal (sign of J) per cell, the normal of the cell's face
   anchor;
2. the solve (backward Euler: elasticity + inertia + springs + optional gravity);
3. ``update``: the anchor update from the converged skin positions, the anchor metrics
   (``fem_skin.sliding.frame_metrics``), and the inversion-aware relaxation for the next solve:
   each skin triangle's phi = signed area ratio (sign from its anchor normal); phi below
   ``relax_phi`` scales the normal springs of its anchors by smoothstep(phi / relax_phi), 0 for
   phi ≤ 0, so an inverted element can leave the surface to un-invert (I2 talk: "the spring
   force lightens up"). Relaxed anchors whose skin point left the surface along the normal are
   re-seated nearby (``fem_skin.sliding.reseat``).
"""
from __future__ import annotations

import time

import numpy as np
import dolfinx.la as dla
from dolfinx import fem
from mpi4py import MPI

from fem_skin.fem import compat
from fem_skin.sliding import spring_kernels
from fem_skin.trimesh.closest_point import ClosestPointIndex
from fem_skin.config.schema import SceneError
from fem_skin.sliding import frame_kernels as FK
from fem_skin.sliding import metric_kernels as MK
from fem_skin.sliding import metrics as M
from fem_skin.sliding.anchor_updates import UPDATERS
from fem_skin.sliding.anchors import Anchors, follow
from fem_skin.sliding.canonical import CanonicalNames
from fem_skin.sliding.frame_metrics import AnchorMetrics, SolveMetrics, Totals
from fem_skin.sliding.reseat import reseat_relaxed
from fem_skin.sliding.sources import load_surface, surface_config
from fem_skin.sliding.stiffness import stiffness_map
from fem_skin.sliding.springs import ProjectionSprings, SpringState
from fem_skin.trimesh.geometry import smoothstep, unit_face_normals

# A skin cell's reference normal falls back to its own rest normal below this kinematic area.
NORMAL_EPS = 1e-300
# An anchor counts as on the wrong body segment only farther than this (in h̄, rest surface) from
# the seam between segments.
SEAM_BAND = 3.0


class Skin:
    """Handles: ``surface`` (KinematicSurface), ``faces``, ``neighbors``, ``K0`` (rest
    positions), ``Kt`` (current kinematic positions), ``h`` (rest mean edge), ``labels``,
    ``va``/``fa`` (vertex and face Anchors), ``vblocks``/``cdofs`` (skin points: local vertex
    blocks, local cells' vertex blocks), ``springs`` (the Python-layer term), ``ref_normal``
    (DG0 reference normal that signs J), ``face_normals`` (of Kt), ``pv_start`` (vertex anchor
    points when the last solve started), ``phi`` (signed area ratio per local cell),
    ``relax_v``/``relax_f`` (normal-spring factors), ``kn_map``/``kt_map`` (stiffness per unit
    rest area at vertices), ``normal_offset``/``tangent_offset`` (per vertex, after the last
    update), ``solves``, ``frame`` (kinematic frame of the last solve), ``method`` (anchor
    update name), ``updater``, ``usd`` (a USD surface's stage record, else None).

    ``problem``: the skin sets its membrane reference normals and reads the displacement."""

    def __init__(self, problem, mesh, scene, cfg: dict):
        self.problem, self.mesh, self.scene = problem, mesh, scene
        self.comm = mesh.comm
        loaded = load_surface(surface_config(scene, cfg), scene, "effects.skin.surface")
        self.surface, self.labels = loaded.surface, loaded.labels
        self.usd = loaded.usd                 # the stage record of a USD surface, else None
        S = self.surface
        self.faces, self.neighbors = S.faces, S.neighbors
        self.K0 = self.Kt = S.rest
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
        self.anchor_metrics = AnchorMetrics(self.K0, self.faces, self.adjacency, self.h)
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

        # Springs and reference normals.
        self.springs = ProjectionSprings(mesh, self.vblocks, np.arange(nc) if self.face_anchors else None)
        W = compat.function_space(mesh.msh, "DG", 0, (3,))
        self.ref_normal = fem.Function(W, name="reference_normal")
        self._w_dofs = compat.cell_dofs(W)[:, 0]

        self.relax_v = np.ones(nd)
        self.relax_f = np.ones(nc)
        self.phi = np.ones(nc)
        self.normal_offset = np.zeros(nd)
        self.tangent_offset = np.zeros(nd)
        self._prepare_springs()
        self.pv_start = self.pv             # vertex anchor points when the last solve started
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
        self._use_reference_normals(ref)

    def _anchor_frames(self, Kt: np.ndarray, a: Anchors) -> tuple[np.ndarray, np.ndarray]:
        p, n = np.empty((len(a.face), 3)), np.empty((len(a.face), 3))
        FK.anchor_frames(Kt, self._faces64, self.face_normals, a.face, a.bary, p, n)
        return p, n

    def _reference_normals(self) -> np.ndarray:
        ref = np.empty_like(self.rest_normal)
        FK.reference_normals(self.face_normals[self.fa.face], self.rest_normal, ref)
        return ref

    def _use_reference_normals(self, ref: np.ndarray) -> None:
        """The per-cell normals that sign phi here and J in the problem's Python layer."""
        self.reference_normals = ref
        self.problem.set_reference_normals(ref)

    def _update_relaxation(self, u: np.ndarray):
        """phi per skin cell against its reference normal; smooth relaxation of normal springs."""
        self.phi = np.empty(len(self.cdofs))
        FK.signed_area_ratio(self._X, np.ascontiguousarray(u), self.cdofs, self.reference_normals,
                             self.rest_area, self.phi)
        if self.relaxation:
            self.relax_f = smoothstep(self.phi / self.relax_phi)
            lack = self._sum_cells_to_vertices(np.repeat((1 - self.relax_f)[:, None], 3, 1))
            self.relax_v = np.clip(1.0 - lack, 0.0, 1.0)

    def _name_anchors(self, normals: np.ndarray) -> None:
        for a in (self.va, self.fa):
            self.names.apply(normals, a.face, a.bary)

    # -- around each solve ---------------------------------------------------------------------
    def prepare_solve(self) -> None:
        """The kinematic positions of the next solve; anchor points, normals, springs and
        reference normals on them."""
        self._pv_before = self.pv_start
        self.Kt, self.frame, _ = self.kinematic_positions(self.solves)
        self.solves += 1
        self._prepare_springs()
        self.pv_start = self.pv

    def predicted_motion(self) -> np.ndarray:
        """Where each vertex anchor went since the last solve: its point on the surface now minus
        its point when the last solve started (the surface's motion plus the anchor's own slide,
        which the last update made): inertia's ``predictor = "surface"``."""
        return self.pv - self._pv_before

    def update(self) -> SolveMetrics:
        """After a solve: the anchors follow the converged skin (then the relaxed ones are
        re-seated), the relaxation for the next solve, and this solve's metrics (all ranks)."""
        t0 = time.perf_counter()
        u = self.problem.u_blocks
        xv = self.mesh.X + u
        xf = xv[self.cdofs].mean(1)
        old_v, old_f = self.va.copy(), self.fa.copy()
        res_v, res_f = follow(self.updater, self.Kt, (self.va, self.fa), (self.pv, self.pf),
                              (xv, xf), (self.nv_, self.nf_), self.h)
        reseat_v = reseat_f = None
        if self.relaxation:
            surface = (self.Kt, self.K0, self.faces, self.adjacency, self.h)
            reseat_v = reseat_relaxed(self.va, xv, self.relax_v < 1.0, *surface)
            reseat_f = reseat_relaxed(self.fa, xf, self.relax_f < 1.0, *surface)
        self._name_anchors(self.face_normals)       # the normals of this solve's surface (Kt)
        elapsed = time.perf_counter() - t0
        # metrics (not part of the timed update): this rank's parts, reduced in two collectives
        tot = Totals()
        self.anchor_metrics.add(tot, self.Kt, old_v, self.va, res_v, xv, self.pv, self.nv_, reseat_v)
        self.anchor_metrics.add(tot, self.Kt, old_f, self.fa, res_f, xf, self.pf, self.nf_, reseat_f)
        dv, _ = self.springs.offsets(u)
        tot.add("spring_energy", self.springs.energy(u))
        dn = np.einsum("ij,ij->i", self.nv_, dv)
        dt = np.linalg.norm(dv - dn[:, None] * self.nv_, axis=1)
        tot.max("max_normal_offset", np.abs(dn).max(initial=0.0) / self.h)
        self.normal_offset, self.tangent_offset = dn, dt
        # relaxation for the next solve, against the updated anchors' normals on this frame
        # (self.face_normals: those of Kt, computed before the solve)
        self._use_reference_normals(self._reference_normals())
        self._update_relaxation(u)
        own = self.cell_owned
        tot.max("neg_min_phi", -self.phi[own].min(initial=1.0))
        tot.add("inverted", np.count_nonzero(self.phi[own] <= 0))
        tot.add("relaxed", np.count_nonzero(self.relax_v[self.va.owned] < 1))
        return SolveMetrics(elapsed, *tot.reduce(self.comm))

    # -- queries and restarts ------------------------------------------------------------------
    def wrong_segment(self) -> int:
        """Owned anchors on another body segment than at rest, past the seam band (all ranks)."""
        if self.segments is None:
            return 0
        n = sum(self.segments.count(a.face[a.owned], a.bary[a.owned], a.rest_face[a.owned])
                for a in (self.va, self.fa))
        return self.comm.allreduce(n, op=MPI.SUM)

    def resume(self, solves: int, frame: int, pv_start: np.ndarray | None = None) -> None:
        """After the anchors, relaxation factors and phi of a checkpoint were put back: the
        solve counters, the kinematic positions of the last solve and the springs on them."""
        self.solves, self.frame = solves, frame
        self.Kt = self.kinematic_positions(self.solves - 1)[0] if self.solves else self.K0
        self._prepare_springs()
        self.pv_start = np.asarray(pv_start) if pv_start is not None else self.pv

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
