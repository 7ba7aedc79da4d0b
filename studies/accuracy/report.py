"""Errors against references, plots and summary.md of the accuracy study (numbers only from the
runs; the sentences are computed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from studies.accuracy.levels import COOK_LINEAR_FORCE, ELASTICA_TIP, KNOB_BICEP_H, KNOB_K, KNOB_N
from studies.common import pyplot, richardson

LITERATURE_COOK = 23.96          # linear plane stress u_y(48, 52) / F (studies.md §1)
SOLVER_KNOBS = ("quadrature", "newton_rtol", "linear_rtol")
KNOB_TITLES = {"h": "mesh size h", "quadrature": "quadrature degree (Cook, tets n = 16)",
               "newton_rtol": "Newton rtol (Cook, tets n = 16)",
               "linear_rtol": "linear-solver rtol, CG + BoomerAMG (Cook, tets n = 16)",
               "newton": "exact / projected / adaptive Newton",
               "model": "model (cantilever, k = 3)", "substeps": "time step (swinging bar)"}


def _series(name, spec):
    return f"{name.split('/')[0]}/{spec['kind']}"


def _setting(spec):
    knob = spec["knob"]
    key = {"h": "n" if "n" in spec else ("k" if "k" in spec else "h"), "quadrature": "quadrature",
           "newton_rtol": "rtol", "linear_rtol": "ksp_rtol", "newton": "newton", "model": "model",
           "substeps": "substeps", "nu": "nu"}[knob]
    if knob == "h" and spec["problem"] == "bicep":
        key = "h"
    return spec.get(key)


def rows_with_errors(cases: dict, results: dict):
    """One row per run with its error against its series' reference; the references."""
    rows = []
    for name, spec in cases.items():
        r = results[name]
        rows.append({"case": name, "series": _series(name, spec), "knob": spec["knob"],
                     "setting": _setting(spec), "value": r["value"], "converged": r["converged"],
                     "reason": r["reason"], "iterations": r["iterations"],
                     "assembly_s": r["assembly_s"], "linear_s": r["linear_s"],
                     "other_s": max(r["total_s"] - r["assembly_s"] - r["linear_s"], 0.0),
                     "total_s": r["total_s"], "cells": r["cells"], "dofs": r["dofs"],
                     "h": r["h"], "reference": r.get("reference", np.nan)})
    refs = {}
    for series in dict.fromkeys(r["series"] for r in rows):
        hs = [r for r in rows if r["series"] == series and r["knob"] in ("h", "substeps")]
        if len(hs) >= 3:
            ext, order = richardson([r["h"] for r in hs], [r["value"] for r in hs])
            refs[series] = {"value": ext, "source": "Richardson, three finest", "extrapolated": ext,
                            "order": order, "levels": len(hs)}
    swing = [r for r in rows if r["series"] == "swing/tet"]
    if "swing/tet" in refs and swing:
        refs["swing/tet"].update(check=results[swing[0]["case"]]["check"],
                                 check_name="rigid lumped-mass pendulum K(k)/ω [s]")
    if "cantilever/tet" in refs:
        # P1 tets are far from their asymptotic range in bending (order ≈ 1 from 22 % off), so
        # the elastica, not the extrapolation, is the reference; the extrapolation is the check.
        refs["cantilever/tet"].update(value=ELASTICA_TIP, source="elastica, β = 4 (studies.md §2)",
                                      check=refs["cantilever/tet"]["extrapolated"],
                                      check_name="Richardson extrapolation of the FE sequence")
    if "cook_linear/membrane" in refs:
        per_force = refs["cook_linear/membrane"]["value"] / COOK_LINEAR_FORCE
        refs["cook_linear/membrane"].update(per_unit_force=per_force, check=LITERATURE_COOK,
                                            check_name="small-strain literature u_y/F")
    knob_mesh = {"cook/tet": KNOB_N, "cantilever/tet": KNOB_K, "bicep/tet": KNOB_BICEP_H}
    baseline = {r["series"]: r["value"] for r in rows
                if r["knob"] == "h" and knob_mesh.get(r["series"]) == r["setting"]}
    for r in rows:
        ref = r["reference"] if np.isfinite(r["reference"]) else refs.get(r["series"], {}).get("value", np.nan)
        r["reference"] = ref
        r["error"] = abs(r["value"] - ref) / abs(ref) if np.isfinite(r["value"]) else np.nan
        # A solver knob's own error: against the default-settings run on the same mesh.
        base = baseline.get(r["series"], np.nan) if r["knob"] not in ("h", "nu") else np.nan
        r["algebraic_error"] = abs(r["value"] - base) / abs(base) if np.isfinite(r["value"]) else np.nan
    return rows, refs


def pareto(points):
    """Indices of the points no other point beats in both time and error."""
    front = []
    for i, (t, e) in enumerate(points):
        if not (np.isfinite(t) and np.isfinite(e)):
            continue
        if not any((t2 <= t and e2 <= e and (t2 < t or e2 < e)) for j, (t2, e2) in enumerate(points)
                   if j != i and np.isfinite(t2) and np.isfinite(e2)):
            front.append(i)
    return front


def _loglog_order(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return np.nan
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def plot(out: Path, rows, refs):
    plt = pyplot()
    import matplotlib.ticker

    knobs = ["h", "quadrature", "newton_rtol", "linear_rtol", "newton", "model", "substeps"]
    fig, axes = plt.subplots(2, 4, figsize=(19, 8.5), dpi=90)
    for ax, knob in zip(axes.ravel(), knobs):
        for series in dict.fromkeys(r["series"] for r in rows if r["knob"] == knob):
            sel = [r for r in rows if r["knob"] == knob and r["series"] == series and r["converged"]]
            if knob == "h":
                sel.sort(key=lambda r: -r["h"])
            t = [r["total_s"] for r in sel]
            # Solver knobs: their own error (against the default run on the same mesh), with
            # the discretisation error of that mesh as the floor worth converging to.
            own = knob in SOLVER_KNOBS
            e = [max(r["algebraic_error"] if own else r["error"], 1e-16) for r in sel]
            label = series
            if knob in ("h", "substeps") and series in refs:
                label += (f": p = {refs[series]['order']:.2f} in h, "
                          f"{_loglog_order(t, e):.2f} in time")
            ax.loglog(t, e, "o-" if knob in ("h", "substeps", "newton_rtol", "linear_rtol",
                                            "quadrature") else "o", ms=4, label=label)
            for r, ei in zip(sel, e):
                ax.annotate(str(r["setting"]), (r["total_s"], ei), fontsize=6)
            if knob in SOLVER_KNOBS and sel:
                floor = sel[0]["reference"] and abs(sel[0]["value"] - sel[0]["reference"]) / \
                    abs(sel[0]["reference"])
                ax.axhline(floor, color="k", ls="--", lw=1,
                           label=f"discretisation error of this mesh ({floor:.2g})")
        ax.set_title(KNOB_TITLES[knob], fontsize=9)
        ax.set_xlabel("solver wall time [s]")
        ax.set_ylabel("relative error vs same-mesh default run (floor 1e-16)"
                      if knob in SOLVER_KNOBS else "relative error vs reference")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
        # Narrow log ranges otherwise print every minor tick as a crowded label.
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    _plot_pareto(axes.ravel()[-1], rows)
    fig.suptitle("What accuracy costs: error against time per knob (labels: the knob's setting)",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "accuracy.png")
    plt.close(fig)
    _plot_locking(out, rows)


PARETO_SERIES = ("cook/tet", "cook/membrane")


def series_runs(rows, series):
    return [r for r in rows if r["series"] == series and r["converged"]]


def _plot_pareto(ax, rows):
    for series, mark, col in zip(PARETO_SERIES, ("o", "s"), ("tab:red", "tab:blue")):
        runs = series_runs(rows, series)
        pts = [(r["total_s"], r["error"]) for r in runs]
        front = set(pareto(pts))
        for i, r in enumerate(runs):
            ax.loglog(r["total_s"], max(r["error"], 1e-16), mark,
                      color=col if i in front else "0.65", ms=5)
            ax.annotate(f"{r['knob']}={r['setting']}", (r["total_s"], max(r["error"], 1e-16)),
                        fontsize=5, color=col if i in front else "0.45")
        f = sorted(front, key=lambda i: pts[i][0])
        ax.loglog([pts[i][0] for i in f], [pts[i][1] for i in f], "-", color=col, lw=1,
                  label=f"{series}: Pareto front")
    ax.set_title("Pareto fronts, Cook (grey: never worth it)", fontsize=9)
    ax.set_xlabel("solver wall time [s]")
    ax.set_ylabel("relative error vs reference")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6)


def _plot_locking(out, rows):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=100)
    for series, label in (("locking/tet", "P1 tets, plane strain"),
                          ("locking/membrane", "P1 membranes, plane stress")):
        sel = sorted((r for r in rows if r["series"] == series), key=lambda r: r["setting"])
        ax.loglog([0.5 - r["setting"] for r in sel], [r["error"] for r in sel], "o-", label=label)
    ax.invert_xaxis()
    ax.set_xlabel("0.5 − ν  (→ incompressible)")
    ax.set_ylabel("relative error of u_y(48, 52) vs P2 reference")
    ax.set_title("Locking: Cook's membrane, SNH, n = 16, small load", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "accuracy_locking.png")
    plt.close(fig)


def _g(v):
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def summary_lines(rows, refs, meta):
    L = [f"# Accuracy study ({meta['date']}, {meta['machine']}, {meta['ranks']} rank(s), "
         f"{meta['wall_s']:.0f} s{', --full' if meta['full'] else ''})", "",
         "Relative error against each problem's reference; time is the solver's (assembly, "
         "linear solve, other), one run per setting.", "", "## References", "",
         "| series | reference | source | Richardson f∞ (order, levels) | check | check value |",
         "|---|---|---|---|---|---|"]
    for s, r in refs.items():
        val = r.get("per_unit_force", r["value"])
        name = s + (" (u_y / F)" if "per_unit_force" in r else "")
        L.append(f"| {name} | {_g(val)} | {r['source']} | {_g(r['extrapolated'])} "
                 f"({_g(r['order'])}, {r['levels']}) | {r.get('check_name', '—')} | "
                 f"{_g(r.get('check', '—'))} |")
    L += ["", "## Runs", "", "| case | value | error | error vs same-mesh default | iterations | "
          "assembly s | linear s | other s | total s | cells |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['case']} | {_g(r['value'])} | {_g(r['error'])} | "
                 f"{_g(r['algebraic_error'])} | {r['iterations']} | "
                 f"{r['assembly_s']:.3f} | {r['linear_s']:.3f} | {r['other_s']:.3f} | "
                 f"{r['total_s']:.3f} | {r['cells']} |"
                 + ("" if r["converged"] else f" failed: {r['reason']}"))
    L += ["", "## Conclusions (computed from the runs)", ""] + conclusions(rows, refs)
    return L


def _by(rows, series, knob):
    return [r for r in rows if r["series"] == series and r["knob"] == knob]


def conclusions(rows, refs):
    out = []
    for s in ("cook/membrane", "cook/tet", "cantilever/tet", "bicep/tet", "swing/tet"):
        if s in refs:
            hs = sorted(_by(rows, s, "substeps" if s == "swing/tet" else "h"),
                        key=lambda r: -r["h"])
            ref = refs[s]
            what = "time-step" if s == "swing/tet" else "mesh"
            out.append(f"* {s}: observed {what} order {ref['order']:.2f}; error vs the "
                       f"{ref['source']} reference {ref['value']:.5g}: "
                       + " → ".join(f"{r['error']:.2g}" for r in hs) + " for solver time "
                       + " → ".join(f"{r['total_s']:.2g} s" for r in hs)
                       + (f"; check: {ref['check_name']} {ref['check']:.5g}"
                          if "check" in ref else "")
                       + ("" if ref["order"] >= 0.8 else
                          " (order < 0.8: not yet asymptotic, the extrapolation is rough)") + ".")
    if "cook_linear/membrane" in refs:
        r = refs["cook_linear/membrane"]
        out.append(f"* Small-strain Cook check: membranes extrapolate to u_y/F = "
                   f"{r['per_unit_force']:.4g} against the literature {LITERATURE_COOK} "
                   f"({abs(r['per_unit_force'] / LITERATURE_COOK - 1):.2%} apart).")
    q = sorted(_by(rows, "cook/tet", "quadrature") +
               [r for r in _by(rows, "cook/tet", "h") if r["setting"] == 16],
               key=lambda r: (r["knob"] == "h", r["setting"]))
    if len(q) > 1:
        vals = [r["value"] for r in q]
        out.append(f"* Quadrature degree changes the Cook tet answer by at most "
                   f"{(max(vals) - min(vals)) / abs(np.mean(vals)):.1e} (P1: F is constant per "
                   f"cell, so any rule integrates Ψ exactly); solver times "
                   + ", ".join(f"{r['total_s']:.2f} s" for r in q) + ".")
    nr = sorted(_by(rows, "cook/tet", "newton_rtol"), key=lambda r: -r["setting"])
    errors = [r["error"] for r in nr if np.isfinite(r["error"])]
    if errors:
        floor = min(errors)
        enough = next((r for r in nr if np.isfinite(r["error"]) and r["error"] <= 1.01 * floor), None)
        if enough:
            out.append(f"* Newton rtol: the error reaches the discretisation floor "
                       f"{floor:.2g} at rtol = {enough['setting']:g} ({enough['iterations']} "
                       f"iterations, {enough['total_s']:.2f} s); tighter tolerances only cost "
                       "time. Against the default run on the same mesh (the solver's own "
                       "error): " + ", ".join(f"rtol {r['setting']:g} {r['algebraic_error']:.1e}"
                                              for r in nr) + ".")
    lr = sorted(_by(rows, "cook/tet", "linear_rtol"), key=lambda r: -r["setting"])
    if lr:
        out.append("* Linear-solver rtol (CG + BoomerAMG, inexact Newton): "
                   + "; ".join(f"{r['setting']:g}: {r['iterations']} iterations, "
                               f"{r['total_s']:.2f} s, error {r['error']:.2g}"
                               + ("" if r["converged"] else f" ({r['reason']})") for r in lr) + ".")
    for s in ("cook/tet", "cantilever/tet", "bicep/tet"):
        nm = _by(rows, s, "newton")
        base = [r for r in _by(rows, s, "h") if r["setting"] == {"cook/tet": KNOB_N,
                "cantilever/tet": KNOB_K, "bicep/tet": KNOB_BICEP_H}[s]]
        if nm:
            out.append(f"* Newton variants on {s}: "
                       + "; ".join(f"{_newton_name(r, s)}: {r['iterations']} iterations, "
                                   f"{r['total_s']:.2f} s" + ("" if r["converged"]
                                                              else f" ({r['reason']})")
                                   for r in base + nm) + ".")
    ms = [r for r in _by(rows, "cantilever/tet", "h") if r["setting"] == KNOB_K] + \
        _by(rows, "cantilever/tet", "model")
    if len(ms) > 1 and "cantilever/tet" in refs:
        vals = [r["value"] for r in ms if np.isfinite(r["value"])]
        out.append(f"* Models on the self-weight cantilever (k = {KNOB_K}, ν = 0, error vs the "
                   f"{refs['cantilever/tet']['source']}): "
                   + "; ".join(f"{r['setting'] if r['knob'] == 'model' else 'snh'} "
                               f"{r['error']:.3g} in {r['total_s']:.2f} s" for r in ms)
                   + f". The models differ by {(max(vals) - min(vals)) / np.mean(vals):.1e} "
                   "relative: at small strain and large rotation the mesh, not the model, "
                   "sets the error.")
    lk = {s: sorted(_by(rows, s, "nu"), key=lambda r: r["setting"])
          for s in ("locking/tet", "locking/membrane")}
    if lk["locking/tet"]:
        t, m = lk["locking/tet"], lk["locking/membrane"]
        out.append(f"* Locking: P1 tets (plane strain, n = 16) are {t[0]['error']:.1%} off at "
                   f"ν = {t[0]['setting']} and {t[-1]['error']:.1%} at ν = {t[-1]['setting']} "
                   f"(u_y {t[-1]['value'] / t[-1]['reference']:.2f}× the P2 reference): P1 locks "
                   "near incompressibility"
                   + (f"; plane-stress membranes stay at {m[-1]['error']:.1%}" if m else "") + ".")
    for series in PARETO_SERIES:
        runs = series_runs(rows, series)
        front = pareto([(r["total_s"], r["error"]) for r in runs])
        if runs:
            never = [f"{runs[i]['knob']}={runs[i]['setting']}" for i in range(len(runs))
                     if i not in front]
            out.append(f"* Pareto front ({series}): "
                       + ", ".join(f"{runs[i]['knob']}={runs[i]['setting']}" for i in front)
                       + ". Never worth it (another run is both faster and more accurate): "
                       + (", ".join(never) or "none") + ".")
    return out


def _newton_name(r, series):
    if r["knob"] != "newton":      # the default-settings run at the knob's mesh
        return "exact (scene default)" if series == "bicep/tet" else "adaptive (default)"
    return {False: "exact", True: "projected", "adaptive": "adaptive"}[r["setting"]]


def write_summary(path: Path, rows, refs, meta):
    path.write_text("\n".join(summary_lines(rows, refs, meta)) + "\n")
