"""The demo report's pieces on exact geometry (the demo itself is `make demo`): the per-vertex
anchor slide its renders are coloured by, and a report written for a run that collapsed."""
from types import SimpleNamespace

import numpy as np

from studies import demo as report
from meshes import procedural as P


def _sheet(n=4):
    x = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(x, x, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), 0 * X.ravel()]), P.grid_faces(n, n)


def test_anchor_slide_is_the_rest_surface_distance_from_the_start_anchor_in_edges():
    K0, faces = _sheet()
    h = 0.25
    va = SimpleNamespace(face=np.array([0, 3, 5]), bary=np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    skin = SimpleNamespace(K0=K0, faces=faces, va=va, h=h, vblocks=np.array([4, 0, 2]))
    start = report.anchor_points(K0, faces, va.face, va.bary)
    va.bary = np.array([[0, 1.0, 0], [0, 1.0, 0], [1 / 3, 1 / 3, 1 / 3]])   # move the 1st and 3rd
    slide = report.anchor_slide(skin, start, 6)
    tri = K0[faces]
    want0 = np.linalg.norm(tri[0, 1] - tri[0, 0]) / h
    want2 = np.linalg.norm(tri[5].mean(axis=0) - tri[5, 2]) / h
    assert np.allclose(slide, [0.0, 0.0, want2, 0.0, want0, 0.0], atol=1e-14)
    assert want0 > 0.99 and want2 > 0.1


def test_report_of_a_collapsed_run_names_the_frame_and_draws_both_runs(tmp_path):
    K0, faces = _sheet()
    rec = {"frame": 0, "newton_iterations": 2, "energy": 1.0, "residual": 0.0,
           "time": {"total": 1.0, "anchor_update": 0.01},
           "anchors": {k: 0 for k in ("max_jump", "max_jump_rest", "max_drive", "max_drive_rest",
                                      "excess_jumps", "reseated", "wrong_segment", "nan",
                                      "crease_stops", "boundary_stops", "max_hops")},
           "skin": {"max_normal_offset": 0.1, "min_phi": 0.9}}
    slide = np.zeros(len(K0))
    far = slide.copy()
    far[3] = 2 * report.MARK_H
    runs = {"raywalk": {"frames": [rec], "failure": None, "positions": {0: (K0, slide)},
                        "summary": {"ranks": 1, "skin_triangles": len(faces)}, "faces": faces},
            "projection": {"frames": [rec], "failure": {"frame": 1, "reason": "DIVERGED_MAX_IT",
                                                        "message": "frame 1 diverged"},
                           "positions": {0: (K0, far)}, "summary": {"ranks": 1}, "faces": faces}}
    scene = SimpleNamespace(path=tmp_path / "s.toml", time={"frames": 2, "substeps": 1})
    report.write_report(tmp_path, runs, [0], scene, worst=report.worst_frame(runs["projection"]["frames"]))
    text = (tmp_path / "report.md").read_text()
    assert "collapsed at frame 1 (DIVERGED_MAX_IT)" in text and "worst frame: 0" in text
    assert (tmp_path / "side_by_side_worst.png").read_bytes() == (tmp_path / "side_by_side_frame000.png").read_bytes()
    assert (tmp_path / "side_by_side_frame000.png").exists() and (tmp_path / "anchor_metrics.png").exists()


def test_worst_frame_has_the_most_wrong_segment_anchors_then_the_largest_jump():
    rec = lambda f, w, j: {"frame": f, "anchors": {"wrong_segment": w, "max_jump_rest": j}}  # noqa: E731
    assert report.worst_frame([rec(0, 0, 9.0), rec(1, 3, 1.0), rec(2, 3, 2.0), rec(3, 1, 30.0)]) == 2
    assert report.worst_frame([]) is None
