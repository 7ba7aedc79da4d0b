"""Skin sliding through the full pipeline: projection springs + solve + anchor update.

Each test states the exact fact it checks: rigid motion gives zero drift, a flat surface makes the
anchor the skin point's foot exactly, the spring term's gradient and Hessian are the derivatives of
its energy, relaxation frees an inverted triangle, two ranks reproduce one.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from petsc4py import PETSc

from fem_skin import compat, raywalk
from fem_skin.scene import SceneError, load_scene
from fem_skin.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]

BASE = """
[[materials]]
model = "{model}"
youngs_modulus = {E}
poisson_ratio = 0.3
density = 1.0

[solver]
rtol = 1e-12
atol = 1e-11

[time]
mode = "{mode}"
frames = {frames}
substeps = {substeps}
dt = 0.04

[output]
xdmf = false
png_frames = []

[effects.elasticity]
"""


def scene(tmp_path, body: str, name="skin_test", model="snh", E=1e3, mode="static", frames=4,
          substeps=1, overrides=None):
    text = f'name = "{name}"\n' + textwrap.dedent(body) + BASE.format(
        model=model, E=E, mode=mode, frames=frames, substeps=substeps)
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return load_scene(p, overrides)


def rest_points(skin, faces, bary):
    return raywalk.anchor_points(skin.K0, skin.faces, faces, bary)


# -- no-slide drift oracle (reference §11) ---------------------------------------------------------

@pytest.mark.parametrize("method", ["raywalk", "projection"])
def test_skin_on_rigidly_moving_surface_keeps_anchors_fixed(tmp_path, method):
    """A skin at rest on a rigidly rotating + translating surface: every anchor stays at its rest
    location (vertex anchors in rest space, face anchors in barycentrics) to 1e-8, through springs,
    Newton and the anchor update, over frames that rotate the surface by 0.4 rad each."""
    sc = scene(tmp_path, """
        [mesh]
        generator = "rigid_sheet"
        params = { n = [6, 6], nframes = 6, angle_per_frame = 0.4, velocity = [0.3, 0.1, 0.2], axis = [0.3, 1.0, 0.2] }
        [effects.skin]
        anchor_update = "%s"
        normal_stiffness = 1e5
        tangent_stiffness = 10.0
        """ % method, frames=6)
    sim = Simulation(sc)
    skin = sim.ctx.skin
    v0 = rest_points(skin, skin.va.face, skin.va.bary)
    f_face0, f_bary0 = skin.fa.face.copy(), skin.fa.bary.copy()
    for frame in range(6):
        rec = sim.step(frame)
        assert rec["anchors"]["nan"] == 0
        drift_v = np.abs(rest_points(skin, skin.va.face, skin.va.bary) - v0).max() / skin.h
        assert drift_v < 1e-8, (frame, drift_v)
        assert np.array_equal(skin.fa.face, f_face0)
        assert np.abs(skin.fa.bary - f_bary0).max() < 1e-8
        # the skin itself is carried rigidly: it lies on its anchors
        x = skin.mesh.X + sim.problem.u_blocks
        p = raywalk.anchor_points(skin.Kt, skin.faces, skin.va.face, skin.va.bary)
        assert np.abs(x - p).max() < 1e-8 * skin.h
