"""The skin-sliding demo: the raccoon scene run with the 2D ray walk and with projection, side by side.

``run_demo(out_dir)`` (what ``fem-skin demo`` / ``make demo`` calls) runs ``scenes/raccoon.toml``
twice, once per anchor update, each into its own folder (XDMF of skin and kinematic surface,
stats.json, frame arrays), exports the ray-walk run to ``raccoon.usd``, then writes ``report.md`` with plots of the per-frame anchor figures
(max_jump, wrong-segment anchors, normal offset, Newton iterations) and renders of chosen frames
of both runs next to each other, coloured on one scale by how far each vertex's anchor has slid
over the rest surface since frame 0 (anchors that slid more than ``MARK_H`` are circled). A projection run that collapses (``SolverError``) is recorded —
the frame it reached and why — and the report is still written.

How to read it: the ray walk's ``max_jump`` stays at the skin's own sliding (plus at most one face)
and no anchor changes body segment; under projection, anchors near the self-intersecting hip jump
to the other leaf (torso ↔ leg), which shows as ``wrong_segment`` > 0, rest-space jumps of many
edge lengths, spikes in the normal offset, and, when the springs yank the skin through the body,
a failed solve.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.io.output import gather_input_order
from fem_skin.io.png import fit_axes, lambert
from fem_skin.run.scene import load_scene
from fem_skin.run.simulation import Simulation
from fem_skin.solver.options import SolverError
from fem_skin.trimesh.barycentric import anchor_points
from studies.common import SCENES, pyplot

DEMO_SCENE = SCENES / "raccoon.toml"
METHODS = ("raywalk", "projection")


def run_scene(scene_path, anchor_update: str, out_dir, comm=MPI.COMM_WORLD, frames: int | None = None,
              keep_frames=(), progress: bool = True) -> dict:
    """``Simulation.run`` of a skin scene with the given anchor update into ``out_dir`` (a failed
    solve ends the run and is recorded in its stats.json), keeping the skin and kinematic points
    of ``keep_frames`` for the renders.

    Returns {"frames": [stats records], "failure": None or {frame, reason, message},
    "positions": {frame: (skin points, kinematic points)} (rank 0), "summary", "faces"}."""
    over = {"effects": {"skin": {"anchor_update": anchor_update}}}
    if frames is not None:
        over["time"] = {"frames": frames}
    sc = load_scene(scene_path, over)
    t0 = time.perf_counter()
    sim = Simulation(sc, comm)
    build = time.perf_counter() - t0
    skin = sim.effects["skin"].skin
    kept = {}
    start = anchor_points(skin.K0, skin.faces, skin.va.face, skin.va.bary)

    def keep(res):
        if res.ok and res.frame in keep_frames:
            pts = gather_input_order(sim.mesh, sim.mesh.X + sim.problem.u_blocks)
            slide = gather_input_order(sim.mesh, anchor_slide(skin, start, len(sim.mesh.X)))
            if comm.rank == 0:
                kept[res.frame] = (pts, slide)
        if res.ok and progress and comm.rank == 0:
            a = res.record["anchors"]
            print(f"[{anchor_update}] frame {res.frame:3d}: newton {res.record['newton_iterations']:3d}  "
                  f"{res.record['time']['total']:.2f} s  max_jump {a['max_jump']:.2f}  "
                  f"wrong_segment {a['wrong_segment']}  nan {a['nan']}", flush=True)

    try:
        sim.run(out_dir, progress=False, on_frame=keep)
        failure = None
    except SolverError as e:
        failure = {"frame": e.step, "reason": e.reason, "message": str(e)[:2000]}
    summary = {"scene": str(scene_path), "anchor_update": anchor_update, "ranks": comm.size,
               "build_time": build, "frames_requested": sc.time["frames"],
               "frames_completed": len(sim.stats), "failure": failure, "frames": sim.stats,
               "mean_edge": skin.h,
               "skin_triangles": int(len(sim.mesh.data.cells)) if comm.rank == 0 else None}
    return {"frames": sim.stats, "failure": failure, "positions": kept, "summary": summary,
            "faces": sim.mesh.data.cells if comm.rank == 0 else None}


def anchor_slide(skin, start: np.ndarray, n_blocks: int) -> np.ndarray:
    """Per local vertex block: how far its anchor has moved over the rest kinematic surface since
    the run began, in mean edges h. Skin slides a little and smoothly; an anchor that jumped to
    another leaf is many h from where it began."""
    out = np.zeros(n_blocks)
    now = anchor_points(skin.K0, skin.faces, skin.va.face, skin.va.bary)
    out[skin.vblocks] = np.linalg.norm(now - start, axis=1) / skin.h
    return out


def run_demo(out_dir="out/demo", scene=DEMO_SCENE, frames: int | None = None, comm=MPI.COMM_WORLD,
             render_frames=None) -> Path:
    """Both runs of the raccoon scene and the side-by-side report; returns the report path."""
    out = Path(out_dir)
    sc = load_scene(scene)
    n = frames or sc.time["frames"]
    if render_frames is None:
        render_frames = sorted({n // 4, n // 2, (3 * n) // 4, n - 1})
    runs = {}
    for m in METHODS:
        # every frame kept (a few MB): the worst projection frame is known only after the run
        runs[m] = run_scene(scene, m, out / m, comm, frames=frames, keep_frames=set(range(n)))
    report = out / "report.md"
    if comm.rank == 0:
        # The ray-walk run as one USD file (skin, primvars, solver figures), for usdview,
        # Houdini or Maya: what `fem-skin export out/demo/raywalk --usd out/demo/raccoon.usd` writes.
        from fem_skin.io.usd_export import export_usd
        export_usd(out / "raywalk", out / "raccoon.usd")
        worst = worst_frame(runs["projection"]["frames"])
        write_report(out, runs, sorted(set(render_frames) | ({worst} if worst is not None else set())), sc,
                     worst=worst)
    comm.barrier()
    return report


def worst_frame(records) -> int | None:
    """The frame with the most wrong-segment anchors (then the largest rest-surface jump)."""
    if not records:
        return None
    return max(records, key=lambda r: (r["anchors"]["wrong_segment"], r["anchors"]["max_jump_rest"]))["frame"]


# -- report -------------------------------------------------------------------------------------------

def _series(records, key, sub=None):
    return np.array([(r[key][sub] if sub else r[key]) for r in records], float)


def summarise(run) -> dict:
    recs = run["frames"]
    if not recs:
        return {"frames_completed": 0, "failure": run["failure"]}
    tot = _series(recs, "time", "total")
    au = _series(recs, "time", "anchor_update")
    a = lambda k: _series([r["anchors"] for r in recs], k)
    return {"frames_completed": len(recs), "failure": run["failure"],
            "mean_frame_time": float(tot.mean()), "anchor_share_pct": float(100 * au.sum() / tot.sum()),
            "max_anchor_share_pct": float(100 * np.max(au / tot)),
            "newton_mean": float(_series(recs, "newton_iterations").mean()),
            "newton_max": int(_series(recs, "newton_iterations").max()),
            "max_jump": float(a("max_jump").max()), "max_jump_rest": float(a("max_jump_rest").max()),
            "max_drive": float(a("max_drive").max()), "max_drive_rest": float(a("max_drive_rest").max()),
            "excess_jumps": int(a("excess_jumps").sum()), "reseated": int(a("reseated").sum()),
            "wrong_segment_max": int(a("wrong_segment").max()), "nan": int(a("nan").sum()),
            "crease_stops": int(a("crease_stops").sum()), "boundary_stops": int(a("boundary_stops").sum()),
            "max_hops": int(a("max_hops").max()),
            "max_normal_offset": float(_series([r["skin"] for r in recs], "max_normal_offset").max()),
            "min_phi": float(_series([r["skin"] for r in recs], "min_phi").min())}


COLORS = {"raywalk": "tab:blue", "transport": "tab:green", "projection": "tab:red"}
# Anchor slides are drawn on one scale for every render; slides past MARK_H (no skin slides that
# far in a few frames: a jump to another leaf) are also marked, since they are few vertices.
SLIDE_CMAP = "magma_r"
MARK_H = 5.0


def _plots(out: Path, runs):
    plt = pyplot()
    from matplotlib.ticker import FuncFormatter
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), dpi=100)
    panels = [("max_jump_rest", "anchors", "largest anchor jump on the rest surface", "jump [h]"),
              ("wrong_segment", "anchors", "anchors on the wrong body segment (> 3 h past the seam)",
               "anchors"),
              ("max_normal_offset", "skin", "largest |normal offset| of the skin", "offset [h]"),
              ("newton_iterations", None, "Newton iterations per frame", "iterations")]
    for ax, (key, grp, title, ylabel) in zip(axes.ravel(), panels):
        top = 0.0
        for m, run in runs.items():
            recs = run["frames"]
            if not recs:
                continue
            y = np.array([r[grp][key] if grp else r[key] for r in recs], float)
            top = max(top, float(np.nanmax(y)))
            ax.plot([r["frame"] for r in recs], y, "-o", ms=2.5, color=COLORS.get(m), label=m)
            if run["failure"]:
                ax.axvline(run["failure"]["frame"], color=COLORS.get(m), ls="--", lw=1,
                           label=f"{m} collapsed")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("frame")
        ax.set_ylabel(ylabel)
        if key in ("max_jump_rest", "max_normal_offset"):
            # symlog: linear below one edge, logarithmic above; non-negative data, plain tick labels
            ax.set_yscale("symlog", linthresh=1.0)
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        # every curve inside the axes, the largest value included
        ax.set_ylim(0.0, top * (1.6 if ax.get_yscale() == "symlog" else 1.1) + 1e-12)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "anchor_metrics.png")
    plt.close(fig)


def _renders(out: Path, runs, frames):
    plt = pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    slides = {(m, f): v[1] for m, run in runs.items() for f, v in run["positions"].items() if f in frames}
    # one colour scale for both runs and every frame: 0 .. the largest slide of any of them (>= MARK_H)
    vmax = max([MARK_H] + [float(v.max()) for v in slides.values()])
    norm = plt.Normalize(0.0, vmax)
    cmap = plt.get_cmap(SLIDE_CMAP)
    paths = []
    for f in frames:
        have = {m: run["positions"].get(f) for m, run in runs.items()}
        if not any(v is not None for v in have.values()):
            continue
        fig = plt.figure(figsize=(12, 5), dpi=90)
        for i, m in enumerate(runs):
            ax = fig.add_subplot(1, len(runs), i + 1, projection="3d")
            v = have.get(m)
            if v is None:
                fail = runs[m]["failure"]
                ax.set_title(f"{m}: collapsed at frame {fail['frame'] if fail else '?'}", fontsize=10)
                ax.set_axis_off()
                continue
            skin, slide = v
            faces = runs[m]["faces"]
            tri = skin[faces]
            fc = cmap(norm(slide[faces].mean(axis=1)))
            fc[:, :3] *= lambert(tri, ambient=0.55)[:, None]
            ax.computed_zorder = False          # the marks over the surface
            ax.add_collection3d(Poly3DCollection(tri, facecolors=fc, edgecolors="none"))
            far = slide > MARK_H
            ax.scatter(*skin[far].T, s=90, facecolors="none", edgecolors="tab:blue", linewidths=1.6,
                       depthshade=False)
            fit_axes(ax, skin)
            ax.set_box_aspect((1, 1, 1), zoom=1.5)      # the long body fills the panel
            ax.view_init(35, -70)
            ax.set_axis_off()
            rec = runs[m]["frames"][f]
            ax.set_title(f"{m}, frame {f}\nwrong-segment anchors: {rec['anchors']['wrong_segment']}\n"
                         f"vertex anchors slid > {MARK_H:g} h (circled): {int(far.sum())}", fontsize=9)
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=fig.axes, shrink=0.7, label="anchor slide over the rest surface since frame 0 [h]")
        p = out / f"side_by_side_frame{f:03d}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def write_report(out: Path, runs, render_frames, scene, worst: int | None = None):
    """report.md, summary.json, anchor_metrics.png and the side-by-side renders; the render of
    ``worst`` (projection's worst frame) is also side_by_side_worst.png, the README's figure."""
    import shutil
    _plots(out, runs)
    pngs = _renders(out, runs, render_frames)
    if worst is not None and (out / f"side_by_side_frame{worst:03d}.png").exists():
        shutil.copyfile(out / f"side_by_side_frame{worst:03d}.png", out / "side_by_side_worst.png")
    s = {m: summarise(r) for m, r in runs.items()}
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    rows = [("frames completed", "frames_completed", "{}"), ("mean frame time [s]", "mean_frame_time", "{:.2f}"),
            ("anchor update share of frame time [%]", "anchor_share_pct", "{:.2f}"),
            ("Newton iterations (mean / max)", None, None),
            ("max_jump (walk length or rest distance) [h]", "max_jump", "{:.2f}"),
            ("largest rest-surface anchor jump [h]", "max_jump_rest", "{:.2f}"),
            ("largest tangential drive of the skin [h]", "max_drive", "{:.2f}"),
            ("largest drive mapped onto the rest surface [h]", "max_drive_rest", "{:.2f}"),
            ("anchors jumping > own drive (rest surface) + 1 face (sum)", "excess_jumps", "{}"),
            ("relaxed anchors re-seated off the walk (sum)", "reseated", "{}"),
            ("wrong-segment anchors, > 3 h past the seam (max per frame)", "wrong_segment_max", "{}"),
            ("NaN anchors", "nan", "{}"), ("crease stops (sum)", "crease_stops", "{}"),
            ("max normal offset [h]", "max_normal_offset", "{:.3f}"), ("min phi", "min_phi", "{:.2f}")]
    lines = [f"# Skin sliding on a self-intersecting raccoon-class limb: 2D ray walk vs projection", "",
             f"Scene `{scene.path.name}`: {runs['raywalk']['summary'].get('skin_triangles')} skin triangles, "
             f"{runs['raywalk']['summary'].get('frames_requested', scene.time['frames'])} frames × "
             f"{scene.time['substeps']} substeps, "
             f"{runs['raywalk']['summary']['ranks']} MPI rank(s). Lengths in mean kinematic edge lengths h.", "",
             "| | raywalk | projection |", "|---|---|---|"]
    for label, key, fmt in rows:
        if key is None:
            vals = [f"{s[m].get('newton_mean', float('nan')):.1f} / {s[m].get('newton_max', '-')}" for m in METHODS]
        else:
            vals = [fmt.format(s[m][key]) if key in s[m] else "-" for m in METHODS]
        lines.append(f"| {label} | {vals[0]} | {vals[1]} |")
    for m in METHODS:
        f = runs[m]["failure"]
        lines.append("")
        lines.append(f"**{m}**: " + ("completed every frame." if f is None else
                                        f"collapsed at frame {f['frame']} ({f['reason']}): {f['message'][:300]}"))
    if worst is not None:
        rec = runs["projection"]["frames"][worst]["anchors"]
        lines += ["", f"Projection's worst frame: {worst} ({rec['wrong_segment']} wrong-segment anchors, largest "
                      f"rest-surface jump {rec['max_jump_rest']:.1f} h): `side_by_side_worst.png`."]
    lines += ["", "![anchor metrics](anchor_metrics.png)", ""]
    for p in pngs:
        lines += [f"![{p.stem}]({p.name})", ""]
    (out / "report.md").write_text("\n".join(lines) + "\n")
