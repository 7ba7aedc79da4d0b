"""Anchors and how they follow their skin points after a solve.

An anchor is a point of the kinematic surface stored as (face, barycentrics), so it rides with
the animation (skin-sliding reference §3). After each solve every anchor set of the skin (vertex
and face anchors) goes through one anchor-updater call (``fem_skin.sliding.anchor_updates``);
anchors whose skin point did not slide keep their place, and an update that failed keeps the old
anchor and is counted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem_skin.sliding.anchor_updates import AnchorUpdater, UpdateResult

# An anchor follows its skin point only when the point's tangential offset exceeds this (in h̄):
# far below any motion a frame resolves, far above the round-off of the solve (1e-13 |u|).
STILL_DRIVE = 1e-9


@dataclass
class Anchors:
    """(kinematic face, barycentrics) per anchor, with the face at rest for segment checks."""
    face: np.ndarray
    bary: np.ndarray
    rest_face: np.ndarray
    owned: np.ndarray

    def copy(self):
        return Anchors(self.face.copy(), self.bary.copy(), self.rest_face, self.owned)


def follow(updater: AnchorUpdater, X: np.ndarray, anchors, points, targets, normals,
           h: float) -> list[UpdateResult]:
    """Every anchor set of ``anchors`` (each with its anchor ``points`` and ``normals`` on the
    surface positions X and its skin points ``targets``) in one updater call, in place. Anchors
    whose update failed (non-finite barycentrics) keep their old place. Anchors whose skin point
    did not move along the surface (tangential drive at most STILL_DRIVE h: round-off, not
    motion) keep their place and are not passed to the updater (``moving``). Returns per set
    its part of the result (non-finite barycentrics where the update failed).

    A walk (an updater with a ``walker``) does all of it in one parallel pass per set, in place,
    into buffers it keeps (``walk_in_place``): the same anchors as the updater call below."""
    if getattr(updater, "walker", None) is not None:
        return [walk_in_place(updater.walker, X, a, p, t, n, STILL_DRIVE * h, slot)
                for slot, (a, p, t, n) in enumerate(zip(anchors, points, targets, normals))]
    sizes = [len(a.face) for a in anchors]
    face = np.concatenate([a.face for a in anchors])
    bary = np.concatenate([a.bary for a in anchors])
    points, targets = np.concatenate(points), np.concatenate(targets)
    moves = moving(targets - points, np.concatenate(normals), h)
    if moves.all():                      # the usual case: no masked copies
        r = updater.update(X, face, bary, points, targets)
    else:
        r = scatter_result(updater.update(X, face[moves], bary[moves], points[moves],
                                          targets[moves]), moves, face, bary)
    out, start = [], 0
    for a, n in zip(anchors, sizes):
        sl = slice(start, start + n)
        start += n
        part = type(r)(*(None if v is None else v[sl] for v in
                         (r.face, r.bary, r.stop, r.faces_crossed, r.length)))
        ok = np.isfinite(part.bary).all(axis=1)
        if ok.all():                     # the usual case: plain copies, no masked scatter
            a.face[:], a.bary[:] = part.face, part.bary
        else:
            a.face[ok], a.bary[ok] = part.face[ok], part.bary[ok]
        out.append(part)
    return out


def walk_in_place(walker, X, a: Anchors, points, targets, normals, still: float,
                  slot: int) -> UpdateResult:
    """``follow`` of one anchor set by a walk, in place: its result. The
    drive, the still test, the walk and the write-back of the anchors whose walk ended finite are
    one pass of ``walker``; the result's arrays are the walker's buffers of ``slot`` (the set's
    place in ``follow``), valid until its next call for that slot."""
    if not (a.face.dtype == np.int64 and a.face.flags.c_contiguous):
        a.face = np.ascontiguousarray(a.face, np.int64)
    if not (a.bary.dtype == np.float64 and a.bary.flags.c_contiguous):
        a.bary = np.ascontiguousarray(a.bary, np.float64)
    r, _ = walker.follow(X, a.face, a.bary, points, targets, normals, still, slot)
    # The barycentrics are the anchors themselves: a walk fails only on a non-finite start (a walk
    # from finite inputs stops DEGENERATE before it could end non-finite), whose anchor keeps its
    # non-finite place and has stop NONFINITE, so the metrics see the failure without ``failed``.
    return UpdateResult(r.face, r.bary, r.stop, r.faces_crossed, r.length)


def moving(drive: np.ndarray, normal: np.ndarray, h: float) -> np.ndarray:
    """Anchors whose drive has a tangential part above STILL_DRIVE h (NaN drives included:
    the updater reports them). Why: a skin point held on a static surface has a purely
    normal offset, whose tangential part is round-off; a vertex anchor handed such a drive
    picks the incident face its noise points into, and the noise differs with the partition
    (parallel sums), so the faces, their normals and the next solve would too."""
    tangential = drive - np.einsum("ij,ij->i", drive, normal)[:, None] * normal
    return ~(np.linalg.norm(tangential, axis=1) <= STILL_DRIVE * h)


def scatter_result(r: UpdateResult, moved: np.ndarray, face: np.ndarray, bary: np.ndarray) -> UpdateResult:
    """The UpdateResult of all anchors from the result of the moving ones: the others keep their
    (face, bary) and count as walks that stopped inside at once (stop 0, no faces, no length)."""
    def full(v, rest):
        if v is None:
            return None
        a = np.empty((len(moved),) + v.shape[1:], v.dtype)
        a[moved], a[~moved] = v, rest
        return a
    return type(r)(full(r.face, face[~moved]), full(r.bary, bary[~moved]), full(r.stop, 0),
                   full(r.faces_crossed, 0), full(r.length, 0.0))
