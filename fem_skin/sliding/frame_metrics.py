"""The skin's metrics per frame: what one solve measures on each rank, reduced over the ranks, and
folded into the frame's record (``FrameMetrics``, reported by the ``skin`` effect in stats.json).

Each solve's parts are gathered by name in ``Totals`` (maxima and sums), so that all ranks
reduce them in two collectives instead of one per metric. The measures themselves are
``metrics`` (jumps, hops, segments) and the skin's own (spring energy, offsets, phi).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from scipy.sparse import csr_matrix

from fem_skin.sliding import metric_kernels as MK
from fem_skin.sliding import metrics as M
from fem_skin.sliding.anchor_updates import UpdateResult
from fem_skin.sliding.anchors import Anchors

# Hop counts (dual-graph BFS) are computed for this many of the largest jumps per update.
HOP_SAMPLES = 8
# Stop codes of walks, reported per frame (fem_skin.trimesh.raywalk; NONFINITE drives count as nan).
WALK_STOPS = {2: "crease_stops", 1: "boundary_stops", 3: "degenerate_stops", 4: "max_iters_stops", 5: "nan"}
NONFINITE = next(code for code, name in WALK_STOPS.items() if name == "nan")
# The counts a frame sums over its solves, each name once ("nan" is also a walk stop's name: it was
# summed twice per solve).
SUMMED = tuple(dict.fromkeys(("reseated", "excess_jumps", "faces_crossed", "nan", *WALK_STOPS.values())))


@dataclass
class FrameMetrics:
    anchor_update: float = 0.0
    max_jump: float = 0.0          # walk length (walks) or rest-surface distance (others), in h̄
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
    spring_energy: float = 0.0
    max_normal_offset: float = 0.0
    min_phi: float = 1.0
    inverted: int = 0
    relaxed: int = 0
    updates: int = 0

    def add(self, s: "SolveMetrics") -> None:
        """One more solve of this frame: maxima and counts accumulate, the spring energy is the
        last solve's."""
        mx, sm = s.maxima, s.sums
        self.anchor_update += s.anchor_update
        for k in ("max_jump", "max_jump_rest", "max_jump_3d", "max_drive", "max_drive_rest",
                  "faces_crossed_max", "max_normal_offset"):
            if k in mx:
                setattr(self, k, max(getattr(self, k), mx[k]))
        self.max_hops = max(self.max_hops, int(mx["max_hops"]))
        for k in SUMMED:
            if k in sm:
                setattr(self, k, getattr(self, k) + int(sm[k]))
        self.spring_energy = sm["spring_energy"]
        self.min_phi = min(self.min_phi, -mx["neg_min_phi"])
        self.inverted = max(self.inverted, int(sm["inverted"]))
        self.relaxed = max(self.relaxed, int(sm["relaxed"]))
        self.updates += 1


@dataclass
class SolveMetrics:
    """One solve's metrics, the same on every rank."""
    anchor_update: float           # seconds of this rank's anchor update (walks, re-seating, names)
    maxima: dict[str, float]
    sums: dict[str, float]


class Totals:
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


class AnchorMetrics:
    """What one anchor update did to one anchor set (vertex or face anchors), as parts of a
    solve's Totals: jumps (walk length, rest surface, 3D), drives, excess jumps, re-seated
    anchors, faces crossed, walk stops, failed updates and hops, over the owned anchors."""

    def __init__(self, K0: np.ndarray, faces: np.ndarray, adjacency: csr_matrix, h: float):
        self.K0 = np.ascontiguousarray(K0, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.adjacency, self.h = adjacency, h

    def add(self, tot: Totals, Kt: np.ndarray, old: Anchors, new: Anchors, res: UpdateResult,
            x: np.ndarray, p: np.ndarray, n: np.ndarray, reseated) -> None:
        """``old`` → ``new`` anchors of skin points x, whose anchor points and normals p, n on
        the kinematic positions Kt the solve used (``res``: the update's result, non-finite
        barycentrics where it failed); ``reseated``: indices of re-seated anchors (None without
        relaxation)."""
        h, own = self.h, new.owned
        rest, d3, drive, drive_rest = (np.empty(len(own)) for _ in range(4))
        MK.anchor_jumps(self.K0, np.ascontiguousarray(Kt, np.float64), self.faces,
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
        failed = ~np.isfinite(res.bary).all(axis=1)          # an update that gave no place
        if res.stop is not None:
            stop = res.stop[own]
            for code, name in WALK_STOPS.items():
                if code != NONFINITE:
                    tot.add(name, np.count_nonzero(stop == code))
            failed |= res.stop == NONFINITE                    # a walk refused a non-finite input
        tot.add("nan", np.count_nonzero(failed[own]))          # each anchor once
        tot.max("max_hops", M.max_hops(self.adjacency, old.face[own], new.face[own], rest[own], HOP_SAMPLES))
