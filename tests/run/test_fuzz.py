"""The bad-input sweep (issue 17): 434 malformed scenes, each a valid scene with one mutation
that makes it nonsense (tests/support/fuzz.py), run through the command line, every one ends
clean: exit 2 with one error line naming the scene file and the mutated key, no traceback, no
native crash, nothing touched outside --out, never exit 0. The cases run in one child process
(tests/support/fuzz_runner.py) so that a native crash ends a case, not the test session; a few run
as their own command-line processes for the exit status an operating system sees. ``make fuzz``
adds random pairs of mutations."""
import json
import os
import subprocess
import sys

import pytest

from tests.support import fuzz
from tests.support.paths import ROOT


def _env():
    return {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}


def run_sweep(tmp_path, which="all") -> list[dict]:
    """Every case's result; a case that kills the child is recorded as such and the child is
    started again after it."""
    log = tmp_path / "sweep.jsonl"
    done, crashed = {}, {}
    for _ in range(50):
        skip = ",".join([*done, *crashed])
        r = subprocess.run([sys.executable, "-m", "tests.support.fuzz_runner", str(log), which, skip],
                           capture_output=True, text=True, timeout=1800, cwd=ROOT, env=_env())
        started = None
        for line in log.read_text().splitlines():
            rec = json.loads(line)
            if "start" in rec:
                started = rec["start"]
            else:
                done[rec["id"]] = rec
                started = None
        if r.returncode == 0:
            break
        if started is None:
            pytest.fail(f"the sweep runner failed outside a case: {r.stderr[-2000:]}")
        crashed[started] = {"id": started, "code": r.returncode, "stderr": r.stderr[-500:],
                            "exception": f"the process died (status {r.returncode})",
                            "changed": [], "scene": "", "key": ""}
    return [*done.values(), *crashed.values()]


# ``make fuzz``: this many random pairs of mutations on top (FUZZ_SEED picks them)
PAIRS = int(os.environ.get("FEM_SKIN_FUZZ_PAIRS", "0"))


def test_every_malformed_scene_ends_with_exit_2_and_one_line_naming_file_and_key(tmp_path):
    results = run_sweep(tmp_path, str(PAIRS) if PAIRS else "all")
    assert len(results) == len(fuzz.cases()) + PAIRS and len(fuzz.cases()) >= 300
    bad = {r["id"]: fuzz.problems(r) for r in results if fuzz.problems(r)}
    assert not bad, json.dumps(bad, indent=1, ensure_ascii=False)[:6000]
    # the sweep reaches every stage: reading, the mesh, building the effects, running
    stages = {"mesh.file=\"dup.msh\"": "duplicates", "where=\"sqrt(x[0] - 0.5) < 1\"": "nan at",
              "displacement[2]=\"sqrt(x[0] - 0.5)": "nan at", "displacement[2]=\"exp(1e6": "overflow"}
    for needle, said in stages.items():
        hits = [r for r in results if needle in r["id"] and not r["id"].startswith("pair")]
        assert hits and all(said in r["stderr"] for r in hits), (needle, hits)


@pytest.mark.parametrize("case_id", ["box:mesh.file=\"dup.msh\"#8", "box:name=\"../escape\"#0",
                                     "box:effects.attachments[0].where=\"0/0\"#7",
                                     "soft:effects.constraints[0].displacement[2]=\"exp(1e6 * (t - 0.7) * x#8"])
def test_a_few_cases_as_their_own_processes(tmp_path, case_id):
    case = next(c for c in fuzz.cases() if c.id == case_id)
    for name, data in case.files.items():
        (tmp_path / name).write_bytes(data)
    scene = tmp_path / "scene.toml"
    scene.write_text(fuzz.to_toml(case.scene))
    r = subprocess.run([sys.executable, "-m", "fem_skin", "run", str(scene), "--out", str(tmp_path / "out"),
                        "--quiet"], capture_output=True, text=True, timeout=600, cwd=tmp_path, env=_env())
    result = {"code": r.returncode, "stderr": r.stderr, "changed": [], "scene": str(scene), "key": case.key}
    assert not fuzz.problems(result), (r.returncode, r.stderr)
