"""The hard cases of issue 19 as a family (studies.contact.study.FAMILY: one list for the study
and these tests), each run over all its frames: every frame solved with the bones exactly on
their poses, no flesh vertex inside a bone and a positive gap by a check without ipctk (winding
numbers and exact point-triangle distances; for box bones also the exact distance to the box),
the record's gap at most the true one, no inverted tet and no crossing surface pair (the bicep
has self-contact on)."""
import numpy as np
import pytest

pytest.importorskip("ipctk")

from fem_skin.run.simulation import Simulation  # noqa: E402
from studies.contact import study  # noqa: E402
from tests.support.contact import box_gap, deformed, independent_gap  # noqa: E402
from tests.support.paths import ROOT  # noqa: E402


def run_all_frames(scene):
    sim = Simulation(scene)
    c = sim.effects["contact"]
    records = []
    for res in sim.frames():
        assert res.ok, res.failure["message"][:2000]
        inside, gap = independent_gap(sim)
        rec = res.record["contact"]
        assert inside == 0 and gap > 0, (res.frame, inside, gap)
        assert 0 < rec["min_distance"] <= gap + 1e-12
        assert rec["inverted_tets"] == 0, (res.frame, rec["min_jacobian"])
        assert rec["intersecting_pairs"] == 0
        for b, s in zip(c.bones, c.motion.slices):
            assert np.array_equal(c.term.x_bones[s], b.vertices(c.t))
        records.append(res.record)
    assert len(records) == sim.scene.time["frames"] and c.t == 1.0
    return sim, records


@pytest.mark.heavy
def test_bicep_bone_scene_as_shipped_all_frames():
    """scenes/bicep_bone.toml as shipped (self-contact on), all 6 frames."""
    run_all_frames(ROOT / "scenes" / "bicep_bone.toml")


@pytest.mark.parametrize("case", [
    "E*1000",
    pytest.param("h=0.06", marks=pytest.mark.heavy),
    pytest.param("frames=3", marks=pytest.mark.heavy),
    pytest.param("dynamic", marks=pytest.mark.heavy),
])
def test_bicep_bone_family(case):
    run_all_frames(study.case_scene(study.FAMILY[case]))


def test_two_bones_squeeze_a_slab_to_30_percent():
    """scenes/squeeze_slab.toml: two box bones close on a slab from both sides, to a clearance of
    30 % of its thickness. Judged by the exact distance to each posed box: no slab vertex inside,
    and the slab fills the clearance (its faces within d̂ of both bones, so it was squeezed, not
    pushed aside)."""
    sim, records = run_all_frames(study.case_scene(study.FAMILY["squeeze"]))
    c = sim.effects["contact"]
    x = deformed(sim)
    dhat = c.term.dhat
    for b in c.bones:
        inside, gap = box_gap(x, b.vertices(1.0))
        assert inside == 0 and 0 < gap < dhat
    lower, upper = (b.vertices(1.0)[:, 2] for b in c.bones)
    clearance = upper.min() - lower.max()
    assert clearance == pytest.approx(0.3 * 0.1, abs=1e-12)
    thickness = x[:, 2].max() - x[:, 2].min()
    assert clearance - 2 * dhat < thickness < clearance
