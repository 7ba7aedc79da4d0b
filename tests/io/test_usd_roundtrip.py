"""The raccoon through USD and back (scenes/make_raccoon_usd.py, scenes/raccoon_usd.toml): the limb
written to USD (float32 points) and read back drives a run whose energies equal the procedural
run's to float32 rounding, and equal to 1e-12 those of a procedural run whose points were rounded
to float32 first; what differs is the rounding, nothing else. Small runs (600 triangles, 4 frames)."""
import runpy
import shutil

import numpy as np
import pytest

pytest.importorskip("pxr")

from fem_skin.run.scene import load_scene                         # noqa: E402
from fem_skin.run.simulation import Simulation                    # noqa: E402
from fem_skin.sliding import sources                              # noqa: E402
from tests.support.paths import ROOT                              # noqa: E402

SMALL = {"n_triangles": 600, "nframes": 4}
QUIET = {"xdmf": False, "usd": False, "png_frames": []}
# float32 keeps 24 bits: each coordinate moves by up to 2^-24 = 6e-8 of its size. The energies of
# these runs differ by 4e-9 ... 9e-8 relative (measured), about one float32 rounding; 1e-6 (17
# roundings) bounds that, and nothing else may differ.
FLOAT32_RTOL = 1e-6


def _energies(scene) -> np.ndarray:
    sim = Simulation(scene)
    out = [r.record["energy"] for r in sim.frames()]
    assert len(out) == SMALL["nframes"]
    return np.array(out)


def _procedural():
    return load_scene(ROOT / "scenes" / "raccoon.toml",
                      {"mesh": {"params": dict(SMALL)}, "time": {"frames": SMALL["nframes"]}, "output": QUIET})


@pytest.fixture
def usd_scene(tmp_path):
    """scenes/raccoon_usd.toml beside the file scenes/make_raccoon_usd.py writes, both small."""
    write = runpy.run_path(str(ROOT / "scenes" / "make_raccoon_usd.py"))["write_raccoon_usd"]
    write(tmp_path / "raccoon_limb.usd", **SMALL)
    shutil.copy(ROOT / "scenes" / "raccoon_usd.toml", tmp_path)
    last = 1001 + SMALL["nframes"] - 1
    return load_scene(tmp_path / "raccoon_usd.toml",
                      {"time": {"frames": SMALL["nframes"]}, "output": QUIET,
                       "effects": {"skin": {"surface": {"frames": [1001, last]}}}})


def test_the_raccoon_through_usd_equals_the_procedural_run_to_float32_rounding(usd_scene, monkeypatch):
    through_usd = _energies(usd_scene)
    exact = _energies(_procedural())
    rel = np.abs(through_usd - exact) / np.abs(exact)
    assert rel.max() <= FLOAT32_RTOL, rel
    assert rel.max() > 0, "the USD run did not round anything: the file's points are not float32"

    generate = sources.generate_surface

    def rounded(name, params):               # the generator's frames as float32 would hold them
        s = generate(name, params)
        return type(s)(s.faces, s.frames.astype(np.float32).astype(np.float64), s.labels, s.info)
    monkeypatch.setattr(sources, "generate_surface", rounded)
    rounded_first = _energies(_procedural())
    assert np.allclose(through_usd, rounded_first, rtol=1e-12, atol=0), through_usd - rounded_first
