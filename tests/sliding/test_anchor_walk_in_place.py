"""The skin's anchor walk in place (``fem_skin.sliding.anchors.follow`` through the walker of a
walk updater, ``fem_skin.trimesh.barycentric.AnchorWalker``) equals the plain updater call it
replaces, bit for bit, on a raccoon-class limb between two of its frames: the same faces,
barycentrics, stops, crossings, lengths and failed counts, for both walks; anchors whose drive is
(almost) purely normal are not walked; the visited-face marks kept between calls never leak into
the next call; the result is the same on one thread as on two; and a call allocates no new
result buffers.

The reference is the updater's own ``update`` on the concatenated moving anchors (the path every
other updater takes, and the one the skin took before), with the still test of
``anchors.moving`` written in numpy.
"""
import copy

import numba
import numpy as np
import pytest

from fem_skin.sliding import anchors as AN
from fem_skin.sliding.anchor_updates import UPDATERS
from fem_skin.trimesh.barycentric import NONFINITE, anchor_points
from fem_skin.trimesh.closest_point import ClosestPointIndex
from fem_skin.trimesh.geometry import unit_face_normals
from fem_skin.trimesh.topology import face_neighbors
from meshes.procedural import raccoon_limb

WALKS = ("raywalk", "transport")


@pytest.fixture(scope="module")
def limb():
    """Frames 0 and 1 of a fast raccoon limb (about 6k triangles: two parallel chunks of anchors),
    vertex and face-centroid anchors of frame 0, and skin points that slid by up to 3 mean edges."""
    s = raccoon_limb(n_triangles=6000, nframes=8, speed=4.0)
    F = np.ascontiguousarray(s.faces, np.int64)
    N, _ = face_neighbors(F)
    K0, K1 = s.frames[0], s.frames[2]
    h = float(s.info["mean_edge"])
    idx = ClosestPointIndex(K0, F)
    sets = []
    rng = np.random.default_rng(7)
    nrm = unit_face_normals(K1, F)
    for pts in (K0, K0[F].mean(1)):
        q = idx.query(pts)
        a = AN.Anchors(q.face.copy(), q.bary.copy(), q.face.copy(), np.ones(len(q.face), bool))
        p = anchor_points(K1, F, a.face, a.bary)
        n = nrm[a.face]
        slide = rng.normal(size=p.shape) * rng.uniform(0.0, 3.0 * h, (len(p), 1))
        slide -= np.einsum("ij,ij->i", slide, n)[:, None] * n
        x = p + slide + 0.05 * h * n
        # still anchors: a purely normal offset, and a tangential one just below the still bound
        x[::17] = p[::17] + 0.1 * h * n[::17]
        t = np.cross(n[5::23], [0.3, 0.4, 0.5])
        t /= np.linalg.norm(t, axis=1)[:, None]
        x[5::23] = p[5::23] + 0.5 * AN.STILL_DRIVE * h * t + 0.01 * h * n[5::23]
        x[11] = np.nan                        # a failed solve's point: NONFINITE, old anchor kept
        a.bary[13] = [np.inf, 0.0, 0.0]       # a non-finite anchor: kept, counted
        a.owned[::5] = False                  # failures are counted over owned anchors only
        sets.append((a, p, x, n))
    return K1, F, N, h, sets


def reference(method, K1, F, N, h, sets):
    """The updater's plain call on the moving anchors of all sets at once, as the skin made it."""
    upd = UPDATERS[method](F, N, int(F.max()) + 1, {})
    face = np.concatenate([a.face for a, *_ in sets])
    bary = np.concatenate([a.bary for a, *_ in sets])
    p = np.concatenate([s[1] for s in sets])
    x = np.concatenate([s[2] for s in sets])
    n = np.concatenate([s[3] for s in sets])
    d = x - p
    tang = d - np.einsum("ij,ij->i", d, n)[:, None] * n
    moves = ~(np.linalg.norm(tang, axis=1) <= AN.STILL_DRIVE * h)
    r = AN.scatter_result(upd.update(K1, face[moves], bary[moves], p[moves], x[moves]), moves, face, bary)
    out, start = [], 0
    for a, *_ in sets:
        sl = slice(start, start + len(a.face))
        start += len(a.face)
        ok = np.isfinite(r.bary[sl]).all(axis=1)
        f, b = a.face.copy(), a.bary.copy()
        f[ok], b[ok] = r.face[sl][ok], r.bary[sl][ok]
        out.append(dict(face=f, bary=b, stop=r.stop[sl], crossed=r.faces_crossed[sl], length=r.length[sl],
                        nan=int(np.count_nonzero(~ok & a.owned)), moves=moves[sl]))
    return out


def in_place(upd, K1, h, sets):
    anchors = [copy.deepcopy(a) for a, *_ in sets]
    res = AN.follow(upd, K1, anchors, [s[1] for s in sets], [s[2] for s in sets], [s[3] for s in sets], h)
    return [dict(face=a.face.copy(), bary=a.bary.copy(), stop=r.stop.copy(), crossed=r.faces_crossed.copy(),
                 length=r.length.copy(), nan=int(np.count_nonzero(~np.isfinite(a.bary).all(axis=1) & a.owned)))
            for a, r in zip(anchors, res)]


def assert_same(got, want):
    for g, w in zip(got, want):
        for k in ("face", "bary", "stop", "crossed", "length"):
            np.testing.assert_array_equal(g[k], w[k], err_msg=k)
        assert g["nan"] == w["nan"]


@pytest.mark.parametrize("method", WALKS)
def test_in_place_walk_equals_the_plain_updater_call_bit_for_bit(limb, method):
    K1, F, N, h, sets = limb
    want = reference(method, K1, F, N, h, sets)
    upd = UPDATERS[method](F, N, len(K1), {})
    got = in_place(upd, K1, h, sets)
    assert_same(got, want)
    # the case exercises what it claims: walks across faces, still anchors, a failed update
    assert sum(int(w["crossed"].sum()) for w in want) > 1000
    for g, (a, p, x, n) in zip(got, sets):
        still = ~reference(method, K1, F, N, h, [(a, p, x, n)])[0]["moves"]
        assert still.sum() >= len(a.face) // 17
        np.testing.assert_array_equal(g["bary"][still], a.bary[still])      # not even renormalised
        assert (g["stop"][still] == 0).all() and (g["length"][still] == 0).all()
        assert g["stop"][11] == NONFINITE and g["face"][11] == a.face[11]
        assert not np.isfinite(g["bary"][13]).all()
    assert [g["nan"] for g in got] == [int(sets[0][0].owned[13]), int(sets[1][0].owned[13])]


@pytest.mark.parametrize("method", WALKS)
def test_a_second_call_sees_none_of_the_first_calls_visited_faces(limb, method):
    """The walker keeps its face marks between calls (no clearing, no allocation): each call's tags
    must be new, or a walk would stop at a face it visited the call before (a false crease)."""
    K1, F, N, h, sets = limb
    upd = UPDATERS[method](F, N, len(K1), {})
    first = in_place(upd, K1, h, sets)
    second = in_place(upd, K1, h, sets)
    assert_same(second, first)
    assert_same(first, in_place(UPDATERS[method](F, N, len(K1), {}), K1, h, sets))


@pytest.mark.parametrize("method", WALKS)
def test_one_thread_walks_as_two(limb, method):
    K1, F, N, h, sets = limb
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba runs one thread here (NUMBA_NUM_THREADS=1)")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        two = in_place(UPDATERS[method](F, N, len(K1), {}), K1, h, sets)
        numba.set_num_threads(1)
        one = in_place(UPDATERS[method](F, N, len(K1), {}), K1, h, sets)
    finally:
        numba.set_num_threads(before)
    assert_same(one, two)


def test_a_call_writes_into_the_buffers_of_the_last():
    """No per-solve allocation of the walk's results: the second call's stop codes, crossings and
    lengths are the first call's arrays, one set per slot."""
    s = raccoon_limb(n_triangles=600, nframes=2)
    F = np.ascontiguousarray(s.faces, np.int64)
    N, _ = face_neighbors(F)
    upd = UPDATERS["raywalk"](F, N, len(s.frames[0]), {})
    X = s.frames[1]
    face = np.arange(len(F), dtype=np.int64)
    bary = np.full((len(F), 3), 1 / 3)
    p = anchor_points(X, F, face, bary)
    n = unit_face_normals(X, F)
    r1, _ = upd.walker.follow(X, face, bary, p, p + 0.01, n, 0.0, slot=0)
    r2, _ = upd.walker.follow(X, face, bary, p, p - 0.01, n, 0.0, slot=0)
    r3, _ = upd.walker.follow(X, face, bary, p, p + 0.01, n, 0.0, slot=1)
    for k in ("stop", "faces_crossed", "length"):
        assert getattr(r1, k) is getattr(r2, k)
        assert not np.shares_memory(getattr(r1, k), getattr(r3, k))
