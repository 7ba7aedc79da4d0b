"""Layering study: can a skin slide on the boundary of a muscle simulation (muscle → flesh → skin)?

Two layers, each a plain scene, one command:

1. ``scenes/bicep.toml`` contracts the bicep (activation ramped to a = 0.4, origin attached) and
   exports its boundary surface after every frame as numbered OBJ files (effect
   ``export_surface``) — the kinematic frame sequence of the next layer.
2. A skin scene written next to the outputs reads that folder as its kinematic surface
   (``[effects.skin] surface = { folder = ... }``), takes frame 0 as its rest mesh, and slides
   over the contracting belly with projection springs and ray-walk anchors.

How to read the outputs: ``layering.json`` holds per-frame Newton iterations of both layers and
the skin's anchor health (max anchor jump in edge lengths, NaN count, crease/boundary stops);
``skin_final.png`` renders the skin on the contracted muscle, coloured by its normal offset from
the surface (it should be a tiny fraction of an edge length everywhere).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

SCENES = Path(__file__).resolve().parent.parent / "scenes"

SKIN_SCENE = """
name = "bicep_skin"
description = "Skin sliding on the exported boundary of the contracting bicep."
[mesh]
file = "flesh_surface/bicep_0000.obj"
[[materials]]
model = "snh"
youngs_modulus = 50.0
poisson_ratio = 0.3
density = 1.0
[solver]
linear_solver = "mumps"
[time]
mode = "dynamic"
frames = {frames}
dt = 0.04166666666666666
[effects.elasticity]
[effects.inertia]
[effects.skin]
surface = {{ folder = "flesh_surface" }}
anchor_update = "raywalk"
normal_stiffness = 1.0e6
tangent_stiffness = 10.0
[output]
png_frames = [-1]
"""


def run(out_dir, comm: MPI.Comm = MPI.COMM_WORLD):
    from fem_skin.scene import load_scene
    from fem_skin.simulation import Simulation

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    muscle = Simulation(load_scene(SCENES / "bicep.toml", {
        "effects": {"export_surface": {"folder": str((out / "flesh_surface").resolve()),
                                       "format": "obj", "name": "bicep"}}}), comm)
    muscle.run(out / "muscle", progress=comm.rank == 0)
    frames = muscle.scene.time["frames"]
    scene_path = out / "bicep_skin.toml"
    if comm.rank == 0:
        # Skin frame f reaches kinematic frame f; the export holds the rest frame + one per frame.
        scene_path.write_text(SKIN_SCENE.format(frames=frames + 1))
    comm.barrier()
    skin = Simulation(load_scene(scene_path), comm)
    skin.run(out / "skin", progress=comm.rank == 0)
    if comm.rank == 0:
        summary = {"muscle_newton": [f["newton_iterations"] for f in muscle.stats],
                   "skin_newton": [f["newton_iterations"] for f in skin.stats],
                   "skin_anchors": [f.get("anchors", {}) for f in skin.stats],
                   "skin": [f.get("skin", {}) for f in skin.stats]}
        (out / "layering.json").write_text(json.dumps(summary, indent=1, default=float))
        print(f"wrote {out}/muscle, {out}/skin and {out / 'layering.json'}")
    return skin.stats
