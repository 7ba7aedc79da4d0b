"""Run bad-input sweep cases through the command line in this process (``python -m
tests.support.fuzz_runner OUT.jsonl [quick|all|N]``): each case gets a sandbox folder with its
scene and files and an empty working folder; one JSON line per case records the exit code, stderr,
an exception escaping ``main`` and what changed in the sandbox outside --out. The line saying a
case started is written first, so a case that kills the process (a native crash) is known."""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import sys
import tempfile
import traceback
from pathlib import Path

from tests.support import fuzz


def _snapshot(root: Path, skip: Path) -> dict:
    out = {}
    for dirpath, dirs, files in os.walk(root):
        if Path(dirpath) == skip or skip in Path(dirpath).parents:
            continue
        for f in files:
            p = Path(dirpath) / f
            out[str(p.relative_to(root))] = p.stat().st_mtime_ns, p.stat().st_size
    return out


def run_case(case: fuzz.Case, root: Path) -> dict:
    from fem_skin.cli import main
    box = Path(tempfile.mkdtemp(prefix="case-", dir=root))
    for name, data in case.files.items():
        if data is None:
            (box / name).mkdir()
        else:
            (box / name).write_bytes(data)
    scene = box / "scene.toml"
    scene.write_text(fuzz.to_toml(case.scene))
    work = box / "cwd"
    work.mkdir()
    out = box / "out"
    before = _snapshot(box, out)
    err, exc, code = io.StringIO(), None, None
    cwd = os.getcwd()
    os.chdir(work)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(scene), "--out", str(out), "--quiet"])
    except BaseException:           # noqa: BLE001 - what escapes main is the finding
        exc = traceback.format_exc()
    finally:
        os.chdir(cwd)
    after = _snapshot(box, out)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    escaped = sorted(str(p) for p in Path("/tmp").glob("fem-skin-fuzz-escape*"))
    result = {"id": case.id, "code": code, "stderr": err.getvalue(), "exception": exc,
              "changed": changed + escaped, "scene": str(scene), "key": case.key}
    shutil.rmtree(box, ignore_errors=True)
    return result


def select(which: str) -> list:
    if which == "all":
        return fuzz.cases()
    if which.isdigit():
        return fuzz.cases() + fuzz.extra_cases(int(which), seed=int(os.environ.get("FUZZ_SEED", "0")))
    return fuzz.cases()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    path, which = Path(argv[0]), (argv[1] if len(argv) > 1 else "all")
    skip = set(argv[2].split(",")) if len(argv) > 2 and argv[2] else set()
    root = Path(tempfile.mkdtemp(prefix="fem-skin-sweep-"))
    with open(path, "a") as fh:
        for case in select(which):
            if case.id in skip:
                continue
            fh.write(json.dumps({"start": case.id}) + "\n")
            fh.flush()
            fh.write(json.dumps(run_case(case, root)) + "\n")
            fh.flush()
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
