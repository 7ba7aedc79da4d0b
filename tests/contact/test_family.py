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
    # 45° a frame: a full Newton step inverts belly tets (InversionGuard refuses it), the solve
    # stalls and its halves converge (Simulation._solves); 90° in one frame needs no halving
    pytest.param("frames=2", marks=pytest.mark.heavy),
    pytest.param("frames=1", marks=pytest.mark.heavy),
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
    # The merit's penalty floor (fem_skin.contact.motion.PENALTY) makes the bones' progress
    # outweigh the energy the slab gains making way: with it 4-7 iterations a frame (53 in all),
    # without it (ρ only as large as descent needs) 14-82 a frame (390).
    assert sum(r["newton_iterations"] for r in records) <= 100


@pytest.mark.heavy
def test_e_over_1000_in_the_materials_ends_cleanly_at_the_inverting_frame():
    """E / 1000 in the materials only: the insertion's constraint (stiffness 1e6) is then 1e5 ×
    the belly's E, a rigid drive that, with the activation, turns belly tets inside out: without
    contact the elastic model inverts 4 tets in frame 5 (min J −0.23), and with the
    InversionGuard (no contact, 8 substeps a frame) it stalls there with tet 170 flat. So no
    equilibrium without an inverted tet is there to find: the run ends in a failure record that
    names the frame and the tets it held, every frame before it solved with none inverted."""
    sim = Simulation(study.case_scene(study.FAMILY["E/1000"]))
    results = list(sim.frames())
    *done, last = results
    assert not last.ok and len(done) >= 3
    assert all(r.ok and r.record["contact"]["inverted_tets"] == 0 for r in done)
    f = last.failure
    assert f["frame"] == len(done) and f["inverted_cells"] and 0 <= f["min_jacobian"] < 1e-3
    assert "would have inverted tets" in f["message"]

def test_inversion_guard_against_exact_volumes():
    """InversionGuard.admits on one tet, against its signed volume: a step carrying the apex
    through the opposite face is refused, the same step short of it is not, and a tet inverted
    already may stay inverted."""
    from types import SimpleNamespace
    from fem_skin.contact.inversion import InversionGuard
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    g = InversionGuard(SimpleNamespace(cell_dofs=np.array([[0, 1, 2, 3]]), num_cells_owned=1, X=X))
    u = np.zeros_like(X)

    def down(z):                                   # the apex at height 1 − z (volume (1 − z)/6)
        v = u.copy()
        v[3, 2] = -z
        return v.ravel()
    assert g.admits(u.ravel(), down(1 - 1e-9))
    assert not g.admits(u.ravel(), down(1.0)) and not g.admits(u.ravel(), down(1.5))
    assert g.failure_report()[1]["inverted_cells"] == [0]
    assert g.admits(down(1.5), down(2.0))            # inverted already: free
    assert g.refused == 2
