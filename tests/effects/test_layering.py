"""Bone → muscle → skin (studies/layering/study.py) on a small muscle: a slab contracting along x
(origin attached) while a capsule bone below rises 0.04 into it (gap 0.015); the skin slides on
the slab's exported surface. Checked independently of both layers' own metrics: no muscle vertex
inside the bone (winding numbers), every skin vertex on the muscle surface of its frame (closest
point on the exported triangles), and the skin slid along it (not glued to its start vertex)."""
import json

import pytest

pytest.importorskip("ipctk")

from studies.layering.study import layered  # noqa: E402
from tests.support.scenes import contraction, grid_mesh, snh  # noqa: E402

# A capsule below the slab (gap 0.015) rising 0.04 into it.
BONE = {"name": "bone", "capsule": {"length": 0.6, "radius": 0.05, "h": 0.02, "center": [0.4, 0.0, -0.065]},
        "motion": {"translation": ["0", "0", "0.04 * t"]}}
MUSCLE = {"name": "slab_muscle", "mesh": grid_mesh([8, 3, 3], size=[0.8, 0.24, 0.24], origin=[0.0, -0.12, 0.0]),
          "materials": [snh(1.0e4, 0.45)], "solver": {"max_iterations": 100}, "time": {"frames": 3},
          "effects": {"activation": contraction(0.3), "attachments": [{"where": "x[0] < 1e-9"}],
                      "contact": {"dhat": 0.01, "bones": [BONE]}}}


def test_skin_slides_on_a_muscle_pressed_by_a_bone(tmp_path, scene_file):
    scene = scene_file(MUSCLE, "slab_muscle")
    s = layered(tmp_path / "out", scene, progress=False)
    assert s["muscle_frames"] == 3 and s["skin_frames"] == 4
    for f in s["frames"]:
        assert f["penetration"] == 0.0                       # no muscle vertex inside the bone
        assert f["offset_max_edges"] < 0.15 and f["offset_mean_edges"] < 0.01
        assert f["skin_anchors"]["nan"] == 0
    last = s["frames"][-1]
    assert last["muscle_min_distance"] < 0.01                # the bone pressed on the muscle
    assert s["max_sliding_edges"] > 0.05                     # the skin slid over the muscle
    out = tmp_path / "out"
    for layer in ("muscle", "skin"):
        assert (out / layer / "stats.json").exists() and list((out / layer).glob("*.xdmf"))
    assert (out / "layering.png").stat().st_size > 0
    assert json.loads((out / "layering.json").read_text())["max_penetration"] == 0.0
