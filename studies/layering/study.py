"""Layering study: bone → muscle → skin, one command (``fem-skin study layering``). Does a skin
run as its own simulation ride on the exported surface of a muscle pressed by bones, neither
sinking into it nor lifting off, while the muscle stays out of the bones?

1. ``scenes/bicep_bone.toml``: the bicep contracts on a humerus while the forearm flexes 90° at
   the elbow; IPC contact keeps every muscle vertex outside both bones. The muscle exports its
   boundary after every frame as numbered OBJ files (effect ``export_surface``): the kinematic
   frame sequence of the next layer.
2. A skin scene written next to the outputs reads that folder as its kinematic surface
   (``[effects.skin] surface = { folder = ... }``), takes frame 0 as its rest mesh, and slides
   over the contracting, bone-pressed belly with projection springs and ray-walk anchors.

Checked per frame, independently of either layer's own metrics: the deepest muscle vertex inside
a bone (generalised winding number against each posed bone, ``studies.common.penetration``, as in
the contact study), and the distance of every skin vertex to the muscle surface it rides on
(closest point on the exported triangles of that frame), in units of the surface's mean edge.
"Sliding" is the skin vertex's offset from the surface vertex it started on, along the surface.

Outputs: ``muscle/`` and ``skin/`` (each layer's XDMF, stats.json, PNG), ``layering.json`` (per
frame: Newton iterations of both layers, penetration, skin offset max/mean, sliding, the skin's
anchor health) and ``layering.png`` (the final skin on the bones, coloured by its offset from the
muscle surface). Contact runs on one rank, so both layers run on rank 0.

How to read ``layering.png``: the skin of the last frame on the bones (wheat), each face
coloured by its distance to the muscle surface in mean edges: the skin's rest mesh is the
surface's frame 0, so near 0 everywhere means it rides the surface; bright spots are where it
lifts off or sinks in.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from studies.common import SCENES, penetration, pyplot

MUSCLE = SCENES / "bicep_bone.toml"

SKIN_SCENE = """
name = "{name}_skin"
description = "Skin sliding on the exported boundary of the contracting muscle."
[mesh]
file = "flesh_surface/{name}_0000.obj"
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
    if comm.rank != 0:
        return None
    summary = layered(out_dir, MUSCLE)
    print(json.dumps({k: v for k, v in summary.items() if k != "frames"}, indent=1))
    return summary


def layered(out_dir, muscle_scene, overrides: dict | None = None, progress: bool = True) -> dict:
    """Run the muscle scene (with bones) and a skin on its exported surface into ``out_dir``;
    the per-frame checks and the summary (also written as layering.json)."""
    from fem_skin.trimesh.geometry import mean_edge_length
    from fem_skin.io.output import gather_input_order
    from fem_skin.run.scene import load_scene
    from fem_skin.run.simulation import Simulation

    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(muscle_scene, overrides)
    name = scene.name
    export = {"folder": str(out / "flesh_surface"), "format": "obj", "name": name}
    muscle = Simulation(load_scene(muscle_scene, _merge(overrides or {}, {"effects": {
        "export_surface": export}})), MPI.COMM_SELF)
    contact = muscle.effects["contact"]
    exporter = muscle.effects["export_surface"].exporter
    surfaces = [gather_input_order(muscle.mesh, muscle.mesh.X)[exporter.vertex_ids]]
    depth = []

    def after_muscle(res):
        if res.ok:
            x = muscle.mesh.X + muscle.problem.u_blocks
            depth.append(penetration(x, contact.bones, contact.t))
            surfaces.append(gather_input_order(muscle.mesh, x)[exporter.vertex_ids])

    muscle.run(out / "muscle", progress=progress, on_frame=after_muscle)
    skin_path = out / f"{name}_skin.toml"
    # Skin frame f reaches kinematic frame f; the export holds the rest frame + one per frame.
    skin_path.write_text(SKIN_SCENE.format(name=name, frames=len(surfaces)))
    skin = Simulation(load_scene(skin_path), MPI.COMM_SELF)
    faces = exporter.faces
    h = mean_edge_length(surfaces[0], faces)
    offsets = []

    def after_skin(res):
        if res.ok:
            x = gather_input_order(skin.mesh, skin.mesh.X + skin.problem.u_blocks)
            offsets.append(_offsets(x, surfaces[res.frame], faces, h))

    skin.run(out / "skin", progress=progress, on_frame=after_skin)
    frames = [{"frame": k, "muscle_newton": m["newton_iterations"],
               "muscle_min_distance": m["contact"]["min_distance"], "penetration": depth[k],
               "skin_newton": s["newton_iterations"], **offsets[k + 1],
               "skin_anchors": s.get("anchors", {})}
              for k, (m, s) in enumerate(zip(muscle.stats, skin.stats[1:]))]
    summary = {"muscle_frames": len(muscle.stats), "skin_frames": len(skin.stats),
               "edge": h, "max_penetration": max(depth, default=0.0),
               "max_offset_edges": max((f["offset_max_edges"] for f in frames), default=None),
               "max_sliding_edges": max((f["sliding_max_edges"] for f in frames), default=None),
               "frames": frames}
    (out / "layering.json").write_text(json.dumps(summary, indent=1, default=float))
    _render(out / "layering.png", x_skin=gather_input_order(skin.mesh, skin.mesh.X + skin.problem.u_blocks),
            faces=faces, surface=surfaces[-1], bones=[b.vertices(contact.t) for b in contact.bones],
            bone_faces=[b.faces for b in contact.bones], h=h)
    return summary


def _offsets(x_skin, surface, faces, h) -> dict:
    """Skin vertex distances to the muscle surface (max, mean), and how far each skin vertex has
    slid from the surface vertex it started on, in mean edge lengths."""
    from fem_skin.trimesh.closest_point import closest_point
    d = closest_point(surface, faces, x_skin).distance
    slide = np.linalg.norm(x_skin - surface, axis=1)
    return {"offset_max_edges": float(d.max() / h), "offset_mean_edges": float(d.mean() / h),
            "sliding_max_edges": float(slide.max() / h), "sliding_mean_edges": float(slide.mean() / h)}


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def _render(path, x_skin, faces, surface, bones, bone_faces, h):
    plt = pyplot()
    from fem_skin.trimesh.closest_point import closest_point
    d = closest_point(surface, faces, x_skin).distance / h
    fig = plt.figure(figsize=(10, 5))
    ax = fig.add_subplot(projection="3d")
    tri = ax.plot_trisurf(x_skin[:, 0], x_skin[:, 1], x_skin[:, 2], triangles=faces, linewidth=0.1,
                          cmap="viridis", alpha=0.9)
    tri.set_array(d[faces].mean(axis=1))
    for xb, fb in zip(bones, bone_faces):
        ax.plot_trisurf(xb[:, 0], xb[:, 1], xb[:, 2], triangles=fb, color="wheat", linewidth=0)
    fig.colorbar(tri, ax=ax, shrink=0.6, label="skin offset from the muscle surface [edges]")
    ax.set_title("skin on the contracted muscle (bones: wheat)")
    ax.view_init(10, -90)
    ax.set_box_aspect((1.6, 0.6, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
