"""The IPC barrier as a Python-layer term of the Problem (contact.md §1–§6).

One ipctk CollisionMesh holds the flesh (or skin) collision vertices first, in the order of the
CollisionSurface (fem_skin.contact.surface: every surface vertex on every rank, by input id),
then the vertices of every bone at their current pose:

    E(u) = κ Σ_pairs b(d², d̂²) + [μ > 0] D(x − x_lag),     b(s, ŝ) = −(s − ŝ)² ln(s / ŝ)

ipctk evaluates b on squared distances; its gradient and Hessian are row-major (x0, y0, z0, x1 …)
like the P1 blocks, so rows 3i … 3i+2 of collision vertex i < n_flesh go to its dof block, added
by the rank that owns it (every rank computes the same collision set; the energy counts once, on
rank 0). Bone rows are dropped: a bone is kinematic (fixed during a solve), so the flesh block is the exact
partial derivative. The Hessian follows the solver's tangent ("adaptive", default): exact while
the solver assembles its exact tangent, projected per pair to PSD (ipctk's CLAMP) in the
iterations where it projects its element Hessians (after a shortened step, or where the exact
step is no descent direction); "none", "clamp", "abs" fix it for every iteration.

Which pairs exist is a CollisionFilter: bone–bone never; flesh–flesh only with self-collision;
start-state exclusions (vertex patches) on top.

Stiffness: κ_min of ipctk's ``initial_barrier_stiffness`` for a nodal stiffness scale m̄ (E·h̄,
E averaged over the collision surface by area: the quasi-static analogue of IPC's average nodal
mass), doubled by
``update_barrier_stiffness`` (up to κ_max = 100 κ_min) when the minimum distance keeps shrinking
below 1e-9·bbox; or a fixed κ from the scene.

Friction (μ > 0) is IPC's lagged smoothed Coulomb potential with the displacement increment of
the step as "velocity" (h = 1): the normal forces and tangent bases are frozen at the start of the
step (``begin_step``), ε is a slip length in scene units below which friction is static-like.
"""
from __future__ import annotations

import time

import ipctk
import numpy as np
import scipy.sparse as sp
from petsc4py import PETSc

PROJECTIONS = {"clamp": ipctk.PSDProjectionMethod.CLAMP, "abs": ipctk.PSDProjectionMethod.ABS,
               "none": ipctk.PSDProjectionMethod.NONE, "adaptive": None}


class ContactTerm:
    """The barrier (+ friction) energy with its gradient and PSD Hessian; see the module text.

    ``surface``: the flesh collision vertices and triangles (a CollisionSurface; edges follow
    from the triangles); ``bone_faces``: each bone's triangles in its own vertex indices;
    ``bone_vertices``: their positions at the start pose."""

    name = "contact"

    def __init__(self, problem, surface, bone_vertices: list, bone_faces: list, dhat: float,
                 self_collision: bool, stiffness_scale: float, stiffness: float | None = None,
                 projection: str = "adaptive", friction: float = 0.0, friction_eps: float = 1e-4):
        self.problem, self.mesh = problem, problem.mesh
        self.surface = surface
        self.n_flesh = n = surface.n
        self.bone_slices = []
        F = [surface.faces]
        off = n
        for bv, bf in zip(bone_vertices, bone_faces):
            self.bone_slices.append(slice(off, off + len(bv)))
            F.append(np.asarray(bf, np.int64) + off)
            off += len(bv)
        self.faces = np.vstack(F).astype(np.int32)
        self.edges = ipctk.edges(self.faces) if len(self.faces) else np.zeros((0, 2), np.int32)
        self.x_bones = np.vstack([np.zeros((0, 3))] + [np.asarray(b, float) for b in bone_vertices])
        rest = np.vstack([surface.rest, self.x_bones])
        self.cm = ipctk.CollisionMesh(rest, self.edges, self.faces)
        self.groups = np.r_[np.zeros(n, np.int32), np.ones(len(self.x_bones), np.int32)]
        self.self_collision = self_collision
        self.set_exclusions(None)
        self.dhat = float(dhat)
        self.barrier = ipctk.BarrierPotential(self.dhat, 1.0)
        self.projection = PROJECTIONS[projection]
        self.bbox = ipctk.world_bbox_diagonal_length(rest)
        self.fixed_stiffness = stiffness
        self.stiffness_scale = float(stiffness_scale)
        if stiffness is None:
            zero = np.zeros(rest.size)
            self.kappa, self.kappa_max = ipctk.initial_barrier_stiffness(
                self.bbox, self.barrier.barrier, self.dhat, stiffness_scale, zero, zero)
        else:
            self.kappa = self.kappa_max = float(stiffness)
        self.mu, self.friction_eps = float(friction), float(friction_eps)
        self.friction = ipctk.FrictionPotential(self.friction_eps) if self.mu > 0 else None
        self.tangential = None
        self.x_lag = None
        self.d2_prev = np.inf
        self.time = 0.0                      # seconds spent in this term (energy, derivatives)
        self._cache_key, self._cache = None, None
        self._hessian_key, self._hessian = None, None

    # -- geometry --------------------------------------------------------------------------------
    def set_exclusions(self, patches: np.ndarray | None):
        """Pairs the collision set may hold: bone–bone never, flesh–flesh with self-collision only,
        and no pair between two vertices of one start-state exclusion patch."""
        n = self.n_flesh
        base = (ipctk.make_static_obstacle_filter(n) if self.self_collision
                else ipctk.make_vertex_patches_filter(self.groups))
        self._filter = base if patches is None else base & ipctk.make_vertex_patches_filter(
            np.asarray(patches, np.int32))
        self.cm.can_collide = self._filter
        self._cache_key = None

    def allowed(self, i: int, j: int) -> bool:
        return bool(self._filter(int(i), int(j)))

    def set_bones(self, x_bones: np.ndarray):
        self.x_bones = np.asarray(x_bones, float)
        self._cache_key = None

    def positions(self, u: np.ndarray) -> np.ndarray:
        """Collision-mesh vertex positions for displacement blocks u (n_local, 3): the same on
        every rank (collective)."""
        return np.vstack([self.surface.positions(u), self.x_bones])

    def collisions(self, X: np.ndarray) -> ipctk.NormalCollisions:
        key = X.tobytes()
        if key != self._cache_key:
            C = ipctk.NormalCollisions()
            C.build(self.cm, X, self.dhat)
            self._cache_key, self._cache = key, C
        return self._cache

    # -- the lagged state of one step ------------------------------------------------------------
    def begin_step(self, u: np.ndarray, grad_other: np.ndarray | None = None):
        """Before a solve (bones at their last pose): set κ by ipctk's gradient balance
        (IPC's initKappa: κ = −g_B·g_E/‖g_B‖² clamped to [κ_min, κ_max], g_E the gradient of the
        other energies on the collision vertices, ``grad_other``; κ_min without contact pairs),
        note the closest approach for the per-iteration update, freeze the friction lag state."""
        X = self.positions(u)
        C = self.collisions(X)
        d2 = C.compute_minimum_distance(self.cm, X)
        if self.fixed_stiffness is None and grad_other is not None:
            gB = np.zeros(X.shape)
            if len(C):
                gB = np.asarray(self.barrier.gradient(C, self.cm, X)).reshape(-1, 3)
            gE = np.zeros(X.shape)
            gE[: self.n_flesh] = grad_other
            self.kappa, self.kappa_max = self.surface.same_on_all_ranks(
                ipctk.initial_barrier_stiffness(self.bbox, self.barrier.barrier, self.dhat,
                                                self.stiffness_scale, gE.ravel(), gB.ravel()))
        self.d2_prev = d2
        self._hessian_key = None
        if self.friction is not None:
            self.x_lag = X
            self.tangential = ipctk.TangentialCollisions()
            self.tangential.build(self.cm, X, self.collisions(X),
                                  ipctk.BarrierPotential(self.dhat, self.kappa), self.mu)

    def after_iteration(self, u: np.ndarray) -> bool:
        """Between Newton iterations only (a line search compares values of one energy): κ
        doubles (ipctk's update_barrier_stiffness, up to κ_max) while the closest approach keeps
        shrinking below 1e-9·bbox. True when κ changed."""
        X = self.positions(u)
        d2 = self.collisions(X).compute_minimum_distance(self.cm, X)
        changed = False
        if self.fixed_stiffness is None and np.isfinite(d2) and np.isfinite(self.d2_prev):
            kappa = self.surface.same_on_all_ranks(ipctk.update_barrier_stiffness(
                self.d2_prev, d2, self.kappa_max, self.kappa, self.bbox))
            changed = kappa != self.kappa
            self.kappa = kappa
        self.d2_prev = d2
        return changed

    def end_step(self, u: np.ndarray):
        X = self.positions(u)
        self.d2_prev = self.collisions(X).compute_minimum_distance(self.cm, X)

    # -- energy, gradient, Hessian (the PythonTerm protocol) -------------------------------------
    def energy(self, u: np.ndarray) -> float:
        """This rank's share of E (the PythonTerm protocol: summed over ranks): all of it on
        rank 0, none elsewhere (every rank holds the whole collision set)."""
        t0 = time.perf_counter()
        X = self.positions(u)
        e = self.kappa * self.barrier(self.collisions(X), self.cm, X)
        if self.tangential is not None:
            e += self.friction(self.tangential, self.cm, X - self.x_lag)
        self.time += time.perf_counter() - t0
        return float(e) if self.surface.comm.rank == 0 else 0.0

    def barrier_energy(self, u: np.ndarray) -> float:
        X = self.positions(u)
        return float(self.kappa * self.barrier(self.collisions(X), self.cm, X))

    def full_gradient(self, u: np.ndarray) -> np.ndarray:
        """∂E/∂x of every collision vertex, flesh then bones, (n_all, 3)."""
        X = self.positions(u)
        g = self.kappa * self.barrier.gradient(self.collisions(X), self.cm, X)
        if self.tangential is not None:
            g = g + self.friction.gradient(self.tangential, self.cm, X - self.x_lag)
        return g.reshape(-1, 3)

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """∂E/∂x of the flesh collision vertices, (n_flesh, 3)."""
        return self.full_gradient(u)[: self.n_flesh]

    def bone_gradient(self, u: np.ndarray) -> np.ndarray:
        """∂E/∂X_b of the bone vertices, (n_bone_vertices, 3): what resists moving the bones."""
        return self.full_gradient(u)[self.n_flesh:]

    def current_projection(self):
        """The PSD projection of this assembly: fixed, or ("adaptive") CLAMP exactly when the
        solver projects its own tangent: an exact contact Hessian inside a projected tangent can
        keep the step from descending, a projected one inside an exact tangent slows Newton
        (measured on bicep_bone, README)."""
        if self.projection is not None:
            return self.projection
        return (ipctk.PSDProjectionMethod.CLAMP if self.problem.tangent_projected
                else ipctk.PSDProjectionMethod.NONE)

    def full_hessian(self, u: np.ndarray) -> sp.csr_matrix:
        """∂²E/∂x² of all collision vertices (flesh then bones), PSD-projected per pair as
        ``current_projection`` says; kept for the state and projection it was computed at (the
        solver's lifting of a bone step reads it right after the tangent's assembly)."""
        X = self.positions(u)
        proj = self.current_projection()
        key = (X.tobytes(), int(proj), self.kappa)
        if self._hessian_key != key:
            H = self.kappa * self.barrier.hessian(self.collisions(X), self.cm, X, proj)
            if self.tangential is not None:
                H = H + self.friction.hessian(self.tangential, self.cm, X - self.x_lag, proj)
            self._hessian_key, self._hessian = key, sp.csr_matrix(H)
        return self._hessian

    def hessian(self, u: np.ndarray) -> sp.csr_matrix:
        """∂²E/∂x² of the flesh collision vertices (3 n_flesh square)."""
        m = 3 * self.n_flesh
        return self.full_hessian(u)[:m, :m]

    def lifting(self, u: np.ndarray, dX: np.ndarray) -> np.ndarray:
        """H_fb ΔX_b (n_flesh, 3): the linearised change of the flesh gradient when the bones
        move by dX (n_bone_vertices, 3) with the flesh held."""
        m = 3 * self.n_flesh
        H = self.full_hessian(u)
        return (H[:m, m:] @ np.asarray(dX, float).ravel()).reshape(-1, 3)

    def add_rows(self, b: np.ndarray, values: np.ndarray) -> None:
        """b[block of vertex i] += values[i] (values (n_flesh, 3)) for the vertices this rank
        owns, unconstrained components only."""
        s = self.surface
        self.problem.add_residual_blocks(b, s.own_blocks, values[s.own_index])

    def add_residual(self, problem, u: np.ndarray, b: np.ndarray) -> None:
        t0 = time.perf_counter()
        self.add_rows(b, self.gradient(u))
        self.time += time.perf_counter() - t0

    def add_jacobian(self, problem, u: np.ndarray, A: PETSc.Mat) -> None:
        t0 = time.perf_counter()
        s = self.surface
        fixed = s.values(problem.bc_mask)              # per collision vertex, from its owner
        H = sp.bsr_matrix(self.hessian(u), blocksize=(3, 3))
        H.eliminate_zeros()
        rows = np.repeat(np.arange(self.n_flesh), np.diff(H.indptr))
        keep = s.owned[rows]                           # this rank's rows; columns of any rank
        rows, cols, K = rows[keep], H.indices[keep], H.data[keep]
        # Contact pairs couple vertices outside the FE sparsity; the pattern changes per step.
        # Every rank sets it, rows or not: MPIAIJ's assembly then takes one more collective step
        # on every rank (set on some only, the ranks wait in different collectives).
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        if len(rows):                  # (petsc4py's RCV insertion divides by the row count)
            K = K * ~fixed[rows][:, :, None] * ~fixed[cols][:, None, :]
            gr, gc = s.petsc_blocks[rows], s.petsc_blocks[cols]
            A.setValuesBlockedRCV(gr.reshape(-1, 1).astype(PETSc.IntType),
                                  gc.reshape(-1, 1).astype(PETSc.IntType),
                                  K.reshape(-1, 9), addv=PETSc.InsertMode.ADD_VALUES)
        self.time += time.perf_counter() - t0

    # -- diagnostics -----------------------------------------------------------------------------
    def state_report(self, u: np.ndarray) -> dict:
        X = self.positions(u)
        C = self.collisions(X)
        d2 = C.compute_minimum_distance(self.cm, X)
        return {"active_pairs": len(C), "min_distance": float(np.sqrt(d2)) if np.isfinite(d2) else None,
                "barrier_energy": float(self.kappa * self.barrier(C, self.cm, X)),
                "stiffness": float(self.kappa)}

    def has_intersections(self, u: np.ndarray) -> bool:
        return bool(ipctk.has_intersections(self.cm, self.positions(u)))
