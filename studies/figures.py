"""Copy the README's figures from one ``make figures`` run into docs/ and stamp them.

    python -m studies.figures OUT      # OUT: the folder ``make figures`` wrote (out/figures)

Every image the README shows comes from a study, bench or demo output under OUT; this copies
each one that exists to its docs/ name (and each study's summary table to docs/summaries/) and
writes docs/figures.md (and OUT/figures.md) with the
date, the machine, the git commit and the command that made it, so a figure in the README is
never older than the numbers beside it without saying so.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from studies.common import ROOT, machine
from studies.registry import STUDIES

# docs name → the output under OUT that ``make figures`` writes it to; the output's folder names
# the command that made it (``command``).
FIGURES = {
    "models.png": "models/models.png",
    "models_robustness.png": "models/models_robustness.png",
    "accuracy.png": "accuracy/accuracy.png",
    "accuracy_locking.png": "accuracy/accuracy_locking.png",
    "muscle_contraction.png": "contraction/contraction.png",
    "muscle_fibers_bipennate.png": "fiber_fields/bipennate_fibers.png",
    "anchors.png": "anchors/anchors.png",
    "contact.png": "contact/contact.png",
    "contact_render.png": "contact/contact_render.png",
    "layering.png": "layering/layering.png",
    "bench_solvers.png": "bench/bench.png",
    "skin_raywalk_vs_projection.png": "demo/anchor_metrics.png",
    "skin_side_by_side_worst.png": "demo/side_by_side_worst.png",
}
# The tables the README quotes, copied beside the figures (docs/summaries/), so every number in it
# can be traced to the run that printed it.
SUMMARIES = {
    "models.md": "models/summary.md",
    "accuracy.md": "accuracy/summary.md",
    "contraction.md": "contraction/summary.md",
    "anchors.md": "anchors/summary.md",
    "demo.md": "demo/report.md",
}


def command(source: str) -> str:
    """The ``make figures`` command that writes `source` (a path under OUT): its folder is a
    study's name, ``bench`` or ``demo``."""
    folder = Path(source).parts[0]
    return f"fem-skin study {folder}" if folder in STUDIES else f"fem-skin {folder}"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _relink(text: str, folder: Path) -> str:
    """A summary's image links made to work from docs/summaries/: an image published to docs/
    points there, any other names the run folder it stays in (the link would be broken)."""
    published = {str(Path(src)): name for name, src in FIGURES.items()}

    def link(m):
        alt, target = m.group(1), m.group(2)
        name = published.get(str(folder / target))
        if name is not None:
            return f"![{alt}](../{name})"
        return f"*({alt}: `{folder / target}` in the `make figures` output, not published)*"
    return re.sub(r"!\[([^\]]*)\]\(([^)\s]+)\)", link, text)


def publish(out: Path, docs: Path = ROOT / "docs") -> list[str]:
    stamp = f"{time.strftime('%Y-%m-%d')}, {machine()}, commit {_commit()}"
    lines = ["# Figures", "", "Copied from the outputs of `make figures` by "
             f"`python -m studies.figures` on {stamp}.", "",
             "| docs file | from | command |", "|---|---|---|"]
    missing = []
    docs.mkdir(exist_ok=True)
    (docs / "summaries").mkdir(exist_ok=True)
    for name, source in [*FIGURES.items(), *((f"summaries/{k}", v) for k, v in SUMMARIES.items())]:
        src = out / source
        if not src.exists():
            missing.append(source)
            continue
        if name.startswith("summaries/"):
            (docs / name).write_text(_relink(src.read_text(), Path(source).parent))
        else:
            shutil.copyfile(src, docs / name)
        lines.append(f"| `docs/{name}` | `{source}` | `{command(source)}` |")
    if missing:
        lines += ["", "Not produced by this run (left as they were): "
                  + ", ".join(f"`{m}`" for m in missing) + "."]
    text = "\n".join(lines) + "\n"
    (docs / "figures.md").write_text(text)
    (out / "figures.md").write_text(text)
    return missing


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python -m studies.figures OUT")
    missing = publish(Path(sys.argv[1]))
    print(f"docs/figures.md written; {len(FIGURES) + len(SUMMARIES) - len(missing)} files copied"
          + (f", missing: {', '.join(missing)}" if missing else ""))
