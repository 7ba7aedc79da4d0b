"""The scene keys that name a USD prim, checked when the scene is read (no ``pxr`` here: a scene is
checked before anything is opened)::

    usd = "anim.usd"            # a USD file (.usd, .usda, .usdc, .usdz), relative to the scene
    prim = "/Character/body"    # the prim: a UsdGeom.Mesh (skin, kinematic surface) or TetMesh
    frames = [1001, 1036]       # kinematic surfaces: every integer time code first … last
    rest = 1000                 # the rest pose: a time code, or the name of a point primvar
                                #   ("rest", Houdini's; "__Pref", Maya's); default: see the readers
"""
from __future__ import annotations

import math

from fem_skin.config.schema import SceneError

USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
# frames = [first, last] may span at most this many time codes (a typo such as 1e9 is refused).
MAX_TIME_CODES = 100_000


def check_usd_keys(table: dict, where: str, file: str, resolve) -> None:
    """``table`` holds ``usd``: the file exists and has a USD extension, ``prim`` is given, and
    ``frames`` / ``rest`` are well formed. Errors name the scene file and the dotted key."""
    path = resolve(table["usd"]) if isinstance(table.get("usd"), str) else None
    if path is None:
        raise SceneError(f"{file}: key '{where}.usd' must be a file name, got {table.get('usd')!r}")
    if path.suffix.lower() not in USD_EXTENSIONS:
        raise SceneError(f"{file}: key '{where}.usd': {path.name} is not a USD file "
                         f"(extensions {', '.join(USD_EXTENSIONS)})")
    if not path.is_file():
        raise SceneError(f"{file}: key '{where}.usd': {path} does not exist")
    if not isinstance(table.get("prim"), str):
        raise SceneError(f"{file}: key '{where}.prim' is required with '{where}.usd' (a prim path "
                         f"such as \"/Character/body\"), got {table.get('prim')!r}")
    if not table["prim"].startswith("/"):
        raise SceneError(f"{file}: key '{where}.prim': {table['prim']!r} is not an absolute prim path "
                         f"(it starts with '/')")
    if "frames" in table:
        first_last(table["frames"], f"{where}.frames", file)
    rest = table.get("rest")
    if rest is not None and (isinstance(rest, bool) or not isinstance(rest, (int, float, str))
                             or isinstance(rest, float) and not math.isfinite(rest)
                             or isinstance(rest, str) and not rest):
        raise SceneError(f"{file}: key '{where}.rest' must be a time code (a number) or the name "
                         f"of a point primvar (a string), got {rest!r}")


def first_last(v, where: str, file: str) -> tuple[float, float]:
    if (not isinstance(v, list) or len(v) != 2
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                   for x in v)):
        raise SceneError(f"{file}: key '{where}' must be [first, last] time codes, got {v!r}")
    first, last = float(v[0]), float(v[1])
    if last < first:
        raise SceneError(f"{file}: key '{where}': last {v[1]} is before first {v[0]}")
    if last - first >= MAX_TIME_CODES:
        raise SceneError(f"{file}: key '{where}': {v} spans more than {MAX_TIME_CODES} time codes")
    return first, last


def time_codes(first: float, last: float) -> list[float]:
    """Every integer step from ``first`` to ``last``: the frames of an animation."""
    return [first + k for k in range(int(math.floor(last - first + 1e-9)) + 1)]
