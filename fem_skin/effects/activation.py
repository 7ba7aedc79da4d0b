"""``activation``: per-cell activation a ∈ [0, 1) shortens the rest state along the fiber,
W = J_a Ψ(F F_a⁻¹) with F_a of ``forms/activation.py`` (active strain, muscle-and-flesh.md §2.2).

The rest map goes to ``ctx.rest_maps``; elasticity (built later) composes it. Built after
retargeting, so it contracts along the retargeted fiber F_r d / |F_r d|.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from fem_skin.fem import compat
from fem_skin.muscle import fibers
from fem_skin.config import fields
from fem_skin.effects.base import Effect
from fem_skin.effects.elasticity import compose_rest_maps
from fem_skin.config.schema import SceneError, Table, choice, list_of, number, of_type, vector
from forms import activation as act


def _names(v):
    if isinstance(v, str):
        return [v]
    if isinstance(v, list) and v and all(isinstance(s, str) for s in v):
        return v
    raise ValueError(f"expected a group name or a list of names, got {v!r}")


def _pair(v):
    if not (isinstance(v, list) and len(v) == 2):
        raise ValueError(f"expected [t, value], got {v!r}")
    return [number()(v[0]), number()(v[1])]


def _sample(v):
    if not (isinstance(v, list) and len(v) == 6):
        raise ValueError(f"expected [x, y, z, dx, dy, dz], got {v!r}")
    return [number()(x) for x in v]


FIBERS = Table({"source": choice("laplace", "axis", "painted")},
               {"origin": _names, "insertion": _names, "axis": vector(3),
                "point_data": of_type(str), "cell_data": of_type(str), "samples": list_of(_sample),
                "smoothing": number(0, integer=True), "radius": number(0, lo_open=True)})


def check_fibers(f, where):
    src = f["source"]
    if src == "axis" and "axis" not in f:
        raise SceneError(f"{where}: fibers.source = 'axis' needs 'fibers.axis'")
    if src == "painted" and sum(k in f for k in ("point_data", "cell_data", "samples")) != 1:
        raise SceneError(f"{where}: painted fibers need exactly one of 'fibers.point_data', "
                         f"'fibers.cell_data' or 'fibers.samples'")
    if src == "axis" and np.linalg.norm(f["axis"]) == 0:
        raise SceneError(f"{where}: key 'fibers.axis' must be non-zero")
    if src == "painted" and "samples" in f:
        if not f["samples"]:
            raise SceneError(f"{where}.fibers.samples: an empty list paints no fiber (every fiber "
                             f"would default to one direction); give [x, y, z, dx, dy, dz] samples")
        for i, smp in enumerate(f["samples"]):
            if not np.linalg.norm(smp[3:]) > 0:
                raise SceneError(f"{where}.fibers.samples[{i}]: direction {smp[3:]} is zero "
                                 f"(a fiber sample needs a direction)")


def fibers_from_config(mesh, f: dict, where: str) -> np.ndarray:
    src = f["source"]
    try:
        if src == "laplace":
            return fibers.laplace_fibers(mesh, f.get("origin", ["origin"]),
                                         f.get("insertion", ["insertion"]), f.get("smoothing", 0))
        if src == "axis":
            return fibers.axis_fibers(mesh, f["axis"])
        samples = np.asarray(f.get("samples", np.zeros((0, 6))), float).reshape(-1, 6)
        return fibers.painted_fibers(mesh, samples[:, :3], samples[:, 3:], f.get("point_data"),
                                     f.get("smoothing", 0), f.get("radius"), f.get("cell_data"))
    except (KeyError, ValueError) as e:
        raise SceneError(f"{where}.fibers: {e.args[0]}") from None


def curve_value(curve, t: float) -> float:
    """Piecewise-linear a(t) through [[t, a], …], held constant outside its range."""
    ts, vs = zip(*curve)
    return float(np.interp(t, ts, vs))


def activation_pattern(mesh, cfg: dict, where: str) -> np.ndarray:
    """Spatial factor per local cell: region weights × sub-mesh selection (1 if neither given)."""
    pattern = np.ones(mesh.num_cells)
    if "regions" in cfg:
        pattern[:] = 0.0
        for name, v in cfg["regions"].items():
            if name not in mesh.names:
                raise SceneError(f"{where}.regions: the mesh has no region {name!r} "
                                 f"(regions: {sorted(mesh.names)})")
            pattern[mesh.cell_tags == mesh.names[name]] = v
    if "where" in cfg:
        centroids = mesh.X[mesh.cell_dofs].mean(axis=1)
        pattern *= np.clip(fields.on_every_rank(mesh.comm, fields.at_points, cfg["where"],
                                                where + ".where", centroids), 0.0, 1.0)
    if mesh.comm.allreduce(float(pattern.max(initial=0.0)), op=MPI.MAX) == 0:
        raise SceneError(f"{where}: the activation pattern selects no cells")
    return pattern


class Activation(Effect):
    """Handles: ``fiber`` (DG0 unit fiber), ``d_local`` (fibers per local cell, numpy),
    ``a`` (DG0 activation), ``rest_map`` (the UFL F_a), ``pattern`` (spatial factor per cell)."""
    NAME = "activation"
    SCHEMA = Table({"fibers": FIBERS},
                   {"level": number(0, 1, hi_open=True), "curve": list_of(_pair),
                    "regions": of_type(dict), "where": of_type(str),
                    "mode": choice(*act.MODES), "contraction_limit": number(0, 1, hi_open=True)})
    ORDER = 20

    @classmethod
    def check(cls, scene, cfg, file):
        where = f"{file}: effects.activation"
        check_fibers(cfg["fibers"], where)
        if ("level" in cfg) == ("curve" in cfg):
            raise SceneError(f"{where}: needs exactly one of 'level' (uniform) or 'curve' ([[t, a], …])")
        if "curve" in cfg and not cfg["curve"]:
            raise SceneError(f"{where}.curve: an empty curve gives no activation; give [[t, a], ...]")
        for t, a in cfg.get("curve", []):
            if not 0 <= a < 1:
                raise SceneError(f"{where}.curve: activation must lie in [0, 1), got {a}")
        if "curve" in cfg and any(b[0] <= a[0] for a, b in zip(cfg["curve"], cfg["curve"][1:])):
            raise SceneError(f"{where}.curve: times must increase")
        for name, v in cfg.get("regions", {}).items():
            try:
                number(0, 1)(v)
            except ValueError as e:
                raise SceneError(f"{where}.regions.{name}: {e}") from None
        if "where" in cfg:
            fields.check(cfg["where"], where + ".where", fields.OF_X)

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        where = f"{ctx.scene.path}: effects.activation"
        mesh = self.mesh = ctx.mesh
        self.d_local = fibers_from_config(mesh, cfg["fibers"], where)
        self.pattern = activation_pattern(mesh, cfg, where)
        self.fiber = fibers.fiber_function(mesh, self.d_local)
        self.a = fibers.cell_field(mesh, np.zeros(mesh.num_cells), "activation")
        self._cd = compat.cell_dofs(self.a.function_space)[:, 0]
        prior = compose_rest_maps(ctx.rest_maps)
        d = self.fiber if prior is None else act.push_forward_fiber(prior, self.fiber)
        s = act.fiber_stretch(self.a, cfg.get("contraction_limit", 0.0))
        self.rest_map = act.activation_rest_map(d, s, cfg.get("mode", "volume_preserving"))
        ctx.rest_maps.append(self.rest_map)
        self.before_solve(0.0)

    def amplitude(self, t: float) -> float:
        return curve_value(self.cfg["curve"], t) if "curve" in self.cfg else self.cfg["level"]

    def before_solve(self, t):
        a = self.amplitude(t) * self.pattern
        if a.max(initial=0.0) >= 1.0:
            raise SceneError(f"activation reached {a.max():.3f} at t = {t}: it must stay below 1")
        self.a.x.array[self._cd] = a
        self.a.x.scatter_forward()

    def output_fields(self):
        return [self.fiber, self.a]

    def checkpoint(self):
        return {"cell/a": self.a.x.array[self._cd].copy()}

    def restore(self, state):
        self.a.x.array[self._cd] = state["cell/a"]
        self.a.x.scatter_forward()

    def frame_stats(self):
        return {"activation_max": float(self.mesh.comm.allreduce(
            float(self.a.x.array.max(initial=0.0)), op=MPI.MAX))}


EFFECT = Activation
