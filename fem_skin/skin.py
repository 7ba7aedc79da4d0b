"""The ``skin`` effect: a membrane sliding on an animated kinematic surface (I2 skin sliding).

It reproduces the layered skin of the Incredibles 2 talk (seed "Robust Skin Tracking";
skin-sliding reference §3, §5, §11): a triangle skin (the scene's membrane mesh) is held on a
kinematic surface S_t by projection springs (``fem_skin.springs``) to anchors stored as
(kinematic face, barycentric coordinates), so they ride with the animation; after each solve
the anchors are moved to follow the skin, either by the I2 2D ray walk over the surface
(``fem_skin.raywalk``, the default) or by closest-point projection (``fem_skin.closest_point``,
the Brave/Hank baseline that collapses on self-intersecting kinematic meshes).

Per solve (``Simulation.step`` calls the hooks around every substep):

1. before: the kinematic positions at this substep (frame f is reached at the END of simulation
   frame f; substeps interpolate linearly between frames f−1 and f, frame −1 being frame 0);
   every anchor's point S_t(f, β) and its face normal, held fixed during the solve; the skin
   membrane's reference normal (sign of J) per cell, the normal of the cell's face anchor, as a
   DG0 field for the UFL energy and ``problem.reference_normals`` for the numpy SVD;
2. the solve (backward Euler: elasticity + inertia + springs + optional gravity);
3. after: the anchor update (walk or projection) from the converged skin positions, the anchor
   metrics, and the inversion-aware relaxation for the next solve: each skin triangle's
   phi = signed area ratio (sign from its anchor normal); phi below ``relax_phi`` scales the
   normal springs of its anchors by smoothstep(phi / relax_phi), 0 for phi ≤ 0, so an inverted
   element can leave the surface to un-invert (I2 talk: "the spring force lightens up").
   A walk only follows the tangential part of the skin's motion, so a relaxed skin point that
   left its anchor's face along the normal (a triangle righting itself off a wall of a concave
   crease) would be yanked back once its spring stiffens again; the anchors that were relaxed
   in the solve and whose skin point is more than a face off the walked anchor are therefore
   re-seated to the closest point among the faces near the walked anchor (a few face rings,
   never a global search), when that point lies within the skin point's own offset plus one
   face of the walked anchor on the rest surface.

Scene schema (``[effects.skin]``)::

    surface = { generator = "raccoon_limb", params = {...} }  # or { folder = "..." }, { xdmf = "..." };
                                     # omitted: the generator of [mesh] (skin rest = kinematic rest)
    anchor_update = "raywalk"        # or "projection"
    normal_stiffness = 1e5           # per unit rest area; number, "expr:<numpy of x>", "point_data:NAME",
    tangent_stiffness = 10.0         #   or "file:map.npy" (one value per skin input vertex)
    relax_phi = 0.2                  # phi where normal springs start relaxing
    relaxation = true                # false: never relax (for comparisons)
    face_anchors = true              # a spring at every face barycenter too
    max_walk_faces = 2000            # face budget of one walk
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from dolfinx import fem
import dolfinx.la as dla
from mpi4py import MPI

from fem_skin import compat, effects, meshing, raywalk
from fem_skin.closest_point import ClosestPointIndex
from fem_skin.effects import Context, effect, evaluate
from fem_skin.mesh import MeshData
from fem_skin.scene import SceneError, Table, choice, number, of_type
from fem_skin.springs import ProjectionSprings, SpringState
from fem_skin.surface import KinematicSurface, SurfaceError, face_neighbors, unit_face_normals

# A skin cell's phi is computed against its anchor normal; below this area the reference normal
# falls back to the skin cell's own rest normal (degenerate kinematic face).
NORMAL_EPS = 1e-300
# Hop counts (face-adjacency BFS) are computed for this many of the largest jumps per update.
HOP_SAMPLES = 8
# An anchor counts as on the wrong body segment only farther than this (in h̄, rest surface) from
# the seam between segments: skin legitimately slides across the seam, a wrong-leaf jump lands deep
# inside the other segment.
SEAM_BAND = 3.0


# -- kinematic surface sources ---------------------------------------------------------------------

def _rigid_sheet(n=(8, 8), size=(1.0, 1.0), nframes=10, axis=(0.0, 1.0, 0.0), angle_per_frame=0.3,
                 velocity=(0.0, 0.0, 0.0), center=None):
    """A flat sheet z = 0 moved rigidly (the no-slide drift oracle of reference §11)."""
    from fem_skin.mesh import grid_sheet
    from meshes.procedural import rigid_motion
    g = grid_sheet(tuple(n), tuple(size))
    return rigid_motion(g.cells, g.points, nframes, tuple(axis), angle_per_frame, tuple(velocity),
                        center)


def _procedural(name):
    def make(**params):
        from meshes import procedural
        return getattr(procedural, name)(**params)
    return make


SURFACE_GENERATORS = {"raccoon_limb": _procedural("raccoon_limb"),
                      "folded_sheet": _procedural("folded_sheet"),
                      "bent_tube": _procedural("bent_tube"),
                      "rigid_sheet": _rigid_sheet}
_CACHE: dict = {}


def generate_surface(name: str, params: dict):
    """The AnimatedSurface of a generator (cached: the skin mesh and the effect share it)."""
    key = (name, repr(sorted(params.items())))
    if key not in _CACHE:
        _CACHE.clear()
        _CACHE[key] = SURFACE_GENERATORS[name](**params)
    return _CACHE[key]


def _rest_mesh(name):
    """[mesh] generator: the skin rest mesh = frame 0 of a kinematic surface generator; cell tags
    are the generator's face labels + 1 (raccoon: 1 torso, 2 leg)."""
    def make(**params) -> MeshData:
        s = generate_surface(name, params)
        labels = np.zeros(len(s.faces), np.int64) if s.labels is None else s.labels
        names = {"torso": 1, "leg": 2} if name == "raccoon_limb" else {"skin": 1}
        return MeshData(s.frames[0].copy(), s.faces.copy(), (labels + 1).astype(np.int32), names=names,
                        source=f"generator {name}({params})")
    return make


meshing.GENERATORS.update({name: _rest_mesh(name) for name in SURFACE_GENERATORS})


@dataclass
class LoadedSurface:
    surface: KinematicSurface
    labels: np.ndarray | None
    source: str


def load_surface(cfg: dict, scene, where: str) -> LoadedSurface:
    """The kinematic surface a scene names (generator, folder of numbered meshes, XDMF series)."""
    try:
        if "generator" in cfg:
            s = generate_surface(cfg["generator"], dict(cfg.get("params", {})))
            src = f"generator {cfg['generator']}"
            return LoadedSurface(KinematicSurface.from_arrays(s.faces, s.frames, src), s.labels, src)
        if "folder" in cfg:
            p = scene.resolve(cfg["folder"])
            return LoadedSurface(KinematicSurface.from_folder(p), None, str(p))
        p = scene.resolve(cfg["xdmf"])
        return LoadedSurface(KinematicSurface.from_xdmf(p), None, str(p))
    except SurfaceError as e:
        raise SceneError(f"{scene.path}: key '{where}': {e}") from None
    except TypeError as e:
        raise SceneError(f"{scene.path}: key '{where}.params': {e}") from None


def _surface_cfg(scene, cfg) -> dict:
    if "surface" in cfg:
        return cfg["surface"]
    m = scene.mesh
    return {"generator": m["generator"], "params": m.get("params", {})}


def _check(scene, cfg, file):
    where = "effects.skin.surface"
    if "surface" in cfg:
        s = cfg["surface"]
        keys = [k for k in ("generator", "folder", "xdmf") if k in s]
        if len(keys) != 1:
            raise SceneError(f"{file}: key '{where}' needs exactly one of 'generator', 'folder', 'xdmf'")
        unknown = set(s) - {"generator", "params", "folder", "xdmf"}
        if unknown:
            raise SceneError(f"{file}: unknown key '{where}.{sorted(unknown)[0]}' "
                             f"(known keys: folder, generator, params, xdmf)")
        if "generator" in s and s["generator"] not in SURFACE_GENERATORS:
            raise SceneError(f"{file}: key '{where}.generator': unknown surface generator "
                             f"{s['generator']!r} (known: {', '.join(sorted(SURFACE_GENERATORS))})")
        if "params" in s and not isinstance(s["params"], dict):
            raise SceneError(f"{file}: key '{where}.params' must be a table")
        for k in ("folder", "xdmf"):
            if k in s and not scene.resolve(s[k]).exists():
                raise SceneError(f"{file}: key '{where}.{k}': {scene.resolve(s[k])} does not exist")
    elif scene.mesh.get("generator") not in SURFACE_GENERATORS:
        raise SceneError(f"{file}: key '{where}' is required unless [mesh] uses a surface generator "
                         f"({', '.join(sorted(SURFACE_GENERATORS))})")
    for key in ("normal_stiffness", "tangent_stiffness"):
        v = cfg.get(key)
        if isinstance(v, str):
            kind, _, arg = v.partition(":")
            if kind not in ("expr", "point_data", "file") or not arg:
                raise SceneError(f"{file}: key 'effects.skin.{key}': {v!r} must be a number, "
                                 f"'expr:<expression of x>', 'point_data:NAME' or 'file:map.npy'")
            if kind == "expr":
                effects._compile_expr(arg, f"{file}: key 'effects.skin.{key}'")
            if kind == "file" and not scene.resolve(arg).exists():
                raise SceneError(f"{file}: key 'effects.skin.{key}': map file {scene.resolve(arg)} "
                                 f"does not exist")


SCHEMA = Table({}, {"surface": of_type(dict), "anchor_update": choice("raywalk", "projection"),
                    "normal_stiffness": of_type(int, float, str),
                    "tangent_stiffness": of_type(int, float, str),
                    "relax_phi": number(0, 1, lo_open=True), "relaxation": of_type(bool),
                    "face_anchors": of_type(bool), "max_walk_faces": number(1, integer=True)})


# -- stiffness maps ----------------------------------------------------------------------------------

def stiffness_map(spec, mesh, scene, key: str) -> np.ndarray:
    """Per local dof stiffness (non-negative, finite) from a number or a map spec."""
    where = f"{scene.path}: key 'effects.skin.{key}'"
    n = mesh.num_dofs
    if not isinstance(spec, str):
        vals = np.full(n, float(spec))
    else:
        kind, _, arg = spec.partition(":")
        if kind == "expr":
            vals = np.asarray(evaluate(arg, where, x=mesh.X.T), float)
            vals = np.broadcast_to(vals, (n,)).astype(float)
        elif kind == "point_data":
            try:
                vals = np.asarray(mesh.point_field(arg), float)
            except KeyError as e:
                raise SceneError(f"{where}: {e.args[0]}") from None
        else:
            path = scene.resolve(arg)
            try:
                full = np.load(path) if mesh.comm.rank == 0 else None
            except Exception as e:
                raise SceneError(f"{where}: cannot read map file {path}: {e}") from None
            full = mesh.comm.bcast(full, root=0)
            nin = mesh.comm.bcast(len(mesh.data.points) if mesh.comm.rank == 0 else None, root=0)
            if np.ndim(full) != 1 or len(full) != nin:
                raise SceneError(f"{where}: map file {path} has shape {np.shape(full)}, expected "
                                 f"({nin},) (one value per skin vertex)")
            vals = np.asarray(full, float)[mesh.dof_input]
        if vals.ndim != 1 or len(vals) != n:
            raise SceneError(f"{where}: {spec!r} gives shape {vals.shape}, expected one value per vertex")
    bad = np.flatnonzero(~np.isfinite(vals) | (vals < 0))
    if len(bad):
        k = bad[np.argmin(mesh.dof_input[bad])]          # report the lowest input vertex
        raise SceneError(f"{where}: stiffness must be finite and >= 0, vertex {int(mesh.dof_input[k])} "
                         f"has {vals[k]!r} ({len(bad)} bad vertices)")
    return vals


def smoothstep(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


# -- anchors --------------------------------------------------------------------------------------------

@dataclass
class Anchors:
    """(kinematic face, barycentrics) per anchor, with the face at rest for label checks."""
    face: np.ndarray
    bary: np.ndarray
    rest_face: np.ndarray
    owned: np.ndarray

    def copy(self):
        return Anchors(self.face.copy(), self.bary.copy(), self.rest_face, self.owned)


@dataclass
class FrameMetrics:
    anchor_update: float = 0.0
    max_jump: float = 0.0          # walk length (raywalk) or rest-surface distance (projection), in h̄
    max_jump_rest: float = 0.0     # rest-surface (bind pose) distance old → new anchor, in h̄
    max_jump_3d: float = 0.0       # 3D distance on the current frame, in h̄
    max_drive: float = 0.0         # largest |x − p| tangential (the skin's own sliding), in h̄
    max_drive_rest: float = 0.0    # the same drive mapped onto the rest surface, in h̄
    excess_jumps: int = 0          # anchors with rest jump > own drive (rest surface) + 1 face
    reseated: int = 0              # relaxed anchors re-seated to a nearby closest point
    max_hops: int = 0              # face-adjacency hops of the largest jumps
    faces_crossed: int = 0
    faces_crossed_max: int = 0
    crease_stops: int = 0
    boundary_stops: int = 0
    degenerate_stops: int = 0
    max_iters_stops: int = 0
    nan: int = 0
    wrong_segment: int = 0
    spring_energy: float = 0.0
    max_normal_offset: float = 0.0
    min_phi: float = 1.0
    inverted: int = 0
    relaxed: int = 0
    updates: int = 0


class Skin:
    """State and hooks of one skin effect (built by ``build_skin``)."""

    def __init__(self, ctx: Context, cfg: dict):
        self.ctx, self.cfg = ctx, cfg
        p, mesh, scene = ctx.problem, ctx.mesh, ctx.scene
        if mesh.kind != "membrane":
            raise SceneError(f"{scene.path}: [effects.skin] needs a triangle (membrane) [mesh]")
        self.problem, self.mesh, self.scene = p, mesh, scene
        self.comm = mesh.comm
        loaded = load_surface(_surface_cfg(scene, cfg), scene, "effects.skin.surface")
        self.surface, self.labels = loaded.surface, loaded.labels
        S = self.surface
        self.faces = S.faces
        self.neighbors = S.neighbors
        self.K0 = S.positions(0)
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
        self.max_walk_faces = cfg.get("max_walk_faces", 2000)
        self._index = None
        self.solves = 0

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
        self.kn_map = stiffness_map(cfg.get("normal_stiffness", 1e5), mesh, scene, "normal_stiffness")
        self.kt_map = stiffness_map(cfg.get("tangent_stiffness", 10.0), mesh, scene, "tangent_stiffness")
        self.kn_v = self.kn_map * self.vertex_area * share
        self.kt_v = self.kt_map * self.vertex_area * share
        self.kn_f = self.kn_map[self.cdofs].mean(1) * self.rest_area * (1 - share)
        self.kt_f = self.kt_map[self.cdofs].mean(1) * self.rest_area * (1 - share)

        # Initial anchors: closest point of each rest skin point on kinematic frame 0 (exact for
        # the default skin = kinematic rest mesh: every point lies on its own face).
        idx = ClosestPointIndex(self.K0, self.faces)
        rv = idx.query(mesh.X)
        rf = idx.query(Xc.mean(1))
        self.va = Anchors(rv.face, rv.bary, rv.face.copy(), self.vblocks < mesh.num_dofs_owned)
        self.fa = Anchors(rf.face, rf.bary, rf.face.copy(), self.cell_owned)
        self._adj = None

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
        ctx.output_fields.extend(self.out.values())

        self.Kt = self.K0
        self.relax_v = np.ones(nd)
        self.relax_f = np.ones(nc)
        self.phi = np.ones(nc)
        self.metrics = FrameMetrics()
        self._prepare_springs()
        self._update_relaxation(self.problem.u_blocks)
        if self.method == "raywalk" and len(self.va.face):
            # Set-up, not frame time: load the compiled walk and start its thread pool once.
            raywalk.walk(self.K0, self.faces, self.neighbors, self.va.face[:1], self.va.bary[:1],
                         np.zeros((1, 3)))
        ctx.before_solve.append(self.before_solve)
        ctx.after_solve.append(self.after_solve)
        ctx.frame_stats.append(self.frame_stats)

    # -- helpers -------------------------------------------------------------------------------
    def _sum_cells_to_vertices(self, cell_vals: np.ndarray) -> np.ndarray:
        """Σ over OWNED cells of per-(cell, vertex) values into local vertices, summed across
        ranks (reverse scatter) and copied to ghosts: identical to the serial sum."""
        arr = self._vec.array
        arr[:] = 0.0
        own = self.cell_owned
        np.add.at(arr, self.cdofs[own].ravel(), cell_vals[own].ravel())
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

    def _anchor_frames(self, a: Anchors):
        pts = raywalk.anchor_points(self.Kt, self.faces, a.face, a.bary)
        return pts, self.face_normals[a.face]

    def _prepare_springs(self):
        """Anchor points and normals on the current kinematic positions, fixed for the solve."""
        self.face_normals = unit_face_normals(self.Kt, self.faces)
        pv, nv = self._anchor_frames(self.va)
        pf, nf = self._anchor_frames(self.fa)
        self.pv, self.nv_, self.pf, self.nf_ = pv, nv, pf, nf
        self.springs.vertex_state = SpringState(pv, nv, self.kn_v * self.relax_v, self.kt_v)
        if self.face_anchors:
            self.springs.face_state = SpringState(pf, nf, self.kn_f * self.relax_f, self.kt_f)
        # Reference normal of each skin cell: its face anchor's kinematic normal (rest normal of
        # the skin cell where the kinematic face is degenerate).
        ref = np.where(np.linalg.norm(nf, axis=1, keepdims=True) > 0, nf, self.rest_normal)
        self.ref_normal.x.array.reshape(-1, 3)[self._w_dofs] = ref
        self.ref_normal.x.scatter_forward()
        self.problem.reference_normals = ref

    def _update_relaxation(self, u: np.ndarray):
        """phi per skin cell against its reference normal; smooth relaxation of normal springs."""
        x = self.mesh.X[self.cdofs] + u[self.cdofs]
        a = 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
        ref = self.problem.reference_normals
        self.phi = np.einsum("ij,ij->i", a, ref) / self.rest_area
        if self.relaxation:
            self.relax_f = smoothstep(self.phi / self.relax_phi)
            lack = self._sum_cells_to_vertices(np.repeat((1 - self.relax_f)[:, None], 3, 1))
            self.relax_v = np.clip(1.0 - lack, 0.0, 1.0)
        self.out["phi"].x.array[self._q0_dofs] = self.phi
        self._set_p1("relaxation", self.relax_v)

    # -- hooks ---------------------------------------------------------------------------------
    def before_solve(self, t):
        self.Kt, self.frame, _ = self.kinematic_positions(self.solves)
        self.solves += 1
        self._prepare_springs()

    def after_solve(self, t):
        t0 = time.perf_counter()
        u = self.problem.u_blocks
        m = self.metrics
        xv = self.mesh.X + u
        xf = xv[self.cdofs].mean(1)
        old_v, old_f = self.va.copy(), self.fa.copy()
        self._index = None
        self._nan, self._reseated = {}, {}
        res_v, res_f = self._update_all(xv, xf)
        if self.relaxation:
            self._reseat_relaxed(self.va, xv, self.relax_v < 1.0)
            self._reseat_relaxed(self.fa, xf, self.relax_f < 1.0)
        m.anchor_update += time.perf_counter() - t0
        # metrics (not part of the timed update)
        self._metrics(old_v, self.va, res_v, xv, self.pv, self.nv_)
        self._metrics(old_f, self.fa, res_f, xf, self.pf, self.nf_)
        dv, df = self.springs.offsets(u)
        m.spring_energy = self.comm.allreduce(self.springs.energy(u), op=MPI.SUM)
        dn = np.einsum("ij,ij->i", self.nv_, dv)
        dt = np.linalg.norm(dv - dn[:, None] * self.nv_, axis=1)
        m.max_normal_offset = max(m.max_normal_offset,
                                  self.comm.allreduce(float(np.abs(dn).max(initial=0.0)), op=MPI.MAX) / self.h)
        self._set_p1("normal_offset", dn)
        self._set_p1("tangent_offset", dt)
        # relaxation for the next solve, against the updated anchors' normals on this frame
        self.face_normals = unit_face_normals(self.Kt, self.faces)
        nf = self.face_normals[self.fa.face]
        self.problem.reference_normals = np.where(np.linalg.norm(nf, axis=1, keepdims=True) > 0, nf,
                                                  self.rest_normal)
        self._update_relaxation(u)
        own = self.cell_owned
        m.min_phi = min(m.min_phi, self.comm.allreduce(float(self.phi[own].min(initial=1.0)), op=MPI.MIN))
        m.inverted = max(m.inverted, self.comm.allreduce(int(np.count_nonzero(self.phi[own] <= 0)),
                                                         op=MPI.SUM))
        m.relaxed = max(m.relaxed, self.comm.allreduce(
            int(np.count_nonzero(self.relax_v[self.va.owned] < 1)), op=MPI.SUM))
        m.updates += 1

    def _update_all(self, xv: np.ndarray, xf: np.ndarray):
        """Vertex and face anchors in one walk (one call, one vertex-face incidence)."""
        if self.method != "raywalk":
            return (self._update(self.va, xv, self.pv, self.nv_),
                    self._update(self.fa, xf, self.pf, self.nf_))
        nv = len(self.va.face)
        res = raywalk.walk(self.Kt, self.faces, self.neighbors,
                           np.concatenate([self.va.face, self.fa.face]),
                           np.concatenate([self.va.bary, self.fa.bary]),
                           np.concatenate([xv - self.pv, xf - self.pf]), max_faces=self.max_walk_faces)
        out = []
        for a, sl in ((self.va, slice(0, nv)), (self.fa, slice(nv, None))):
            r = raywalk.WalkResult(res.face[sl], res.bary[sl], res.stop[sl], res.faces_crossed[sl],
                                   res.length[sl])
            ok = np.isfinite(r.bary).all(axis=1)
            if ok.all():                 # the usual case: plain copies, no masked scatter
                a.face[:], a.bary[:] = r.face, r.bary
            else:
                a.face[ok], a.bary[ok] = r.face[ok], r.bary[ok]
            out.append(r)
            self._nan[id(a)] = int(np.count_nonzero(~ok & a.owned))
        return out[0], out[1]

    def _reseat_relaxed(self, a: Anchors, x: np.ndarray, relaxed: np.ndarray):
        """Anchors whose normal spring was relaxed in the solve: closest point among the faces
        within a few rings of the walked anchor, accepted if it is within the skin point's offset
        plus one face (rest surface) of the walked anchor."""
        idx = np.flatnonzero(relaxed)
        if len(idx) == 0:
            return
        from fem_skin.closest_point import _best_of_candidates
        p = raywalk.anchor_points(self.Kt, self.faces, a.face[idx], a.bary[idx])
        off = np.linalg.norm(x[idx] - p, axis=1)
        # Only skin points that really left the surface (by more than a face; springs at full
        # stiffness hold the normal offset far below that) are re-seated.
        far = off > self.h
        idx, p, off = idx[far], p[far], off[far]
        if len(idx) == 0:
            return
        rings = np.minimum(np.ceil(off / self.h).astype(int) + 1, 8)
        ptr, cand = self._face_rings(a.face[idx], rings)
        face = np.empty(len(idx), np.int64)
        bary = np.empty((len(idx), 3))
        d2 = np.empty(len(idx))
        _best_of_candidates(np.ascontiguousarray(self.Kt, dtype=np.float64), self.faces,
                            np.ascontiguousarray(x[idx]), np.asarray(ptr, np.int64),
                            np.asarray(cand, np.int64), face, bary, d2)
        rest_jump = np.linalg.norm(raywalk.anchor_points(self.K0, self.faces, face, bary)
                                   - raywalk.anchor_points(self.K0, self.faces, a.face[idx], a.bary[idx]),
                                   axis=1)
        ok = (rest_jump <= off + self.h) & np.isfinite(bary).all(axis=1)
        a.face[idx[ok]], a.bary[idx[ok]] = face[ok], bary[ok]
        self._reseated[id(a)] = idx[ok]

    def _update(self, a: Anchors, x: np.ndarray, p: np.ndarray, n: np.ndarray):
        """Move anchors (in place) toward the skin points x; returns the walk result (or None)."""
        if self.method == "raywalk":
            res = raywalk.walk(self.Kt, self.faces, self.neighbors, a.face, a.bary, x - p,
                               max_faces=self.max_walk_faces)
            face, bary = res.face, res.bary
        else:
            if self._index is None:          # one spatial index per frame state, both anchor kinds
                self._index = ClosestPointIndex(self.Kt, self.faces)
            q = self._index.query(x)
            face, bary, res = q.face, q.bary, None
        ok = np.isfinite(bary).all(axis=1)
        a.face[ok], a.bary[ok] = face[ok], bary[ok]
        self._nan[id(a)] = int(np.count_nonzero(~ok & a.owned))
        return res

    def _metrics(self, old: Anchors, new: Anchors, res, x, p, n):
        m, h, comm, own = self.metrics, self.h, self.comm, new.owned
        S0_old = raywalk.anchor_points(self.K0, self.faces, old.face, old.bary)
        S0_new = raywalk.anchor_points(self.K0, self.faces, new.face, new.bary)
        rest = np.linalg.norm(S0_new - S0_old, axis=1) / h
        d3 = np.linalg.norm(raywalk.anchor_points(self.Kt, self.faces, new.face, new.bary) - p, axis=1) / h
        dvec = x - p
        dn = np.einsum("ij,ij->i", n, dvec)
        tang = dvec - dn[:, None] * n
        drive = np.linalg.norm(tang, axis=1) / h
        drive_rest = self._rest_length(old.face, tang) / h
        jump = res.length / h if res is not None else rest.copy()
        mx = lambda v: comm.allreduce(float(v[own].max(initial=0.0)), op=MPI.MAX)
        sm = lambda v: comm.allreduce(int(np.count_nonzero(v[own])), op=MPI.SUM)
        rs = self._reseated.get(id(new))
        if rs is not None and len(rs):
            jump[rs] = np.maximum(jump[rs], rest[rs])
        m.reseated += sm(np.isin(np.arange(len(own)), rs if rs is not None else []))
        m.max_jump = max(m.max_jump, mx(jump))
        m.max_jump_rest = max(m.max_jump_rest, mx(rest))
        m.max_jump_3d = max(m.max_jump_3d, mx(d3))
        m.max_drive = max(m.max_drive, mx(drive))
        m.max_drive_rest = max(m.max_drive_rest, mx(drive_rest))
        m.excess_jumps += sm(rest > drive_rest + 1.0)
        if res is not None:
            m.faces_crossed += comm.allreduce(int(res.faces_crossed[own].sum()), op=MPI.SUM)
            m.faces_crossed_max = max(m.faces_crossed_max, mx(res.faces_crossed.astype(float)))
            for code, name in ((raywalk.CREASE, "crease_stops"), (raywalk.BOUNDARY, "boundary_stops"),
                               (raywalk.DEGENERATE, "degenerate_stops"), (raywalk.MAX_ITERS, "max_iters_stops")):
                setattr(m, name, getattr(m, name) + sm(res.stop == code))
        else:
            m.faces_crossed += sm(new.face != old.face)
        m.nan += comm.allreduce(self._nan.get(id(new), 0), op=MPI.SUM)
        m.max_hops = max(m.max_hops, self._hops(old.face[own], new.face[own], rest[own]))

    def _rest_length(self, face: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Length on the rest surface of the tangent vectors t (n, 3) of the current faces: t is
        written in the face's edge basis (least squares) and mapped by the rest edges."""
        tri, tri0 = self.Kt[self.faces[face]], self.K0[self.faces[face]]
        E = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=2)       # (n, 3, 2)
        E0 = np.stack([tri0[:, 1] - tri0[:, 0], tri0[:, 2] - tri0[:, 0]], axis=2)
        G = np.einsum("nki,nkj->nij", E, E)
        det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] ** 2
        rhs = np.einsum("nki,nk->ni", E, t)
        safe = np.where(det > 0, det, 1.0)
        c0 = (G[:, 1, 1] * rhs[:, 0] - G[:, 0, 1] * rhs[:, 1]) / safe
        c1 = (G[:, 0, 0] * rhs[:, 1] - G[:, 0, 1] * rhs[:, 0]) / safe
        r = np.linalg.norm(E0[:, :, 0] * c0[:, None] + E0[:, :, 1] * c1[:, None], axis=1)
        return np.where(det > 0, r, np.linalg.norm(t, axis=1))

    def _face_adjacency(self):
        """Dual graph of the kinematic mesh (faces sharing an edge), built once."""
        if self._adj is None:
            from scipy.sparse import csr_matrix
            nb = self.neighbors
            r = np.repeat(np.arange(len(nb)), 3)
            c = nb.ravel()
            keep = c >= 0
            self._adj = csr_matrix((np.ones(keep.sum()), (r[keep], c[keep])), shape=(len(nb),) * 2)
        return self._adj

    def _face_rings(self, start: np.ndarray, rings: np.ndarray):
        """CSR (ptr, faces) of the faces within rings[i] edge-hops of start[i], for all i at
        once: boolean sparse products with the dual graph, one per ring."""
        from scipy.sparse import csr_matrix, diags, identity
        n, nf = len(start), len(self.faces)
        step = (self._face_adjacency() + identity(nf, format="csr")).astype(bool)
        S = csr_matrix((np.ones(n, bool), (np.arange(n), start)), shape=(n, nf))
        for k in range(1, int(rings.max(initial=0)) + 1):
            grow = diags((rings >= k).astype(float))
            S = ((grow @ S.astype(float)) @ step.astype(float) + diags((rings < k).astype(float)) @ S
                 ).astype(bool).tocsr()
        S.sort_indices()
        return S.indptr.astype(np.int64), S.indices.astype(np.int64)

    def _hops(self, f_old, f_new, jump) -> int:
        """Face-adjacency hop count (dual-graph BFS) for the largest jumps (reference §11)."""
        from scipy.sparse.csgraph import shortest_path
        moved = np.flatnonzero(f_old != f_new)
        best = 0
        if len(moved):
            top = moved[np.argsort(jump[moved])[-HOP_SAMPLES:]]
            d = shortest_path(self._face_adjacency(), unweighted=True, indices=f_old[top])
            h = d[np.arange(len(top)), f_new[top]]
            best = int(np.max(np.where(np.isfinite(h), h, -1)))
        return self.comm.allreduce(best, op=MPI.MAX)

    def wrong_segment(self) -> int:
        """Anchors on another body segment than their rest anchor, deeper than SEAM_BAND h̄ into it
        (rest surface distance to the nearest seam vertex)."""
        if self.labels is None:
            return 0
        lab = self.labels
        if not hasattr(self, "_seam_tree"):
            from scipy.spatial import cKDTree
            nb = self.neighbors
            cross = (nb >= 0) & (lab[np.maximum(nb, 0)] != lab[:, None])
            seam = np.unique(self.faces[np.any(cross, axis=1)])
            self._seam_tree = cKDTree(self.K0[seam]) if len(seam) else None
        n = 0
        for a in (self.va, self.fa):
            o = a.owned
            off = np.flatnonzero(lab[a.face[o]] != lab[a.rest_face[o]])
            if len(off) and self._seam_tree is not None:
                pts = raywalk.anchor_points(self.K0, self.faces, a.face[o][off], a.bary[o][off])
                d, _ = self._seam_tree.query(pts)
                n += int(np.count_nonzero(d > SEAM_BAND * self.h))
            else:
                n += len(off) if self._seam_tree is None else 0
        return self.comm.allreduce(n, op=MPI.SUM)

    def frame_stats(self) -> dict:
        m = self.metrics
        self.metrics = FrameMetrics()
        anchors = {k: getattr(m, k) for k in
                   ("max_jump", "max_jump_rest", "max_jump_3d", "max_drive", "max_drive_rest",
                    "excess_jumps", "reseated", "max_hops",
                    "faces_crossed", "faces_crossed_max", "crease_stops", "boundary_stops",
                    "degenerate_stops", "max_iters_stops", "nan")}
        anchors["wrong_segment"] = self.wrong_segment()
        anchors["method"] = self.method
        anchors["kinematic_frame"] = int(self.frame)
        skin = {"spring_energy": m.spring_energy, "max_normal_offset": m.max_normal_offset,
                "min_phi": m.min_phi, "inverted": m.inverted, "relaxed_vertices": m.relaxed}
        return {"time": {"anchor_update": m.anchor_update}, "anchors": anchors, "skin": skin}

    def rebind(self):
        """Re-anchor every skin point to its closest point on the current kinematic positions and
        refresh springs, reference normals and relaxation from the current skin state (a restart
        from a given skin configuration, or a test that places the skin by hand)."""
        u = self.problem.u_blocks
        xv = self.mesh.X + u
        idx = ClosestPointIndex(self.Kt, self.faces)
        for a, q in ((self.va, idx.query(xv)), (self.fa, idx.query(xv[self.cdofs].mean(1)))):
            a.face[:], a.bary[:] = q.face, q.bary
        self._index = None
        self._prepare_springs()
        self._update_relaxation(u)

    # -- access for tests and reports ------------------------------------------------------------
    def anchor_state(self):
        """(vertex faces, vertex bary, face faces, face bary) of the local anchors."""
        return self.va.face, self.va.bary, self.fa.face, self.fa.bary


@effect("skin", SCHEMA, check=_check)
def build_skin(ctx: Context, cfg: dict):
    skin = Skin(ctx, cfg)
    ctx.skin = skin
    # The kinematic surface the skin slid on goes next to the skin's XDMF (ParaView opens both).
    ctx.finish.append(lambda out, frames: write_kinematic_series(
        skin, out.path(f"{ctx.scene.name}_kinematic.xdmf"), max(frames, 1),
        ctx.scene.time["dt"], ctx.mesh.comm))
    return skin


def skin_of(sim) -> Skin:
    """The Skin object of a built Simulation."""
    return sim.ctx.skin


def write_kinematic_series(skin: "Skin", path: str | Path, frames: int, dt: float, comm):
    """The kinematic surface frames a run used, as an XDMF time series (rank 0; meshio)."""
    if comm.rank != 0:
        return
    import contextlib
    import meshio
    S = skin.surface
    n = frames
    path = Path(path).resolve()
    # meshio writes the series' HDF5 file into the working directory: write from the output folder
    with contextlib.chdir(path.parent), meshio.xdmf.TimeSeriesWriter(path.name) as w:
        w.write_points_cells(skin.K0, [("triangle", S.faces)])
        for k in range(n):
            X = S.positions(k)
            w.write_data((k + 1) * dt, point_data={"position": X, "displacement": X - skin.K0})
