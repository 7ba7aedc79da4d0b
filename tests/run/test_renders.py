"""Scene renders: coloured by the scene's ``png_field`` on one colour range for the whole run (the
same after a resume), exact colours at a fixed range, bad keys stop before any work."""
import json

import h5py
import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest

from fem_skin.io.png import FIELD_AMBIENT, render_png
from fem_skin.io.png import FIELDS
from fem_skin.run.scene import PNG_FIELDS, SceneError, load_scene
from fem_skin.run.simulation import Simulation
from tests.support.scenes import roller_stretch


def _range(png):
    """The field, colour range and rendered frames a render records in its PNG metadata."""
    from PIL import Image
    with Image.open(png) as im:
        return json.loads(im.text["Description"])


def _stretch(scene_file, output, frames=3):
    return scene_file({"effects": {"attachments": roller_stretch("0.3 * t")}, "time": {"frames": frames},
                       "output": output})


def test_every_scene_png_field_has_a_source_and_a_label():
    assert set(FIELDS) == set(PNG_FIELDS)
    assert all("[" in label for _, _, label in FIELDS.values())       # units on every colour bar


@pytest.mark.parametrize("output, key", [({"png_field": "stress"}, "output.png_field"),
                                         ({"png_range": [1.0, 0.5]}, "output.png_range")])
def test_bad_png_keys_are_scene_errors_naming_the_key(scene_file, output, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        load_scene(_stretch(scene_file, output))


def test_png_field_the_scene_lacks_stops_before_the_first_frame(scene_file, tmp_path):
    sim = Simulation(_stretch(scene_file, {"png_field": "activation"}))
    with pytest.raises(SceneError, match=r"output\.png_field.*effects\.activation"):
        sim.run(tmp_path / "out", progress=False)
    assert not (tmp_path / "out" / "stats.json").exists()


def test_homogeneous_stretch_colour_range_is_the_runs_J_min_max(scene_file, tmp_path):
    """Roller cube stretched to s = 1.3 in 3 frames: J = s t² in every cell, so the one colour bar
    of the run spans J of the first rendered frame to J of the last (read back from the XDMF)."""
    out = tmp_path / "out"
    Simulation(_stretch(scene_file, {"png_field": "J", "png_frames": [0, -1, 7]})).run(out, progress=False)
    rng = _range(out / "scene_frame0002.png")
    assert rng["frames"] == [0, 2]
    with h5py.File(out / "frames" / "0000.h5") as a, h5py.File(out / "frames" / "0002.h5") as b:
        J0, J2 = a["J"][()], b["J"][()]
        u2 = b["displacement"][()]
    assert np.ptp(J0) < 1e-10 and np.ptp(J2) < 1e-10           # homogeneous
    with h5py.File(out / "scene.h5") as m:
        X = m["geometry"][()]
    t = 1 + u2[X[:, 1] > 1 - 1e-9, 1].mean()
    assert J2.mean() == pytest.approx(1.3 * t * t, rel=1e-10)
    assert rng["range"] == pytest.approx([J0.min(), J2.max()], rel=1e-12)
    assert (out / "scene_frame0000.png").exists() and (out / "scene_frame0002.png").exists()
    assert not (out / "scene_frame0001.png").exists()      # frame 7 is past the run: not wrapped


def test_a_resumed_run_renders_on_the_same_range_as_a_straight_run(scene_file, tmp_path):
    scene = _stretch(scene_file, {"png_field": "displacement", "png_frames": [0, 1, -1]}, frames=4)
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    Simulation(scene).run(straight, progress=False)

    def stop_after_1(res):
        if res.frame == 1:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        Simulation(scene).run(cut, progress=False, on_frame=stop_after_1)
    assert not list(cut.glob("*.png"))                 # nothing drawn before the run ends
    assert len(list((cut / "checkpoint" / "png").glob("*.npz"))) == 2      # frames 0 and 1 kept
    Simulation(scene).run(cut, progress=False, resume=True)
    a, b = _range(straight / "scene_frame0003.png"), _range(cut / "scene_frame0003.png")
    assert b["frames"] == a["frames"] == [0, 1, 3]
    assert not (cut / "checkpoint").exists()            # a completed run keeps no frames
    assert b["range"] == pytest.approx(a["range"], rel=1e-9)
    with h5py.File(straight / "frames" / "0003.h5") as last:         # |u| is largest at the end
        assert a["range"] == pytest.approx([0.0, np.linalg.norm(last["displacement"][()], axis=1).max()],
                                           rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("value", [0.5, 1.5])
def test_a_flat_face_seen_from_above_has_the_colour_bar_colour_of_its_value(tmp_path, value):
    """A unit square at z = 0 seen from straight above, constant value on the fixed range [0, 2]:
    its pixels are viridis((v − lo)/(hi − lo)) times the Lambert shade of a +z face."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    p = tmp_path / "flat.png"
    render_png(p, pts, tris, "flat", face_color=np.full(2, value), color_range=(0.0, 2.0),
               view=(90.0, -90.0), label="v [-]")
    img = (mpimg.imread(p)[..., :3] * 255).round().astype(int).reshape(-1, 3)
    colourful = img[np.ptp(img, axis=1) > 30]          # leave out white, greys, black text
    cols, counts = np.unique(colourful, axis=0, return_counts=True)
    shade = FIELD_AMBIENT + (1 - FIELD_AMBIENT) * 0.86      # |n·l| of a ±z face
    want = np.array(plt.cm.viridis(value / 2.0)[:3]) * shade * 255
    assert np.abs(cols[np.argmax(counts)] - want).max() <= 2
