"""``fem-skin study contact``: scenes/bicep_bone.toml with contact off and on. Does the IPC
barrier keep the contracting muscle out of the bones, and what does it cost per frame?

Off, the muscle is free to sink into the bones: the penetration depth is the largest distance
from a muscle vertex inside a bone (winding number > ½) to that bone's surface. On, the IPC
barrier keeps a gap: its minimum distance, checked independently by the same winding-number
test (penetration must be 0). Per frame: both, frame time and Newton iterations. Writes
contact.csv, contact.json, contact.png (curves) and contact_render.png (final frames side by side).
Contact runs on one rank, so both cases are solved on rank 0.

How to read ``contact.png``: left, per frame, the penetration depth with contact off against
the minimum distance with it on (on must stay above 0); middle, the frame time; right, the Newton
iterations, off and on. ``contact_render.png``: the last frame of both runs, muscle red, bones
wheat.
"""
from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from studies.common import SCENES, penetration, pyplot

SCENE = SCENES / "bicep_bone.toml"


def run_case(scene, contact: bool, bones):
    from fem_skin.run.simulation import Simulation
    raw = dict(scene.raw)
    raw["effects"] = {k: v for k, v in scene.effects.items() if contact or k != "contact"}
    sim = Simulation(dataclasses.replace(scene, raw=raw), comm=MPI.COMM_SELF)
    rows, failure = [], None
    for res in sim.frames():
        if not res.ok:
            failure = res.failure["message"]
            break
        t = float(sim.ctx.time.value)
        x = sim.mesh.X + sim.problem.u_blocks
        rec = res.record
        c = rec.get("contact", {})
        rows.append({"frame": res.frame, "contact": contact, "penetration": penetration(x, bones, t),
                     "min_distance": c.get("min_distance"), "active_pairs": c.get("active_pairs"),
                     "contact_time_share": c.get("time_share"), "frame_s": rec["time"]["total"],
                     "newton_iterations": rec["newton_iterations"]})
    x = sim.mesh.X + sim.problem.u_blocks
    return rows, failure, x, sim


def run(out_dir, comm=MPI.COMM_WORLD):
    out = Path(out_dir)
    if comm.rank != 0:
        return
    out.mkdir(parents=True, exist_ok=True)
    from fem_skin.contact.bones import bone_from_config
    from fem_skin.run.scene import load_scene
    scene = load_scene(SCENE)
    bones = [bone_from_config(b, f"{SCENE}: effects.contact.bones[{i}]", scene)
             for i, b in enumerate(scene.effects["contact"]["bones"])]
    cases = {}
    for on in (False, True):
        rows, failure, x, sim = run_case(scene, on, bones)
        cases["on" if on else "off"] = {"rows": rows, "failure": failure, "x": x, "sim": sim}
    rows = cases["off"]["rows"] + cases["on"]["rows"]
    with open(out / "contact.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = {k: {"frames": len(v["rows"]), "failure": v["failure"],
                   "max_penetration": max((r["penetration"] for r in v["rows"]), default=None),
                   "min_distance": min((r["min_distance"] for r in v["rows"] if r["min_distance"]),
                                       default=None),
                   "mean_frame_s": float(np.mean([r["frame_s"] for r in v["rows"]])) if v["rows"] else None,
                   "newton_iterations": sum(r["newton_iterations"] for r in v["rows"])}
               for k, v in cases.items()}
    (out / "contact.json").write_text(json.dumps(summary, indent=2))
    _plot(out / "contact.png", cases)
    _render(out / "contact_render.png", cases, bones)
    print(json.dumps(summary, indent=2))


def _plot(path, cases):
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    off, on = cases["off"]["rows"], cases["on"]["rows"]
    ax[0].plot([r["frame"] for r in off], [r["penetration"] for r in off], "o-", label="off: penetration depth")
    ax[0].plot([r["frame"] for r in on], [r["min_distance"] or 0.0 for r in on], "s-", label="on: min distance")
    ax[0].set_xlabel("frame"); ax[0].set_ylabel("length"); ax[0].legend()
    for k, rows in (("off", off), ("on", on)):
        ax[1].plot([r["frame"] for r in rows], [r["frame_s"] for r in rows], "o-", label=k)
        ax[2].plot([r["frame"] for r in rows], [r["newton_iterations"] for r in rows], "o-", label=k)
    ax[1].set_xlabel("frame"); ax[1].set_ylabel("frame time [s]"); ax[1].legend()
    ax[2].set_xlabel("frame"); ax[2].set_ylabel("Newton iterations"); ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _render(path, cases, bones):
    plt = pyplot()
    from fem_skin.trimesh.topology import boundary_triangles
    fig = plt.figure(figsize=(12, 5))
    for i, key in enumerate(("off", "on")):
        case = cases[key]
        sim = case["sim"]
        t = float(sim.ctx.time.value)
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        tris = boundary_triangles(sim.mesh.data.cells)
        from fem_skin.io.output import gather_input_order
        pts = gather_input_order(sim.mesh, case["x"])
        ax.plot_trisurf(pts[:, 0], pts[:, 1], pts[:, 2], triangles=tris, color="indianred", alpha=0.8,
                        linewidth=0.1)
        for b in bones:
            xb = b.vertices(t)
            ax.plot_trisurf(xb[:, 0], xb[:, 1], xb[:, 2], triangles=b.faces, color="wheat", alpha=0.9,
                            linewidth=0)
        ax.set_title(f"contact {key}: frame {len(case['rows']) - 1}")
        ax.view_init(10, -90)
        ax.set_box_aspect((1.6, 0.6, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
