"""Which code made a run: the git commit of the checkout fem_skin runs from (``-dirty`` when
tracked files differ from it), recorded in stats.json and in an export's metadata. Outside a git
checkout: the commit ``git archive`` wrote into ``COMMIT`` beside this file (its
``export-subst`` attribute, .gitattributes), else None."""
from __future__ import annotations

import functools
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@functools.lru_cache(maxsize=1)
def code_commit() -> str | None:
    def git(*args):
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                              timeout=30)
    try:
        head = git("rev-parse", "HEAD")
        if head.returncode != 0:
            return _archived_commit()
        dirty = git("status", "--porcelain", "--untracked-files=no").stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return _archived_commit()
    return head.stdout.strip() + ("-dirty" if dirty else "")


def _archived_commit(path: Path = Path(__file__).with_name("COMMIT")) -> str | None:
    """The commit of a ``git archive`` (a checkout's COMMIT holds the unexpanded placeholder)."""
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return text if re.fullmatch(r"[0-9a-f]{40}", text) else None
