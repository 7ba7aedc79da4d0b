"""Rigid bones moved by the Newton solve itself (IPC's prescribed motion, contact.md §10-11).

A solve takes the bones from their last pose to their pose at t. The bone vertices X are a state
of the solve next to u: every Newton iteration has the bones' remaining step ΔX = X* − X, the
flesh step d solves K d = −(R + H_fb ΔX) (H_fb: the barrier Hessian between flesh and bone
vertices, so the flesh in contact moves with the bone in one step), continuous collision
detection checks the combined straight-line motion (flesh u → u + d, bones X → X + ΔX), and the
accepted fraction α moves both. While the bones are off target the line search judges the merit
Π + ρ/2 ‖X − X*‖² (ρ just large enough that the combined step descends); once a full step is
taken they sit exactly on target and Newton goes on as without moving bones. A solve converges
only with the bones on target.

Large rotations are split into stages (``stage_angle``, radians): the bones pass through their
rigid poses along the path, each reached before the next is aimed at, so a straight-line step
between two poses never cuts far inside the arc (the midpoint of a chord of angle θ lies
cos(θ/2) of the way out from the axis).

The solver's protocol (fem_skin.solver.newton, "Prescribed motions"): ``on_target``,
``begin_iteration``, ``add_lifting``, ``energy_slope``, ``distance2``, ``move``, ``accept``,
``after_iteration``, ``restore``, ``failure_report``.
"""
from __future__ import annotations

import math

import numpy as np

from fem_skin.contact.bones import Bone

PENALTY = 1.0e3
BLOCK_STEPS, BLOCK_FRACTION, BLOCK_GAP = 3, 1e-2, 0.05


class BoneMotion:
    """The bones of one contact effect as one prescribed motion of the Newton solve."""

    def __init__(self, term, bones: list[Bone], names: list[str], stage_angle: float = 0.25,
                 tolerance: float = 1e-6):
        self.term, self.bones, self.names = term, bones, names
        self.stage_angle = float(stage_angle)
        self.tolerance = float(tolerance)
        off = term.n_flesh
        self.slices = [slice(s.start - off, s.stop - off) for s in term.bone_slices]
        self.X = np.array(term.x_bones, float)          # bone vertices now (the state)
        self.X_start = self.X.copy()
        self.targets: list[np.ndarray] = []            # stage poses; last: the pose at t1
        self.stage = [0] * len(bones)                  # per bone: the next stage to reach
        self.dX = np.zeros_like(self.X)
        self.stepping = False                          # this iteration's step moves the bones
        self.t0 = self.t1 = 0.0
        self.iterations = 0                            # Newton steps that moved bones
        self.fractions: list[float] = []               # each one's fraction of the way left
        self.free_moves = 0                            # bone-only moves (no flesh in the way)
        self._submeshes = None                         # per bone: flesh + that bone (distances)

    # -- a solve ---------------------------------------------------------------------------------
    def begin(self, t0: float, t1: float) -> None:
        """Aim at the poses at t1 from the current bone vertices (the pose at t0)."""
        self.t0, self.t1 = float(t0), float(t1)
        self.X_start = self.X.copy()
        self.iterations = self.free_moves = 0
        self.fractions = []
        self.targets = []
        n = 0
        if self.bones and t1 != t0:
            turn = max(abs(b.motion.parameters(t1)[0] - b.motion.parameters(t0)[0]) for b in self.bones)
            n = max(1, math.ceil(turn / self.stage_angle)) if self.stage_angle > 0 else 1
            self.targets = [np.vstack([b.vertices(t0 + (t1 - t0) * k / n) for b in self.bones])
                            for k in range(1, n + 1)]
        # a bone that does not move between t0 and t1 is on target from the start
        self.stage = [n if not self.targets or np.array_equal(self.targets[-1][s], self.X[s]) else 0
                      for s in self.slices]
        self._delta()

    def _delta(self):
        self.dX = np.zeros_like(self.X)
        for k, s in enumerate(self.slices):
            if self.stage[k] < len(self.targets):
                self.dX[s] = self.targets[self.stage[k]][s] - self.X[s]

    @property
    def final(self) -> np.ndarray:
        return self.targets[-1] if self.targets else self.X

    def _moving(self) -> list[int]:
        return [k for k in range(len(self.slices)) if self.stage[k] < len(self.targets)]

    # -- the solver's protocol -------------------------------------------------------------------
    def on_target(self) -> bool:
        return not self._moving()

    def advance_free(self) -> bool:
        """IPC's scripted step before Newton (AnimScripter::stepAnimScript moves the scripted
        vertices by their collision-free step with everything else held): a bone with no flesh
        within d̂ moves on, stage by stage, by as much as keeps it d̂/2 from the flesh. Its
        surface points move on straight lines by at most L = max ‖ΔX_v‖, so from a distance D
        a fraction (D − d̂/2)/L keeps that margin exactly, no CCD needed. True when a bone
        moved (the energy then changed)."""
        moving = self._moving()
        if not moving:
            return False
        dhat = self.term.dhat
        moved = False
        for k in moving:
            s = self.slices[k]
            while self.stage[k] < len(self.targets):
                step = self.targets[self.stage[k]][s] - self.X[s]
                L = float(np.linalg.norm(step, axis=1).max())
                if L > 0.0:
                    D = self._distance(k, L + 0.5 * dhat)
                    if D <= dhat:                  # in contact: the coupled Newton step moves it
                        break
                    f = min(1.0, (D - 0.5 * dhat) / L)
                    if f < 1.0:
                        self.X[s] = self.X[s] + f * step
                        moved = True
                        break
                self.X[s] = self.targets[self.stage[k]][s]
                self.stage[k] += 1
                moved = True
            if moved:
                self.term.set_bones(self.X)
        if moved:
            self.free_moves += 1
            self._delta()
        return moved

    def _distance(self, k: int, reach: float) -> float:
        """The exact closest distance between bone k and the flesh surface if below ``reach``,
        else inf (ipctk's collision set of that pair of surfaces with d̂ = reach)."""
        import ipctk
        if self._submeshes is None:
            n = self.term.n_flesh
            F = self.term.faces
            flesh_faces = F[np.all(F < n, axis=1)]
            self._submeshes = []
            for s in self.term.bone_slices:
                Fb = F[np.all((F >= s.start) & (F < s.stop), axis=1)] - s.start + n
                Fk = np.vstack([flesh_faces, Fb]).astype(np.int32)
                V = np.vstack([self.term.surface.rest, self.term.x_bones[s.start - n: s.stop - n]])
                cm = ipctk.CollisionMesh(V, ipctk.edges(Fk), Fk)
                cm.can_collide = ipctk.make_vertex_patches_filter(
                    (np.arange(len(V)) >= n).astype(np.int32))
                self._submeshes.append(cm)
        s = self.slices[k]
        V = np.vstack([self.term.surface.positions(self.term.problem.u_blocks), self.X[s]])
        C = ipctk.NormalCollisions()
        C.build(self._submeshes[k], V, reach)
        return float(np.sqrt(C.compute_minimum_distance(self._submeshes[k], V))) if len(C) else np.inf

    def begin_iteration(self, stepping: bool) -> None:
        """Whether this iteration's step carries the bones' ΔX (the CCD filter asks)."""
        self.stepping = bool(stepping) and not self.on_target()

    def add_lifting(self, b: np.ndarray) -> None:
        """b[flesh blocks] += H_fb ΔX (owned, unconstrained rows): the right-hand side −(R + H_fb ΔX)
        makes the flesh step the linear response to the bones' step."""
        self.term.add_rows(b, self.term.lifting(self.term.problem.u_blocks, self.dX))

    def energy_slope(self) -> float:
        """∂Π/∂X · ΔX at the current state: the work of moving the bones against the flesh
        (rank 0's value on every rank: it steers the merit's ρ)."""
        return self.term.surface.same_on_all_ranks(
            float(np.sum(self.term.bone_gradient(self.term.problem.u_blocks) * self.dX)))

    def distance2(self) -> float:
        """‖X − X*‖² over the bone vertices (the merit's penalty measure)."""
        return float(np.sum(self.dX * self.dX))

    def penalty_floor(self) -> float:
        """The least ρ of the merit: each bone vertex pulled to its target by PENALTY times a
        flesh node's stiffness (E·h̄; IPC pulls its scripted vertices with 1e6 × their mass), so
        the bones' progress outweighs the energy the flesh gains making way for them. Measured on
        scenes/squeeze_slab.toml: 53 Newton iterations over its 10 frames with it, 390 with
        PENALTY = 0 (ρ only as large as descent needs; tests/contact/test_family.py)."""
        return PENALTY * self.term.stiffness_scale

    def move(self, alpha: float) -> None:
        """Bones at X + α ΔX for a line-search trial."""
        self.term.set_bones(self.X + alpha * self.dX if alpha else self.X)

    def accept(self, alpha: float) -> bool:
        """The step of fraction α was taken. True when a bone landed exactly on a stage pose
        (then the energy differs from the trial's by round-off and the merit's target moved)."""
        self.iterations += 1
        self.fractions.append(alpha)
        landed = False
        for k in self._moving():
            s = self.slices[k]
            if alpha >= 1.0:
                self.X[s] = self.targets[self.stage[k]][s]
                self.stage[k] += 1
                landed = True
            else:
                self.X[s] = self.X[s] + alpha * self.dX[s]
        self._delta()
        self.term.set_bones(self.X)
        return landed

    def blocked(self) -> bool:
        """The flesh cannot make way: the last BLOCK_STEPS steps each took less than
        BLOCK_FRACTION of the bones' remaining way while the moving bones' closest approach to
        the flesh fell below BLOCK_GAP·d̂. Waiting longer only squeezes the gap towards 0, where
        CCD cannot resolve it (TightInclusion's tolerance) and takes minutes and gigabytes per
        call (measured: a box pushed into a clamped slab, gaps of 1e-8)."""
        recent = self.fractions[-BLOCK_STEPS:]
        if len(recent) < BLOCK_STEPS or max(recent) >= BLOCK_FRACTION:
            return False
        dhat = self.term.dhat
        return min(self._distance(k, dhat) for k in self._moving()) < BLOCK_GAP * dhat

    def after_iteration(self) -> bool:
        return self.term.after_iteration(self.term.problem.u_blocks)

    def set_pose(self, X: np.ndarray) -> None:
        """Bones at X between solves (a resumed run)."""
        self.X = np.array(X, float)
        self.X_start = self.X.copy()
        self.restore()

    def restore(self) -> None:
        """A failed solve: the bones back at their pose before it."""
        self.X = self.X_start.copy()
        self.targets = []
        self.stage = [0] * len(self.slices)
        self._delta()
        self.term.set_bones(self.X)

    def failure_report(self) -> tuple[str, dict]:
        """(message part, failure-record fields): the bone farthest from its pose at t, how far
        it got, and its closest approach to the flesh."""
        from fem_skin.contact.report import closest_approach
        final = self.final
        best = None
        for i, s in enumerate(self.slices):
            left = float(np.linalg.norm(self.X[s] - final[s], axis=1).max())
            way = float(np.linalg.norm(self.X_start[s] - final[s], axis=1).max())
            if best is None or left > best[1]:
                best = (i, left, way)
        i, left, way = best
        d, vertex = closest_approach(self.term, self.term.problem.u_blocks, i)
        name = self.names[i]
        done = 1.0 - left / way if way > 0 else 1.0
        text = (f"bone {name!r} cannot reach its pose at t = {self.t1:g}: it got {done:.1%} of the "
                f"way there from t = {self.t0:g} ({left:.3g} short) in {self.iterations} "
                f"iterations; its closest approach to the flesh is {d:.3g}"
                + (f" (flesh vertex {vertex})" if vertex is not None else "")
                + "; the flesh cannot make way for it (held on the far side?)")
        return text, {"bone": name, "t": self.t1, "bone_progress": done, "bone_short_by": left,
                      "closest_approach": d, "closest_vertex": vertex}
