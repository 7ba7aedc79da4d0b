"""Anchor-update study: which update (``raywalk``, ``transport``, ``projection``) tracks the skin best,
and at what cost (issue 9 §3; skin-sliding reference §10–§11).

Part 1, synthetic scenes with known leaves: a folded sheet (opening 120° down to 2°), an over-closed
self-intersecting fold, a bent tube whose inner side folds through itself, a hairpin with a gap
narrower than the skin offset, and two interpenetrating sheets. Each anchor starts on its correct
leaf; its skin point is the anchor point moved tangentially (staying on that leaf) and lifted by an
offset along the face normal. The oracle is the closest point of the skin point *on the correct
leaf only*; per method we measure the distance of the new anchor to it (in mean edges h), wrong-leaf
anchors, jumps (3D anchor move > tangential drive + 2 h, reference §11), NaN and stop flags, and µs
per anchor (best of three calls).

Part 2, full runs: the raccoon scene (``scenes/raccoon.toml``, first ``RACCOON_FRAMES`` frames,
covering the first hip-bend peak; ``--full``: all its frames, both bends) and a fast, coarse limb
(10 edge lengths and 6° of yaw per frame, all its frames), per method: frames completed, Newton
iterations, max_jump. The runs write no XDMF and no renders (``output.xdmf = false``).

Writes anchors.csv (part 1), runs.csv (part 2), anchors.json, anchors.png and summary.md.

How to read ``anchors.png``: per synthetic scene one bar per method, from the left: the 95th
percentile of the distance to the correct-leaf closest point (log scale, in h: low is on the
right leaf at the right place), the share of anchors that ended on a wrong leaf, and the time
per anchor.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.trimesh.closest_point import ClosestPointIndex
from fem_skin.sliding.anchor_updates import UPDATERS
from fem_skin.trimesh.barycentric import STOP_NAMES, anchor_points
from fem_skin.trimesh.geometry import mean_edge_length, unit_face_normals
from fem_skin.trimesh.topology import face_neighbors
from studies.anchors.scenes import N_ANCHORS, scene_anchors, synthetic_scenes
from studies.common import SCENES, machine, pyplot, run_cases, write_csv

METHODS = ("raywalk", "transport", "projection")
RACCOON_FRAMES = 10
FAST_LIMB = {"n_triangles": 4000, "nframes": 24, "bend_deg": 150.0, "kicks": 2, "speed": 10.0,
             "spin_deg": 6.0}
FAST_LIMB_FRAMES = 24


def measure_scene(name, spec) -> dict:
    X, F, labels, leaf, region, drive_h, offset_h = spec["scene"]
    rng = np.random.default_rng(spec["seed"])
    N, _ = face_neighbors(F)
    h = mean_edge_length(X, F)
    f0, b0, p, x = scene_anchors(X, F, labels, leaf, rng, region, drive_h, offset_h)
    leaf_faces = np.flatnonzero(labels == leaf)
    q = ClosestPointIndex(X, F[leaf_faces]).query(x)
    oracle = anchor_points(X, F[leaf_faces], q.face, q.bary)
    drive = np.linalg.norm(x - p - np.einsum("ij,ij->i", x - p, unit_face_normals(X, F)[f0])[:, None]
                           * unit_face_normals(X, F)[f0], axis=1)
    rows = []
    for m in METHODS:
        upd = UPDATERS[m](F, N, len(X), {})
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            r = upd.update(X, f0, b0, p, x)
            best = min(best, time.perf_counter() - t0)
        ok = np.isfinite(r.bary).all(axis=1)
        end = anchor_points(X, F, r.face, np.where(ok[:, None], r.bary, b0))
        err = np.linalg.norm(end - oracle, axis=1) / h
        moved = np.linalg.norm(end - p, axis=1)
        stops = ({STOP_NAMES[c]: int(np.count_nonzero(r.stop == c)) for c in STOP_NAMES}
                 if r.stop is not None else {})
        rows.append({"scene": name, "method": m, "anchors": N_ANCHORS, "h": h,
                     "oracle_err_median_h": float(np.median(err)), "oracle_err_p95_h": float(np.percentile(err, 95)),
                     "oracle_err_max_h": float(err.max()),
                     "wrong_leaf": int(np.count_nonzero(labels[r.face] != leaf)),
                     "jumps": int(np.count_nonzero(moved > drive + 2 * h)),
                     "nan": int(np.count_nonzero(~ok)) + stops.get("NONFINITE", 0),
                     "crease": stops.get("CREASE", 0), "boundary": stops.get("BOUNDARY", 0),
                     "degenerate": stops.get("DEGENERATE", 0), "max_iters": stops.get("MAX_ITERS", 0),
                     "us_per_anchor": 1e6 * best / N_ANCHORS})
    return {"rows": rows}


# -- full runs ----------------------------------------------------------------------------------------------

def run_simulation(name, spec) -> dict:
    from fem_skin.run.scene import SceneError, load_scene
    from fem_skin.run.simulation import Simulation
    from fem_skin.solver.options import SolverError
    over = {"effects": {"skin": {"anchor_update": spec["method"]}}, "output": {"xdmf": False, "png_frames": []}}
    if spec["frames"] is not None:
        over["time"] = {"frames": spec["frames"]}
    if spec.get("params"):
        over["mesh"] = {"params": spec["params"]}
    try:
        sc = load_scene(spec["scene"], over)
        sim = Simulation(sc, MPI.COMM_SELF)
    except SceneError as e:      # one unusable case is a row of the table, not the end of the study
        return {"row": {"run": spec["label"], "method": spec["method"], "frames_requested": spec["frames"] or 0,
                        "frames_completed": 0, "failure": f"scene error: {e}"[:300], "newton_mean": float("nan"),
                        "newton_max": 0, "max_jump_h": float("nan"), "wrong_segment_max": 0,
                        "anchor_update_ms": float("nan")}}
    failure = None
    try:
        sim.run(spec["out"], progress=False)
    except SolverError as e:
        failure = f"frame {e.step}: {e.reason}"
    recs = sim.stats
    newton = [r["newton_iterations"] for r in recs]
    return {"row": {"run": spec["label"], "method": spec["method"], "frames_requested": sc.time["frames"],
                    "frames_completed": len(recs), "failure": failure or "",
                    "newton_mean": float(np.mean(newton)) if newton else float("nan"),
                    "newton_max": int(max(newton)) if newton else 0,
                    "max_jump_h": float(max((r["anchors"]["max_jump"] for r in recs), default=0.0)),
                    "wrong_segment_max": int(max((r["anchors"]["wrong_segment"] for r in recs), default=0)),
                    "anchor_update_ms": 1e3 * float(np.mean([r["time"]["anchor_update"] for r in recs]))
                    if recs else float("nan")}}


# -- outputs ------------------------------------------------------------------------------------------------

def _plot(path: Path, rows):
    plt = pyplot()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), dpi=100)
    w = 0.27
    colors = {"raywalk": "tab:blue", "transport": "tab:green", "projection": "tab:red"}
    for k, m in enumerate(METHODS):
        mine = {r["scene"]: r for r in rows if r["method"] == m}
        xs = np.arange(len(scenes)) + (k - 1) * w
        axes[0].bar(xs, [mine[s]["oracle_err_p95_h"] for s in scenes], w, color=colors[m], label=m)
        axes[1].bar(xs, [100 * mine[s]["wrong_leaf"] / mine[s]["anchors"] for s in scenes], w, color=colors[m])
        axes[2].bar(xs, [mine[s]["us_per_anchor"] for s in scenes], w, color=colors[m])
    for ax, lab in zip(axes, ["distance to the correct-leaf closest point, 95th pct [h]",
                              "anchors on a wrong leaf [%]", "time per anchor [µs]"]):
        ax.set_xticks(np.arange(len(scenes)))
        ax.set_xticklabels(scenes, rotation=40, ha="right", fontsize=8)
        ax.set_ylabel(lab, fontsize=9)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(rows, keys) -> list[str]:
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        out.append("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    return out


def _conclusions(rows, runs) -> list[str]:
    by = lambda m: [r for r in rows if r["method"] == m]  # noqa: E731
    lines = []
    for m in METHODS:
        wl = sum(r["wrong_leaf"] for r in by(m))
        worst = max(by(m), key=lambda r: r["oracle_err_p95_h"])
        lines.append(f"- {m}: {wl} wrong-leaf anchors over all scenes; worst 95th-percentile oracle distance "
                     f"{worst['oracle_err_p95_h']:.3g} h ({worst['scene']}); "
                     f"{np.median([r['us_per_anchor'] for r in by(m)]):.2f} µs per anchor (median).")
    for r in runs:
        lines.append(f"- {r['run']} / {r['method']}: {r['frames_completed']}/{r['frames_requested']} frames"
                     + (f" ({r['failure']})" if r["failure"] else "") + f", Newton mean {r['newton_mean']:.1f}, "
                     f"max_jump {r['max_jump_h']:.2f} h, wrong-segment anchors (max per frame) {r['wrong_segment_max']}.")
    return lines


def run(out_dir, comm: MPI.Comm = MPI.COMM_WORLD, full: bool = False):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    scenes = synthetic_scenes(rng)
    cases = {f"synthetic:{n}": {"scene": s, "seed": i} for i, (n, s) in enumerate(scenes.items())}
    fast_scene = SCENES / "raccoon.toml"
    raccoon_frames = None if full else RACCOON_FRAMES         # None: the scene's own frame count
    for m in METHODS:
        cases[f"raccoon:{m}"] = {"scene": fast_scene, "method": m, "frames": raccoon_frames, "label": "raccoon",
                                 "out": out / "runs" / f"raccoon_{m}"}
        cases[f"fast_limb:{m}"] = {"scene": fast_scene, "method": m, "frames": FAST_LIMB_FRAMES,
                                   "params": FAST_LIMB, "label": "fast_limb", "out": out / "runs" / f"fast_limb_{m}"}
    t0 = time.perf_counter()
    res = run_cases(cases, lambda n, s: measure_scene(n.split(":")[1], s) if n.startswith("synthetic")
                    else run_simulation(n, s), comm)
    if comm.rank != 0:
        return None
    rows = [r for k, v in res.items() if k.startswith("synthetic") for r in v["rows"]]
    runs = [{**v["row"], "wall_s": v["wall_s"]} for k, v in res.items() if not k.startswith("synthetic")]
    write_csv(out / "anchors.csv", rows)
    write_csv(out / "runs.csv", runs)
    (out / "anchors.json").write_text(json.dumps({"synthetic": rows, "runs": runs,
                                                  "wall_s": time.perf_counter() - t0}, indent=1))
    _plot(out / "anchors.png", rows)
    keys = ["scene", "method", "oracle_err_median_h", "oracle_err_p95_h", "oracle_err_max_h", "wrong_leaf",
            "jumps", "nan", "crease", "boundary", "us_per_anchor"]
    md = ["# Anchor updates: raywalk vs transport vs projection", "",
          f"{N_ANCHORS} anchors per synthetic scene; distances in mean edge lengths h of each scene. "
          f"Wall time {time.perf_counter() - t0:.0f} s on {comm.size} rank(s), {time.strftime('%Y-%m-%d')}, "
          f"{machine()}"
          + (" (`--full`: every raccoon frame)." if full else "."), ""]
    md += _table(rows, keys) + [""]
    md += _table(runs, ["run", "method", "frames_requested", "frames_completed", "failure", "newton_mean",
                        "newton_max", "max_jump_h", "wrong_segment_max", "anchor_update_ms", "wall_s"])
    md += ["", "## What the numbers say", ""] + _conclusions(rows, runs) + ["", "![anchors](anchors.png)", ""]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    print(f"wrote {out}/summary.md, anchors.csv, runs.csv, anchors.json, anchors.png")
    return rows, runs
