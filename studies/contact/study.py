"""``fem-skin study contact``: scenes/bicep_bone.toml with contact off and on. Does the IPC
barrier keep the contracting muscle out of the bones, and what does it cost per frame?

Off, the muscle is free to sink into the bones: the penetration depth is the largest distance
from a muscle vertex inside a bone (winding number > ½) to that bone's surface. On, the IPC
barrier keeps a gap: its minimum distance, checked independently by the same winding-number
test (penetration must be 0). Per frame: both, frame time and Newton iterations. Writes
contact.csv, contact.json, contact.png (curves) and contact_render.png (final frames side by side).
``--full`` adds the family of hard cases (FAMILY: time.frames 1-30, five gmsh sizes h, E × 1000 and
/ 1000, dynamic, two bones squeezing a slab) as contact_family.csv: frames done, iterations per frame, s per frame, CCD share,
min gap, penetration, inverted tets, intersecting pairs, failure. A failed case makes the study
exit non-zero once every row is written. Contact runs on one rank, so the cases are solved on
rank 0.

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
                     "contact_time_share": c.get("time_share"), "ccd_share": c.get("ccd_share"),
                     "inverted_tets": c.get("inverted_tets"),
                     "intersecting_pairs": c.get("intersecting_pairs"),
                     "frame_s": rec["time"]["total"], "newton_iterations": rec["newton_iterations"]})
    x = sim.mesh.X + sim.problem.u_blocks
    return rows, failure, x, sim


# ``--full``: the hard cases of issue 19 as a family, each a variant of the scene by overrides
# (or, as "squeeze", another scene: two box bones squeezing a slab to 30 % of its thickness).
SQUEEZE = SCENES / "squeeze_slab.toml"
FAMILY = {
    **{f"frames={n}": {"time": {"frames": n}} for n in (1, 2, 3, 6, 10, 30)},
    # h is the belly's element size (the tendons are meshed at ≤ 0.75 × their radius = 0.03)
    **{f"h={h}": {"mesh": {"params": {"h": h}}} for h in (0.04, 0.045, 0.05, 0.055, 0.06)},
    # E scaled in the materials only: the insertion's constraint (stiffness 1e6) is then 1e5 ×
    # the belly's E at E/1000, a rigid drive; "E/1000 all" scales it too (the scene is then the
    # shipped one in other units: no gravity or inertia, so the same solve to round-off)
    "E*1000": "E*1000", "E/1000": "E/1000", "E/1000 all": "E/1000 all",
    "dynamic": {"time": {"mode": "dynamic", "dt": 1.0 / 6.0}, "effects": {"inertia": {}}},
    "squeeze": SQUEEZE,
}


def case_scene(overrides):
    """The scene of one FAMILY entry: bicep_bone with the entry's overrides, every material's E
    scaled ("E*1000", "E/1000"), or another scene file."""
    from fem_skin.run.scene import load_scene
    if isinstance(overrides, Path):
        return load_scene(overrides)
    if isinstance(overrides, str):                  # every material's E scaled
        raw = load_scene(SCENE).raw
        f = 1000.0 if overrides.startswith("E*1000") else 1e-3
        scaled = {f"materials[{i}]": {"youngs_modulus": m["youngs_modulus"] * f}
                  for i, m in enumerate(raw["materials"])}
        if overrides.endswith(" all"):              # and every constraint's stiffness
            scaled["effects"] = {f"constraints[{i}]": {"stiffness": c["stiffness"] * f}
                                 for i, c in enumerate(raw["effects"]["constraints"])}
        overrides = scaled
    return load_scene(SCENE, overrides)


def scene_bones(scene):
    """The posable bones of a scene's contact effect (the penetration check's own copies)."""
    from fem_skin.contact.bones import bone_from_config
    return [bone_from_config(b, f"{scene.path}: effects.contact.bones[{i}]", scene)
            for i, b in enumerate(scene.effects["contact"]["bones"])]


def _family_row(name, rows, failure, frames):
    its = [r["newton_iterations"] for r in rows]
    return {"case": name, "frames": f"{len(rows)}/{frames}",
            "iterations": " ".join(map(str, its)), "s_per_frame":
                float(np.mean([r["frame_s"] for r in rows])) if rows else None,
            "ccd_share_max": max((r["ccd_share"] or 0.0 for r in rows), default=None),
            "min_gap": min((r["min_distance"] for r in rows if r["min_distance"] is not None),
                           default=None),
            "penetration_max": max((r["penetration"] for r in rows), default=None),
            "inverted_tets_max": max((r["inverted_tets"] or 0 for r in rows), default=None),
            "intersecting_pairs_max": max((r["intersecting_pairs"] or 0 for r in rows), default=None),
            "failure": failure}


def run(out_dir, comm=MPI.COMM_WORLD, full: bool = False):
    """Off and on (and, ``full``, the family in FAMILY), every case's rows written whatever the
    others do; a case that fails makes the study fail (SolverError: ``fem-skin study`` exits 2)
    after its outputs are written."""
    from fem_skin.solver.options import SolverError
    out = Path(out_dir)
    if comm.rank != 0:
        return
    out.mkdir(parents=True, exist_ok=True)
    from fem_skin.run.scene import load_scene
    scene = load_scene(SCENE)
    bones = scene_bones(scene)
    cases = {}
    for on in (False, True):
        rows, failure, x, sim = run_case(scene, on, bones)
        cases["on" if on else "off"] = {"rows": rows, "failure": failure, "x": x, "sim": sim}
    rows = cases["off"]["rows"] + cases["on"]["rows"]
    with open(out / "contact.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["frame"])
        w.writeheader()
        w.writerows(rows)
    summary = {k: {"frames": len(v["rows"]), "failure": v["failure"],
                   "max_penetration": max((r["penetration"] for r in v["rows"]), default=None),
                   "min_distance": min((r["min_distance"] for r in v["rows"] if r["min_distance"]),
                                       default=None),
                   "mean_frame_s": float(np.mean([r["frame_s"] for r in v["rows"]])) if v["rows"] else None,
                   "newton_iterations": sum(r["newton_iterations"] for r in v["rows"])}
               for k, v in cases.items()}
    failed = [k for k, v in cases.items() if v["failure"]]
    if full:
        family = []
        for name, overrides in FAMILY.items():
            sc = case_scene(overrides)
            frows, failure, _, _ = run_case(sc, True, scene_bones(sc))
            family.append(_family_row(name, frows, failure, sc.time["frames"]))
            if failure:
                failed.append(name)
            with open(out / "contact_family.csv", "w", newline="") as f:     # after every case
                w = csv.DictWriter(f, fieldnames=list(family[0]))
                w.writeheader()
                w.writerows(family)
        summary["family"] = family
    (out / "contact.json").write_text(json.dumps(summary, indent=2))
    _plot(out / "contact.png", cases)
    _render(out / "contact_render.png", cases, bones)
    print(json.dumps(summary, indent=2))
    if failed:
        raise SolverError(f"study contact: {len(failed)} case(s) failed: {', '.join(failed)} "
                          f"(their rows and failures are in {out / 'contact.json'})",
                          "STUDY_CASE_FAILED", None, [])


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
