"""Plots and summary.md of the models study; every sentence of the summary is computed from
the tables (no hand-written conclusions)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from studies.common import pyplot

KINDS = ("tet", "membrane")


def _models(rows):
    return list(dict.fromkeys(r["model"] for r in rows))


def plot(out: Path, tables: dict):
    plt = pyplot()

    models = _models(tables["uniaxial"])
    colors = {m: plt.cm.tab10(i) for i, m in enumerate(models)}
    fig, axes = plt.subplots(2, 4, figsize=(17, 8), dpi=90)
    for row, kind in enumerate(KINDS):
        a_p, a_t, a_s, a_v = axes[row]
        for m in models:
            uni = sorted((r for r in tables["uniaxial"] if r["kind"] == kind and r["model"] == m
                          and 0.3 <= r["stretch"] <= 3.0), key=lambda r: r["stretch"])
            s = [r["stretch"] for r in uni]
            a_p.plot(s, [r["P11_closed_form"] for r in uni], "-", color=colors[m], lw=1.2, label=m)
            a_p.plot(s, [r["P11"] for r in uni], "o", color=colors[m], ms=3.5, mfc="none")
            a_t.plot(s, [r["lateral_stretch_closed_form"] for r in uni], "-", color=colors[m], lw=1.2)
            a_t.plot(s, [r["lateral_stretch"] for r in uni], "o", color=colors[m], ms=3.5, mfc="none")
            sh = [r for r in tables["shear"] if r["kind"] == kind and r["model"] == m]
            g = [0.0] + [r["gamma"] for r in sh]
            a_s.plot(g, [0.0] + [r["P12_closed_form"] for r in sh], "-", color=colors[m], lw=1.2)
            a_s.plot(g[1:], [r["P12"] for r in sh], "o", color=colors[m], ms=3.5, mfc="none")
            vol = sorted((r for r in tables["volume"] if r["kind"] == kind and r["model"] == m
                          and r["stretch"] == 1.5 and r["converged"]), key=lambda r: r["nu"])
            a_v.loglog([0.5 - r["nu"] for r in vol], [max(abs(r["J"] - 1), 1e-16) for r in vol],
                       "o-", color=colors[m], ms=3.5)
        unit = "area" if kind == "membrane" else "volume"
        a_p.set_ylabel(f"{kind}: P₁₁ / E"); a_p.set_xlabel("stretch λ")
        a_p.set_title("uniaxial: P₁₁ (lines closed form, circles FEM)", fontsize=9)
        a_t.set_ylabel("lateral stretch t"); a_t.set_xlabel("stretch λ")
        a_t.set_title("uniaxial: traction-free lateral stretch", fontsize=9)
        a_s.set_ylabel("P₁₂ / E"); a_s.set_xlabel("shear γ")
        a_s.set_title("simple shear F = I + γ e₁e₂ᵀ", fontsize=9)
        a_v.set_ylabel(f"|J − 1| ({unit} ratio) at λ = 1.5"); a_v.set_xlabel("0.5 − ν")
        a_v.set_title("volume preservation as ν → ½", fontsize=9)
        for a in axes[row]:
            a.grid(alpha=0.3, which="both")
        a_p.set_ylim(-1.5, 6)
    axes[0, 0].legend(fontsize=8, ncol=2)
    fig.suptitle("Constitutive models on the same homogeneous problems, E = 1, ν = 0.3 "
                 "(membranes: plane stress)", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "models.png")
    plt.close(fig)
    _plot_robustness(out, tables, models, colors)


def _plot_robustness(out, tables, models, colors):
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6), dpi=90)
    a_r, a_i, a_c = axes
    for m in models:
        for kind, ls in zip(KINDS, ("-", "--")):
            rot = [r for r in tables["rotation"] if r["kind"] == kind and r["model"] == m
                   and r["converged"]]
            a_r.semilogy([r["angle_deg"] for r in rot],
                         [max(abs(r["energy_above_rest"]), 1e-17) for r in rot], "o" + ls,
                         color=colors[m], ms=3, label=m if kind == "tet" else None)
    a_r.set_xlabel("rigid rotation of the end faces θ [°]")
    a_r.set_ylabel("|energy above rest| / (E · volume)  (floor 1e-17)")
    a_r.set_title("large rotation, no strain (solid: tets, dashed: membranes)", fontsize=9)
    a_r.legend(fontsize=7, ncol=2)
    outcomes = (("recovered", "tab:green"), ("inverted", "tab:red"), ("collapsed", "tab:purple"),
                ("stressed", "tab:orange"), ("failed", "black"), ("refused", "tab:gray"))
    labels, x = [], 0
    for kind in KINDS:
        for m in models:
            rows = [r for r in tables["inversion"] if r["kind"] == kind and r["model"] == m]
            bottom = 0
            for name, col in outcomes:
                n = sum(r["outcome"] == name for r in rows)
                a_i.bar(x, n, bottom=bottom, color=col, label=name if x == 0 else None)
                bottom += n
            labels.append(f"{m} ({kind[0]})")
            x += 1
    a_i.set_xticks(range(len(labels)))
    a_i.set_xticklabels(labels, rotation=70, fontsize=7)
    a_i.set_ylabel("random inverted elements")
    a_i.set_title("inversion: outcome per model (t: tet, m: membrane)", fontsize=9)
    a_i.legend(fontsize=7)
    problems = list(dict.fromkeys(c["problem"] for c in tables["cost"]))
    w = 0.8 / len(models)
    for j, m in enumerate(models):
        vals = [np.mean([c["mean_iterations"] for c in tables["cost"]
                         if c["model"] == m and c["problem"] == pr]) for pr in problems]
        a_c.bar(np.arange(len(problems)) + j * w, vals, w, color=colors[m], label=m)
    a_c.set_xticks(np.arange(len(problems)) + 0.4 - w / 2)
    a_c.set_xticklabels(problems)
    a_c.set_ylabel("mean Newton iterations per solve (tets and membranes)")
    a_c.set_title("Newton iterations per model and problem", fontsize=9)
    a_c.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "models_robustness.png")
    plt.close(fig)


def _g(v):
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def summary_lines(tables, f, meta) -> list[str]:
    models = _models(tables["uniaxial"])
    L = [f"# Models study ({meta['date']}, {meta['machine']}, {meta['ranks']} rank(s), "
         f"{meta['wall_s']:.0f} s)", "",
         f"E = {meta['E']}, ν = {meta['nu']}; biphasic: {meta['biphasic']} (C2 ramp, SNH base). "
         "Energies per unit rest volume (area) above Ψ(I). Homogeneous problems: P1 is exact, so "
         "a gap to the closed form is the solver's.", ""]
    L += ["## Uniaxial stretch / compression (λ 0.1–3)", "",
          "| element | model | max rel. error of P₁₁ vs closed form | J at λ = 0.1 | P₁₁ at λ = 0.1 | first failure |",
          "|---|---|---|---|---|---|"]
    for k in KINDS:
        for m in models:
            key = f"{k}/{m}"
            c = f["compression_10pct"].get(key)
            fail = f["uniaxial_failures"].get(key)
            L.append(f"| {k} | {m} | {_g(f['uniaxial_max_rel_error'][key])} | "
                     f"{_g(c['J']) if c else '—'} | {_g(c['P11']) if c else '—'} | "
                     f"{'λ = %g (%s)' % (fail['stretch'], fail['reason']) if fail else 'none'} |")
    if f["no_closed_form"]:
        L += ["", "No traction-free lateral stretch exists (closed form undefined) at: "
              + ", ".join(f["no_closed_form"]) + "."]
    L += ["", "## Volume preservation, J at λ = 1.5", "",
          "| element | model | " + " | ".join(f"ν = {nu}" for nu in sorted({r['nu'] for r in tables['volume']})) + " |",
          "|---|---|" + "---|" * len({r['nu'] for r in tables['volume']})]
    nus = sorted({r["nu"] for r in tables["volume"]})
    for k in KINDS:
        for m in models:
            vals = []
            for nu in nus:
                r = [r for r in tables["volume"] if r["kind"] == k and r["model"] == m
                     and r["nu"] == nu and r["stretch"] == 1.5]
                vals.append(_g(r[0]["J"]) if r and r[0]["converged"] else "fails")
            L.append(f"| {k} | {m} | " + " | ".join(vals) + " |")
    L += ["", "## Inversion (random inverted single elements)", "",
          "| element | model | recovered | stays inverted | collapsed (J ≈ 0) | other stressed "
          "equilibrium | solve failed | refused | median / max iterations |",
          "|---|---|---|---|---|---|---|---|---|"]
    for k in KINDS:
        for m in models:
            c = f["inversion"].get(f"{k}/{m}")
            if c:
                L.append(f"| {k} | {m} | {c['recovered']} | {c['inverted']} | {c['collapsed']} | "
                         f"{c['stressed']} | {c['failed']} | {c['refused']} | "
                         f"{_g(c['median_iterations'])} / {c['max_iterations']} |")
    L += ["", "## Cost: Newton iterations and time per model per problem", "",
          "| problem | element | " + " | ".join(models) + " |", "|---|---|" + "---|" * len(models)]
    for pr in dict.fromkeys(c["problem"] for c in tables["cost"]):
        for k in KINDS:
            cells = []
            for m in models:
                c = [c for c in tables["cost"] if c["problem"] == pr and c["kind"] == k
                     and c["model"] == m]
                cells.append(f"{c[0]['mean_iterations']:.1f} it, {c[0]['time_s']:.2f} s"
                             if c else "—")
            L.append(f"| {pr} | {k} | " + " | ".join(cells) + " |")
    L += ["", "## Conclusions (computed from the tables above)", ""] + conclusion_sentences(f, models)
    return L


def conclusion_sentences(f, models) -> list[str]:
    out = []
    volJ = f["volume_J_at_1.5_nu_0.4999"]
    keeps = [k for k, J in volJ.items() if k.startswith("tet") and abs(J - 1) < 1e-3]
    loses = {k: J for k, J in volJ.items() if k.startswith("tet") and abs(J - 1) >= 1e-3}
    out.append(f"* Volume at ν = 0.4999, λ = 1.5 (tets): |J − 1| < 1e-3 for "
               f"{', '.join(k.split('/')[1] for k in keeps) or 'no model'}; "
               + ", ".join(f"{k.split('/')[1]} J = {J:.3f}" for k, J in loses.items())
               + " (these do not converge to J = 1 as ν → ½; ARAP has no volume term at all).")
    inv = f["inversion"]
    for kind in KINDS:
        part = {k.split("/")[1]: c for k, c in inv.items() if k.startswith(kind)}
        n = {m: sum(c[o] for o in ("recovered", "inverted", "collapsed", "stressed", "failed",
                                   "refused")) for m, c in part.items()}
        best = sorted(part, key=lambda m: -part[m]["recovered"] / max(n[m], 1))
        out.append(f"* Inversion ({kind}), share recovered: "
                   + ", ".join(f"{m} {part[m]['recovered'] / max(n[m], 1):.1%}" for m in best)
                   + "; " + "; ".join(f"{o}: " + ", ".join(f"{m} {part[m][o]}" for m in best
                                                            if part[m][o])
                                      for o in ("inverted", "collapsed", "stressed", "failed",
                                                "refused")
                                      if any(part[m][o] for m in best)) + ".")
    if f.get("inversion_failures"):
        out.append("* Failed inversion solves, by reason: " + ", ".join(
            f"{k} × {n}" for k, n in f["inversion_failures"].items()) + ".")
    rot = f["rotation_max_energy_above_rest"]
    worst = max(rot.values()) if rot else np.nan
    out.append(f"* Rotation invariance: the largest |energy above rest| of a rigidly turned bar "
               f"(up to 180°) over all models and both element kinds is {worst:.1e} E·volume.")
    err = {k: v for k, v in f["uniaxial_max_rel_error"].items() if np.isfinite(v)}
    if err:
        k, v = max(err.items(), key=lambda kv: kv[1])
        out.append(f"* Uniaxial P₁₁ matches each closed form to {v:.1e} (worst: {k}) wherever "
                   "the solve converged to a homogeneous state and a traction-free state exists.")
    nonh = f.get("non_homogeneous", {})
    if nonh:
        out.append("* Non-homogeneous equilibria (the mesh found a state below the homogeneous "
                   "closed form, so the closed form is not the minimiser there): "
                   + ", ".join(f"{k} energy {v['energy_above_rest']:.4g} < "
                               f"{v['homogeneous_closed_form']:.4g}" for k, v in nonh.items())
                   + ".")
    comp = f["compression_10pct"]
    if comp:
        desc = ", ".join(f"{k} J = {c['J']:.3f}" for k, c in comp.items() if k.startswith("tet"))
        out.append(f"* Compression to 10 % (tets): {desc}.")
    return out


def write_summary(path: Path, tables, findings, meta):
    path.write_text("\n".join(summary_lines(tables, findings, meta)) + "\n")
