"""A USD file as the readers see it: opened with its composition checked, its units and time codes,
a prim of an expected type, the points of a prim at a time code in world space and in metres.

Units. Scene lengths are metres (gravity 9.81, moduli per square metre); a stage's points are in
its ``metersPerUnit`` (USD's fallback when it is not authored is 0.01, centimetres, and a warning
says so), so points are multiplied by it on reading and divided by it on export. Time: the stage's
``timeCodesPerSecond`` is recorded and a dynamic scene driven by the stage must step at it.
"""
from __future__ import annotations

import contextlib
import logging
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom

log = logging.getLogger(__name__)
# How many prims of the wanted type an error lists, at most.
LIST_PRIMS = 8


class UsdInputError(ValueError):
    """A USD file that cannot be used; the message names the file, the prim and the time code."""


@dataclass
class StageInfo:
    """What a run records of its input stage (stats.json ``build.usd_input``)."""
    file: str
    prim: str
    meters_per_unit: float
    meters_per_unit_authored: bool
    time_codes_per_second: float
    up_axis: str
    first_time_code: float          # the time code of simulation frame 0
    time_codes: list | None = None  # [first, last] of an animated surface
    rest: object = None             # the rest pose: a time code, a primvar name, or None

    def record(self) -> dict:
        return asdict(self)


def open_stage(path) -> Usd.Stage:
    """The stage of ``path``, refusing a file USD cannot read and a stage with composition errors
    (a missing sublayer, reference or payload): what it names would silently be absent."""
    path = Path(path)
    if not path.is_file():
        raise UsdInputError(f"{path}: no such USD file")
    try:
        with _quiet_stderr():
            stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as e:
        raise UsdInputError(f"{path}: not a USD file USD can read ({_first_line(e)})") from None
    if stage is None:
        raise UsdInputError(f"{path}: not a USD file USD can read")
    errors = stage.GetCompositionErrors()
    if errors:
        raise UsdInputError(f"{path}: composition error: {str(errors[0]).strip()}"
                            + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""))
    return stage


@contextlib.contextmanager
def _quiet_stderr():
    """USD prints its warnings (a missing sublayer …) straight to file descriptor 2; the errors
    are reported here as one line instead, so they are held back while a file opens."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _first_line(e: Exception) -> str:
    lines = [s.strip() for s in str(e).splitlines() if s.strip()]
    # Tf's messages read "Error in 'func' at line N in file F : 'what'": keep what.
    text = next((s for s in lines if ":" in s), lines[0] if lines else type(e).__name__)
    return text.rsplit(" : ", 1)[-1].strip("'")


def stage_info(stage: Usd.Stage, file, prim: str, first_time_code: float) -> StageInfo:
    authored = UsdGeom.StageHasAuthoredMetersPerUnit(stage)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not authored:
        log.warning("%s: metersPerUnit is not authored; USD's fallback %g (centimetres) is used",
                    file, mpu)
    if not (np.isfinite(mpu) and mpu > 0):
        raise UsdInputError(f"{file}: metersPerUnit = {mpu!r} (must be a positive number)")
    tcps = float(stage.GetTimeCodesPerSecond())
    if not (np.isfinite(tcps) and tcps > 0):
        raise UsdInputError(f"{file}: timeCodesPerSecond = {tcps!r} (must be a positive number)")
    return StageInfo(str(Path(file).resolve()), prim, mpu, bool(authored), tcps,
                     str(UsdGeom.GetStageUpAxis(stage)), float(first_time_code))


def typed_prim(stage: Usd.Stage, file, path: str, types: dict) -> tuple[Usd.Prim, str]:
    """(prim at ``path``, the name of its type) where the prim is one of ``types`` (name →
    schema class); errors list the prims of those types in the file."""
    if not (isinstance(path, str) and Sdf.Path.IsValidPathString(path)
            and Sdf.Path(path).IsAbsolutePath() and Sdf.Path(path).IsPrimPath()):
        raise UsdInputError(f"{file}: prim {path!r} is not an absolute prim path such as "
                            f"'/Character/body'")
    prim = stage.GetPrimAtPath(path)
    wanted = " or ".join(types)
    if not prim.IsValid():
        raise UsdInputError(f"{file}: no prim <{path}> ({_listing(stage, types)})")
    for name, schema in types.items():
        if prim.IsA(schema):
            return prim, name
    kind = prim.GetTypeName() or "typeless prim"
    raise UsdInputError(f"{file}: prim <{path}> is a {kind}, not a {wanted} ({_listing(stage, types)})")


def _listing(stage, types) -> str:
    found = [str(p.GetPath()) for p in stage.Traverse() if any(p.IsA(s) for s in types.values())]
    if not found:
        return f"the file has no {' or '.join(types)} prim"
    more = f", … {len(found) - LIST_PRIMS} more" if len(found) > LIST_PRIMS else ""
    return f"{' or '.join(types)} prims in the file: " + ", ".join(found[:LIST_PRIMS]) + more


def time_samples(attr) -> list[float]:
    return [float(t) for t in attr.GetTimeSamples()]


def constant_arrays(attrs, codes, path, prim_path) -> tuple[np.ndarray, ...]:
    """The values of topology attributes (faceVertexIndices, tetVertexIndices …) as int64 arrays,
    the same at every time code of ``codes`` and at every time sample of any of them: a topology
    that changes over time is refused, naming the attribute and the time code."""
    times = sorted(set(codes) | {t for a in attrs for t in time_samples(a)})
    ref, ref_t = None, None
    for t in times:
        vals = tuple(np.asarray(a.Get(Usd.TimeCode(t)) or [], np.int64) for a in attrs)
        if ref is None:
            ref, ref_t = vals, t
            continue
        for a, v, r in zip(attrs, vals, ref):
            if v.shape != r.shape or not np.array_equal(v, r):
                raise UsdInputError(f"{label(path, prim_path, t)}: topology change: {a.GetName()} "
                                    f"differ from time code {ref_t:g}")
    if ref is None:
        ref = tuple(np.asarray(a.Get(Usd.TimeCode.Default()) or [], np.int64) for a in attrs)
    return ref


def to_world(prim, points: np.ndarray, time, meters_per_unit: float) -> np.ndarray:
    """Points of ``prim`` (its local space, stage units) in world space and metres at ``time``:
    the prim's local-to-world transform (its own ops and every ancestor's), then
    ``metersPerUnit``. Identity transforms and a unit scale leave the values untouched."""
    M = np.array(UsdGeom.Imageable(prim).ComputeLocalToWorldTransform(time), np.float64)
    p = np.asarray(points, np.float64)
    if not np.array_equal(M, np.eye(4)):
        p = p @ M[:3, :3] + M[3, :3]          # USD transforms row vectors: p' = p M
    return p * meters_per_unit if meters_per_unit != 1.0 else p


def label(file, prim: str, time=None) -> str:
    """'file:</prim>' or 'file:</prim> at time code T' for messages."""
    where = f"{file}:<{prim}>"
    return where if time is None else f"{where} at time code {code_text(time)}"


def code_text(t) -> str:
    if isinstance(t, Usd.TimeCode):
        return "default" if t.IsDefault() else f"{t.GetValue():g}"
    return f"{float(t):g}"
