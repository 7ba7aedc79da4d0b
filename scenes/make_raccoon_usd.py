"""Write the procedural raccoon limb (meshes/procedural.py ``raccoon_limb``) as an animated USD mesh,
the input that scenes/raccoon_usd.toml runs, the way a TD's animation arrives:

    python scenes/make_raccoon_usd.py                       # scenes/raccoon_limb.usd, 36 frames
    python scenes/make_raccoon_usd.py --out anim.usda --set nframes=12 --set n_triangles=4000

``/Raccoon/body`` is a ``UsdGeom.Mesh`` whose points are time-sampled at time codes 1001, 1002, …
(one per generator frame, 24 per second; metres, Z up), with GeomSubsets ``torso`` and ``leg``
(the generator's body segments). Points are USD's float32: the run reads back the generator's
positions rounded to float32.
"""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:            # run as a script from anywhere in the checkout
    sys.path.insert(0, str(HERE.parent))

# The raccoon of scenes/raccoon.toml.
PARAMS = {"n_triangles": 19000, "nframes": 36, "bend_deg": 160.0, "kicks": 2, "speed": 4.0, "spin_deg": 2.5}
FIRST_TIME_CODE = 1001.0
TIME_CODES_PER_SECOND = 24.0


def write_raccoon_usd(path, first: float = FIRST_TIME_CODE, **params) -> Path:
    """``raccoon_limb(**PARAMS, **params)`` as /Raccoon/body in ``path``; returns the path."""
    from pxr import UsdGeom, Vt
    from fem_skin.usd import write
    from meshes.procedural import raccoon_limb
    s = raccoon_limb(**{**PARAMS, **params})
    path = Path(path)
    stage, root = write.new_stage(path, "Raccoon", 1.0, "Z", TIME_CODES_PER_SECOND, first,
                                  first + s.nframes - 1)
    mesh = write.define_mesh(stage, "/Raccoon/body", np.full(len(s.faces), 3), s.faces.ravel())
    for k in range(s.nframes):
        write.set_points(mesh, s.frames[k], first + k)
    for tag, name in enumerate(("torso", "leg")):
        UsdGeom.Subset.CreateGeomSubset(mesh, name, UsdGeom.Tokens.face,
                                        Vt.IntArray.FromNumpy(np.flatnonzero(s.labels == tag).astype(np.int32)),
                                        "regions", UsdGeom.Tokens.partition)
    stage.GetRootLayer().Save()
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(HERE / "raccoon_limb.usd"), help="the USD file to write")
    ap.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE",
                    help=f"a raccoon_limb parameter ({', '.join(PARAMS)})")
    args = ap.parse_args(argv)
    params = {}
    for item in args.set:
        key, _, val = item.partition("=")
        if key not in PARAMS or not val:
            ap.error(f"--set {item!r}: parameters are {', '.join(PARAMS)}")
        params[key] = tomllib.loads(f"v = {val}")["v"]
    print(write_raccoon_usd(args.out, **params))
    return 0


if __name__ == "__main__":
    sys.exit(main())
