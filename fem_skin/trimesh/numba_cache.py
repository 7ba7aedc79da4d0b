"""numba's on-disk cache (``cache=True``) for fem_skin's kernels, keyed on every source they may
inline.

numba stamps a cached function with its own file's mtime and size only. A kernel compiles in the
kernels and the module-level constants it calls from other modules (``raywalk._walk_all`` holds
``barycentric``'s steps, tolerances and stop codes), so after a change to ``barycentric.py``
alone the cached walk still ran the old code and constants from ``__pycache__``.

Importing this module makes numba stamp each cached function of a fem_skin file with the sha256 of
that file's source and of every fem_skin module it imports, followed through their imports
(``sources_stamp``): a change to any of them, its mtime aside, recompiles the function, and an
unchanged checkout keeps its cache (a fresh ``git checkout`` that only touched mtimes too). Every
fem_skin module that uses ``cache=True`` imports it before its first decorator (checked by
tests/trimesh/test_numba_cache.py). It adds locators ahead of numba's own that claim fem_skin's
files only, the ones numba would use otherwise (``NUMBA_CACHE_DIR``, the in-tree
``__pycache__``, the user-wide cache), with the same folders and only the stamp changed.
"""
from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

from numba.core import caching

PACKAGE = Path(__file__).resolve().parents[1]          # the fem_skin folder
ROOT = PACKAGE.parent


def _module_file(name: str) -> Path | None:
    """The file of fem_skin module ``name`` (a module or a package), None outside fem_skin."""
    if name != "fem_skin" and not name.startswith("fem_skin."):
        return None
    base = ROOT.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imports(path: Path) -> set[Path]:
    """The fem_skin files that ``path`` imports (``from fem_skin.a import b`` names a.py, and b.py
    where b is a module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
        else:
            continue
        out.update(p for p in map(_module_file, names) if p is not None)
    return out


@functools.lru_cache(maxsize=None)
def sources_stamp(py_file: str) -> str:
    """sha256 of the sources of ``py_file`` and of the fem_skin modules it imports, transitively."""
    seen, todo = set(), [Path(py_file).resolve()]
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo.extend(_imports(path))
    digest = hashlib.sha256()
    for path in sorted(seen):
        digest.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


class _SourcesStamped:
    """A numba cache locator for fem_skin's files whose stamp is ``sources_stamp``."""

    def get_source_stamp(self):
        return sources_stamp(self._py_file)

    @classmethod
    def from_function(cls, py_func, py_file):
        if not Path(py_file).resolve().is_relative_to(PACKAGE):
            return None
        return super().from_function(py_func, py_file)


LOCATORS = [type(f"SourcesStamped{base.__name__}", (_SourcesStamped, base), {})
            for base in (caching._UserProvidedCacheLocator, caching._InTreeCacheLocator,
                         caching._UserWideCacheLocator)]

if not any(issubclass(c, _SourcesStamped) for c in caching.CacheImpl._locator_classes):
    caching.CacheImpl._locator_classes[:0] = LOCATORS
