"""The skin's per-frame metrics count each anchor and each solve once (FrameMetrics counted "nan"
twice per solve: it is both a count of its own and the name of the walk's NONFINITE stop)."""
import numpy as np
from scipy.sparse import csr_matrix

from fem_skin.sliding.anchor_updates import UpdateResult
from fem_skin.sliding.anchors import Anchors
from fem_skin.sliding.frame_metrics import (NONFINITE, SUMMED, WALK_STOPS, AnchorMetrics, FrameMetrics,
                                            SolveMetrics, Totals)
from fem_skin.trimesh import raywalk as rw

MAXIMA = {"max_hops": 0.0, "neg_min_phi": -1.0}


def _solve(**sums):
    return SolveMetrics(0.0, dict(MAXIMA), {"spring_energy": 0.0, "inverted": 0.0, "relaxed": 0.0, **sums})


def test_a_frame_sums_each_count_once_per_solve():
    counts = {"nan": 1, "reseated": 2, "excess_jumps": 3, "faces_crossed": 4, "crease_stops": 5,
              "boundary_stops": 6, "degenerate_stops": 7, "max_iters_stops": 8}
    assert set(counts) == set(SUMMED) and len(SUMMED) == len(set(SUMMED))
    m = FrameMetrics()
    for _ in range(3):
        m.add(_solve(**counts))
    assert {k: getattr(m, k) for k in counts} == {k: 3 * v for k, v in counts.items()}
    assert m.updates == 3


def test_an_anchor_that_failed_is_counted_once():
    """Anchor 0: its walk was refused a NaN drive (NONFINITE, kept in place); anchor 1: a NaN start
    (NONFINITE, and no place: NaN barycentrics); anchor 2: another updater's failure (NaN
    barycentrics, no walk stop); anchor 3 walked normally; anchor 4 failed but is another rank's."""
    assert WALK_STOPS[NONFINITE] == "nan" and rw.NONFINITE == NONFINITE
    K = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    adjacency = csr_matrix(np.array([[0, 1], [1, 0]]))
    metrics = AnchorMetrics(K, faces, adjacency, 0.5)
    n = 5
    bary = np.full((n, 3), 1 / 3)
    owned = np.array([True, True, True, True, False])
    anchors = Anchors(np.zeros(n, np.int64), bary.copy(), np.zeros(n, np.int64), owned)
    result_bary = bary.copy()
    result_bary[[1, 2, 4]] = np.nan
    stop = np.array([NONFINITE, NONFINITE, rw.INSIDE, rw.INSIDE, NONFINITE])
    points = np.tile([1 / 3, 1 / 3, 0.0], (n, 1))
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    for res, expected in ((UpdateResult(anchors.face.copy(), result_bary, stop, np.zeros(n, np.int64), np.zeros(n)), 3),
                          (UpdateResult(anchors.face.copy(), result_bary), 2)):   # a non-walk: anchors 1, 2
        tot = Totals()
        metrics.add(tot, K, anchors, anchors.copy(), res, points, points, normals, None)
        assert tot.sums["nan"] == expected
