"""``contact``: IPC contact (fem_skin.contact) between the simulated mesh and rigid animated bones,
and optionally of the mesh with itself (skin folding in a crease, two muscles, flesh on flesh).

Collision vertices are the mesh boundary (tets: outer surface and cavity walls; membranes: the
whole sheet), plus every interior vertex with ``surface = "all"`` (a bone overlapping the flesh
rather than sitting in a cavity: then each vertex, not only the boundary, is kept out of it).

Each solve moves the bones from their last pose to their pose at t inside Newton
(fem_skin.contact.motion: the flesh step is the linear response to the bones' step, CCD checks
both together, the solve ends only with the bones on target); κ is set by ipctk's gradient
balance at the start of a solve and adapted between iterations; the friction lag state is frozen
per solve. A bone whose motion the flesh cannot make way for (held on its far side) ends the
solve with DIVERGED_MOTION_BLOCKED naming the bone and its closest approach.

Under MPI (contact.md §10) every rank holds the whole collision surface (fem_skin.contact.surface:
gathered by input vertex id), builds the same collision set, CCD bound, κ and bone motion from
the same gathered positions, and adds only the rows of the vertices it owns; the per-frame
record is the same on every rank.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from fem_skin.config import fields
from fem_skin.effects.base import Effect
from fem_skin.config.schema import ListOfTables, SceneError, Table, choice, list_of, number, of_type, vector

KEYFRAME = Table({"t": number()}, {"angle": number(), "translation": vector(3)})
BONE = Table({}, {
    "name": of_type(str),
    "capsule": Table({"length": number(0), "radius": number(0, lo_open=True)},
                     {"h": number(0, lo_open=True), "center": vector(3), "axis": vector(3)}),
    "box": Table({"size": vector(3)}, {"center": vector(3)}),
    "file": of_type(str), "scale": number(0, lo_open=True),
    "motion": Table({}, {"axis": vector(3), "center": vector(3), "angle": of_type(str, int, float),
                         "translation": list_of(of_type(str, int, float)),
                         "keyframes": ListOfTables(KEYFRAME)})})
SHAPES = ("capsule", "box", "file")
CONTACT = Table({"dhat": number(0, lo_open=True)}, {
    "bones": ListOfTables(BONE),
    "self_collision": of_type(bool),
    "surface": choice("boundary", "all"),
    "stiffness": number(0, lo_open=True),
    "hessian_projection": choice("adaptive", "clamp", "abs", "none"),
    "friction": number(0),
    "friction_eps": number(0, lo_open=True),
    "start_intersections": choice("refuse", "exclude"),
    "ccd_tolerance": number(0, lo_open=True),
    "threads": number(1, integer=True),
    "stage_angle": number(0, lo_open=True),
    "prevent_inversion": of_type(bool)})


class Contact(Effect):
    """Handles: ``term`` (the ContactTerm), ``ccd`` (the line-search filter), ``motion`` (the
    BoneMotion the solver moves), ``inversion`` (InversionFilter with prevent_inversion, else the InversionGuard; None in 2D), ``bones``
    (Bone list), ``force`` (P1 vector Function: per-vertex contact force −∂E/∂x, written each
    frame), ``excluded_pairs`` (start-state crossings switched off), ``history`` (per-solve
    records)."""
    NAME = "contact"
    SCHEMA = CONTACT
    ORDER = 150

    @classmethod
    def check(cls, scene, cfg, file):
        if not cfg.get("bones") and not cfg.get("self_collision", False):
            raise SceneError(f"{file}: [effects.contact] needs 'bones' or self_collision = true")
        for i, b in enumerate(cfg.get("bones", [])):
            where = f"{file}: effects.contact.bones[{i}]"
            if sum(k in b for k in SHAPES) != 1:
                raise SceneError(f"{where}: needs exactly one of 'capsule', 'box' or 'file'")
            if "box" in b and min(b["box"]["size"]) <= 0:
                raise SceneError(f"{where}.box.size: every size must be positive")
            if "file" in b and not scene.resolve(b["file"]).exists():
                raise SceneError(f"{where}.file: {scene.resolve(b['file'])} does not exist")
            m = b.get("motion", {})
            if "keyframes" in m and ("angle" in m or "translation" in m):
                raise SceneError(f"{where}.motion: give 'keyframes' or 'angle'/'translation', not both")
            if "translation" in m and len(m["translation"]) != 3:
                raise SceneError(f"{where}.motion.translation: needs three expressions of t")
            if np.linalg.norm(m.get("axis", [0.0, 0.0, 1.0])) == 0:
                raise SceneError(f"{where}.motion.axis: must be non-zero")
            for e in ([m["angle"]] if "angle" in m else []) + m.get("translation", []):
                fields.check_of_time(e, f"{where}.motion", scene.time)    # finite at every t
            if "capsule" in b and np.linalg.norm(b["capsule"].get("axis", [1.0, 0, 0])) == 0:
                raise SceneError(f"{where}.capsule.axis: must be non-zero")

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        mesh, p = ctx.mesh, ctx.problem
        file = ctx.scene.path
        import ipctk
        from fem_skin.contact.barrier import ContactTerm
        from fem_skin.trimesh.geometry import mean_edge_length
        from fem_skin.contact.surface import CollisionSurface
        from fem_skin.contact.bones import bone_from_config
        from fem_skin.contact.ccd import CCDFilter, crossing_pairs, describe_pairs, exclusion_patches
        from fem_skin.contact.inversion import InversionFilter, InversionGuard
        from fem_skin.contact.motion import BoneMotion
        self.problem, self.mesh, self.file = p, mesh, file
        # One thread by default: ipctk's collision sets are then the same run to run (with TBB
        # threads their order varies, and with it Newton's path near contact).
        ipctk.set_num_threads(cfg.get("threads", 1))
        self.dhat = cfg["dhat"]
        self.tolerance = cfg.get("ccd_tolerance", min(1e-6, 1e-3 * self.dhat))
        self.bones = [bone_from_config(b, f"{file}: effects.contact.bones[{i}]", ctx.scene)
                      for i, b in enumerate(cfg.get("bones", []))]
        E = np.zeros(mesh.num_cells)
        for m in ctx.materials:
            E[mesh.region_cells(m.region)] = m.youngs_modulus
        # membranes: the sheet itself
        surface = CollisionSurface.of_mesh(mesh, cfg.get("surface", "boundary") == "all", E)
        self.h = h = mean_edge_length(surface.rest, surface.faces)
        E_surface = _surface_modulus(surface)
        self.t = 0.0
        self.term = ContactTerm(p, surface, [b.vertices(0.0) for b in self.bones],
                                [b.faces for b in self.bones], self.dhat,
                                cfg.get("self_collision", False), stiffness_scale=E_surface * h,
                                stiffness=cfg.get("stiffness"),
                                projection=cfg.get("hessian_projection", "adaptive"),
                                friction=cfg.get("friction", 0.0),
                                friction_eps=cfg.get("friction_eps", 1e-3 * h))
        # -- the start state (frame 0): CCD must never start from a crossing state -------------
        u = p.u_blocks
        X = self.term.positions(u)
        pairs = crossing_pairs(self.term, X)
        self.excluded_pairs = len(pairs)
        if pairs:
            names = [b.name for b in self.bones]
            text = describe_pairs(self.term, pairs, names)
            if cfg.get("start_intersections", "refuse") == "refuse":
                raise SceneError(f"{file}: [effects.contact]: the start state (frame 0) intersects: "
                                 f"{text}. Move the bones apart or set "
                                 f"effects.contact.start_intersections = \"exclude\"")
            self.term.set_exclusions(exclusion_patches(self.term, X, pairs, [b.faces for b in self.bones]))
            if mesh.comm.rank == 0:
                print(f"[contact] {file}: frame 0 starts with {len(pairs)} crossing edge-triangle "
                      f"pairs; excluded from contact (those vertices may pass through each "
                      f"other): {text}", file=sys.stderr)
        d2 = self.term.collisions(X).compute_minimum_distance(self.term.cm, X)
        if np.isfinite(d2) and d2 <= 0:
            raise SceneError(f"{file}: [effects.contact]: the start state (frame 0) has touching "
                             f"elements (distance 0); move them apart")
        self.motion = BoneMotion(self.term, self.bones, [b.name for b in self.bones],
                                 cfg.get("stage_angle", 0.25), self.tolerance)
        self.ccd = CCDFilter(self.term, self.tolerance, self.motion)
        # tets only: prevent_inversion keeps every tet SLACK short of flat along each step; else
        # the guard refuses only the steps that would turn a tet inside out
        self.inversion = ((InversionFilter if cfg.get("prevent_inversion", False) else InversionGuard)(mesh)
                          if mesh.dim == 3 else None)
        p.add_python_term(self.term)
        self.force = fem.Function(p.V, name="contact_force")
        self.history: list[dict] = []
        self._frame = _FrameTimer()
        self.u_solved = None          # the state after the last solve: collision free

    # -- around each solve -----------------------------------------------------------------------
    def before_solve(self, t):
        t0 = time.perf_counter()
        self._frame.start(t0)
        p, term = self.problem, self.term
        u = p.u_blocks
        # Effects before this one may have moved the state (inertia's predictor x_n + h v): that
        # jump is no Newton step, so no CCD saw it. Start from the last solved (collision-free)
        # state instead when the predicted one cannot be reached without a collision.
        moved = self.u_solved is not None and not np.array_equal(self.u_solved, u)
        if p.comm.allreduce(moved, op=MPI.LOR):         # CCD below is collective
            from fem_skin.contact.ccd import step_is_free
            if not step_is_free(term, term.positions(self.u_solved), term.positions(u), self.tolerance):
                p.u.x.array[:] = self.u_solved.ravel()
                p.u.x.scatter_forward()
        self.motion.begin(self.t, t if self.bones else self.t)
        term.begin_step(p.u_blocks, self._other_gradient())
        self.ccd.min_step = 1.0
        if self.inversion is not None:
            self.inversion.last = None                  # its failure report: this solve's only
        self._frame.add(time.perf_counter() - t0)

    def _other_gradient(self) -> np.ndarray:
        """The gradient of every other energy on the flesh collision vertices (free components),
        for κ's gradient balance."""
        p = self.problem
        b = p.b
        from fem_skin.fem import compat
        p.assemble_residual(compat.petsc_vec(p.u), b)
        s = self.term.surface
        g = s.values(b.getArray(readonly=True).reshape(-1, 3))     # owned rows, assembled
        g -= self.term.gradient(p.u_blocks)
        g[s.values(p.bc_mask)] = 0.0
        return g

    def after_solve(self, t):
        t0 = time.perf_counter()
        if self.bones:
            self.t = t
        u = self.problem.u_blocks
        self.u_solved = u.copy()
        self.term.end_step(u)
        rep = self.term.state_report(u)
        rep["ccd_step_min"] = self.ccd.min_step
        rep["intersecting"] = self.term.has_intersections(u)     # pairs that may collide
        rep["bone_iterations"] = self.motion.iterations
        self.history.append({"t": t, **rep})
        F = np.zeros_like(u)
        F[self.term.surface.local_blocks] = -self.term.gradient(u)[self.term.surface.local_index]
        self.force.x.array[:] = F.ravel()
        self._frame.add(time.perf_counter() - t0)

    def line_search_filters(self):
        return [self.ccd] + ([self.inversion] if self.inversion is not None else [])

    def prescribed_motions(self):
        return [self.motion] if self.bones else []

    # -- resume ----------------------------------------------------------------------------------
    def checkpoint(self):
        # What the next frame's first solve reads: the bones' last pose (the carried jump starts
        # there), the last collision-free state (the fallback start), κ and the last closest
        # approach (κ adapts to how it changes).
        state = {"t": self.t, "kappa": self.term.kappa, "d2_prev": self.term.d2_prev}
        if self.u_solved is not None:
            state["vertex/u_solved"] = self.u_solved.copy()
        return state

    def restore(self, state):
        self.t = float(state["t"])
        if self.bones:
            self.motion.set_pose(np.vstack([b.vertices(self.t) for b in self.bones]))
        self.term.kappa, self.term.d2_prev = float(state["kappa"]), float(state["d2_prev"])
        self.u_solved = (np.asarray(state["vertex/u_solved"]).reshape(-1, 3).copy()
                         if "vertex/u_solved" in state else None)

    # -- reports ---------------------------------------------------------------------------------
    def output_fields(self):
        return [self.force]

    def frame_stats(self):
        from fem_skin.contact.inversion import InversionGuard
        from fem_skin.contact.report import closest_approach, intersecting_pairs, inverted_tets
        solves = self.history[self._frame.first_solve:]
        self._frame.first_solve = len(self.history)
        u = self.problem.u_blocks
        last = solves[-1] if solves else self.term.state_report(u)
        t0 = time.perf_counter()
        gap, vertex = closest_approach(self.term, u) if self.bones else (None, None)
        crossing = intersecting_pairs(self.term, u)
        n_inv, min_j = inverted_tets(self.mesh, u)
        self._frame.add(time.perf_counter() - t0)
        inv_s = self.inversion.time if self.inversion is not None else 0.0
        contact_s = self._frame.hook_s + self.term.time + self.ccd.time + inv_s
        wall = time.perf_counter() - self._frame.t_start
        share = (lambda s: s / wall if wall > 0 else 0.0)
        gaps = [g for g in (gap, last["min_distance"]) if g is not None and np.isfinite(g)]
        rec = {"active_pairs": last["active_pairs"],
               # the true closest flesh-bone distance (exact, also beyond d̂), or a self-contact
               # pair within d̂ if closer; None only without bones and without pairs
               "min_distance": min(gaps) if gaps else None,
               "min_distance_bones": gap if gap is not None and np.isfinite(gap) else None,
               "closest_vertex": vertex,
               "min_distance_active": last["min_distance"],
               "barrier_energy": last["barrier_energy"], "stiffness": last["stiffness"],
               "intersecting_pairs": crossing, "intersecting": crossing > 0,
               "inverted_tets": n_inv, "min_jacobian": min_j,
               "bone_iterations": sum(s["bone_iterations"] for s in solves),
               "ccd_step_min": min((s["ccd_step_min"] for s in solves), default=1.0),
               "ccd_calls": self.ccd.calls, "ccd_s": self.ccd.time, "ccd_share": share(self.ccd.time),
               "time_s": contact_s, "time_share": share(contact_s)}
        if isinstance(self.inversion, InversionGuard):
            # line-search trials refused for inverting a tet (on the rank that refused most)
            rec["inversion_refused"] = self.mesh.comm.allreduce(self.inversion.refused, op=MPI.MAX)
            self.inversion.time, self.inversion.refused = 0.0, 0
        elif self.inversion is not None:
            rec["inversion_step_min"] = self.mesh.comm.allreduce(self.inversion.min_step, op=MPI.MIN)
            self.inversion.time, self.inversion.min_step = 0.0, 1.0
        self.term.time = self.ccd.time = 0.0
        self.ccd.calls = 0
        self._frame.reset()
        return {"contact": rec}


class _FrameTimer:
    """Wall time of a frame (first before_solve → frame_stats) and the time spent in the hooks."""

    def __init__(self):
        self.first_solve = 0
        self.reset()

    def reset(self):
        self.t_start, self.hook_s = None, 0.0

    def start(self, now):
        if self.t_start is None:
            self.t_start = now

    def add(self, seconds):
        self.hook_s += seconds


def _surface_modulus(surface) -> float:
    """Young's modulus averaged over the collision surface by area (``face_values``: E of each
    face's cell): the stiffness the barrier meets (IPC scales κ by the average nodal mass). The
    maximum over all materials made κ 6x too stiff for the bicep's soft belly (its tendons are
    100x stiffer), README "Contact"."""
    P = surface.rest[surface.faces]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    return float((surface.face_values * area).sum() / max(area.sum(), 1e-300))


EFFECT = Contact
