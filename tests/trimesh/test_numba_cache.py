"""numba's on-disk cache is keyed on every source a kernel inlines (fem_skin.trimesh.numba_cache):
a constant changed in barycentric.py alone reaches the cached ray walk of raywalk.py (before, a
stale __pycache__ ran the old one: numba stamps a cached function with its own file only)."""
import ast
import json
import os
import shutil
import subprocess
import sys

from tests.support.paths import ROOT

# A walk that leaves its only triangle: it stops with barycentric.BOUNDARY, a constant compiled
# into raywalk's cached kernel. Prints that stop, the constant and the kernel's cache hits.
WALK = """
import json
import numpy as np
from fem_skin.trimesh import barycentric, raywalk
from fem_skin.trimesh.topology import face_neighbors
X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
F = np.array([[0, 1, 2]])
res = raywalk.walk(X, F, face_neighbors(F)[0], np.array([0]), np.full((1, 3), 1 / 3), [[5.0, 0.0, 0.0]])
hits = sum(raywalk._walk_all.stats.cache_hits.values())
print(json.dumps([int(res.stop[0]), barycentric.BOUNDARY, hits]))
"""


def _walk(copy):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_", "NUMBA_"))}
    env["PYTHONPATH"] = str(copy)
    r = subprocess.run([sys.executable, "-c", WALK], capture_output=True, text=True, cwd=copy, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_a_constant_changed_in_an_inlined_module_recompiles_the_cached_kernel(tmp_path):
    copy = tmp_path / "checkout"
    shutil.copytree(ROOT / "fem_skin", copy / "fem_skin", ignore=shutil.ignore_patterns("__pycache__"))
    assert _walk(copy) == [1, 1, 0]                 # compiled, and cached
    assert _walk(copy) == [1, 1, 1]                 # unchanged: from the cache
    bary = copy / "fem_skin" / "trimesh" / "barycentric.py"
    text = bary.read_text()
    assert text.count("\nBOUNDARY = 1\n") == 1
    stat = bary.stat()
    bary.write_text(text.replace("\nBOUNDARY = 1\n", "\nBOUNDARY = 7\n"))
    os.utime(bary, ns=(stat.st_atime_ns, stat.st_mtime_ns))   # mtime and size as before, too
    assert _walk(copy) == [7, 7, 0]                 # the new constant: recompiled
    assert _walk(copy) == [7, 7, 1]


def test_every_cached_kernel_module_keys_its_cache_on_its_sources():
    """Each fem_skin module with a cache=True kernel imports fem_skin.trimesh.numba_cache first."""
    found = []
    for path in sorted((ROOT / "fem_skin").rglob("*.py")):
        tree = ast.parse(path.read_text())
        cached = [n for n in ast.walk(tree) if isinstance(n, ast.keyword) and n.arg == "cache"
                  and isinstance(n.value, ast.Constant) and n.value.value is True]
        if not cached:
            continue
        found.append(path.name)
        first = min(n.lineno for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.ClassDef)))
        imports = [n.lineno for n in tree.body if isinstance(n, ast.Import)
                   and any(a.name == "fem_skin.trimesh.numba_cache" for a in n.names)]
        assert imports and imports[0] < first, path
    assert {"raywalk.py", "barycentric.py", "metric_kernels.py"} <= set(found)
