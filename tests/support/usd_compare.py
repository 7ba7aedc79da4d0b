"""Two USD files compared prim by prim: the same prims, properties, time samples and metadata,
and numbers equal to ``rtol`` of their array's size (0: to the bit), naming where two differ."""
from __future__ import annotations

import numpy as np


def _close(a, b, rtol: float, where: str):
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            _close(a[k], b[k], rtol, f"{where}.{k}")
        return
    try:
        x, y = np.asarray(a, float), np.asarray(b, float)
    except (TypeError, ValueError):
        assert a == b, where
        return
    assert x.shape == y.shape, where
    scale = max(float(np.abs(y).max(initial=0.0)), 1.0)
    assert np.abs(x - y).max(initial=0.0) <= rtol * scale, where


def assert_same_stage(path_a, path_b, rtol: float = 1e-12) -> None:
    from pxr import Usd
    a, b = Usd.Stage.Open(str(path_a)), Usd.Stage.Open(str(path_b))
    _close(dict(a.GetRootLayer().customLayerData), dict(b.GetRootLayer().customLayerData), rtol,
           "customLayerData")
    for key in ("metersPerUnit", "upAxis", "timeCodesPerSecond", "startTimeCode", "endTimeCode"):
        assert a.GetMetadata(key) == b.GetMetadata(key), key
    prims_a = [p.GetPath() for p in a.Traverse()]
    assert prims_a == [p.GetPath() for p in b.Traverse()]
    for path in prims_a:
        pa, pb = a.GetPrimAtPath(path), b.GetPrimAtPath(path)
        assert pa.GetTypeName() == pb.GetTypeName(), path
        names = sorted(x.GetName() for x in pa.GetAttributes())
        assert names == sorted(x.GetName() for x in pb.GetAttributes()), path
        for n in names:
            xa, xb = pa.GetAttribute(n), pb.GetAttribute(n)
            times = xa.GetTimeSamples()
            assert times == xb.GetTimeSamples(), (path, n)
            for t in [Usd.TimeCode.Default(), *map(Usd.TimeCode, times)]:
                va, vb = xa.Get(t), xb.Get(t)
                assert (va is None) == (vb is None), (path, n, t)
                if va is not None:
                    _close(va, vb, rtol, f"{path}.{n} at {t}")
