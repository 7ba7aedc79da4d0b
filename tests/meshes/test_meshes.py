"""Geometry checks for the gmsh test shapes (meshes.gmsh_shapes) and the procedural animated
surfaces (meshes.procedural). Meshes are coarse so the whole file runs in well under a minute.

gmsh may mesh one shape differently on another machine or version (issue 17: bicep at h = 0.05 gave
1,211 vertices on one machine and 1,222 on another), so no check here holds for one mesh only:
each is made at three nearby sizes (``NEARBY``), three different meshes of the same shape."""

import math

import numpy as np
import pytest

from meshes import gmsh_shapes

gmsh = pytest.importorskip("gmsh")
pytest.importorskip("meshio")


@pytest.fixture(autouse=True)
def fresh_cache(tmp_path, monkeypatch):
    """Every test meshes into its own empty cache, so none depends on a warm one."""
    monkeypatch.setenv("FEM_SKIN_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def polygon_deficit(h, radius):
    """Relative area lost by an inscribed polygon with edges about h on a circle of radius r:
    1 - sin(t)/t ~ t^2/6 with t = h/r; a factor 2 absorbs gmsh's uneven edge lengths."""
    return 2.0 * (h / radius) ** 2 / 6.0


NEARBY = (0.9, 1.0, 1.1)      # mesh sizes, relative to each test's own h


SHAPES = {
    "box": dict(lx=1.0, ly=2.0, lz=0.5, h=0.25),
    "cylinder": dict(length=1.0, radius=0.2, h=0.08),
    "sphere": dict(radius=1.0, h=0.3, cap_angle=30.0),
    "bicep": dict(h=0.06),
    "bipennate": dict(h=0.08),
}


@pytest.mark.parametrize("scale", NEARBY)
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_all_tets_positively_oriented_and_facets_are_tet_faces(shape, scale):
    params = {**SHAPES[shape], "h": scale * SHAPES[shape]["h"]}
    m = gmsh_shapes.load(gmsh_shapes.generate(shape, **params))
    assert m.tets.shape[1] == 4 and len(m.tets) > 0
    assert m.tet_volumes().min() > 0.0
    assert np.isfinite(m.points).all()
    faces = {tuple(sorted(f)) for t in m.tets for f in
             ((t[0], t[1], t[2]), (t[0], t[1], t[3]), (t[0], t[2], t[3]), (t[1], t[2], t[3]))}
    assert all(tuple(sorted(f)) in faces for f in m.facets), "tagged facets must conform"
    assert set(np.unique(m.cell_tags)) == set(m.cell_names.values())
    assert set(np.unique(m.facet_tags)) == set(m.facet_names.values())


@pytest.mark.parametrize("scale", NEARBY)
def test_box_volume_and_face_areas_are_exact(scale):
    m = gmsh_shapes.load(gmsh_shapes.box(1.0, 2.0, 0.5, h=0.25 * scale))
    assert m.names == {"body": 1, "x0": 11, "x1": 12, "y0": 13, "y1": 14, "z0": 15, "z1": 16}
    assert m.volume() == pytest.approx(1.0, rel=1e-12)
    for name, area in {"x0": 1.0, "x1": 1.0, "y0": 0.5, "y1": 0.5, "z0": 2.0, "z1": 2.0}.items():
        assert m.area(name) == pytest.approx(area, rel=1e-12)
    x0 = m.points[np.unique(m.facets[m.facet_tags == m.names["x0"]])]
    assert np.abs(x0[:, 0]).max() < 1e-12


@pytest.mark.parametrize("scale", NEARBY)
def test_cylinder_volume_and_caps_match_pi_r_squared(scale):
    L, r, h = 1.0, 0.2, 0.08 * scale
    m = gmsh_shapes.load(gmsh_shapes.cylinder(L, r, h))
    assert m.names == {"muscle": 1, "origin": 11, "insertion": 12, "side": 13}
    tol = polygon_deficit(h, r)
    assert m.volume("muscle") == pytest.approx(math.pi * r * r * L, rel=tol)
    for cap in ("origin", "insertion"):
        assert m.area(cap) == pytest.approx(math.pi * r * r, rel=tol)
    assert m.area("side") == pytest.approx(2 * math.pi * r * L, rel=tol)
    x_origin = m.points[np.unique(m.facets[m.facet_tags == m.names["origin"]]), 0]
    x_insertion = m.points[np.unique(m.facets[m.facet_tags == m.names["insertion"]]), 0]
    assert np.abs(x_origin).max() < 1e-12 and np.abs(x_insertion - L).max() < 1e-12


def test_sphere_volume_converges_as_h_decreases():
    exact = 4.0 * math.pi / 3.0
    errors = [abs(gmsh_shapes.load(gmsh_shapes.sphere(1.0, h)).volume() / exact - 1.0)
              for h in (0.4, 0.2)]
    assert errors[1] < 0.5 * errors[0]
    # An inscribed polyhedron loses about (h/R)^2 / 6 of the volume; gmsh's facets are uneven.
    assert errors[1] < 0.5 * 0.2 ** 2


@pytest.mark.parametrize("scale", NEARBY)
def test_sphere_polar_caps_have_spherical_cap_area(scale):
    R, alpha, h = 1.0, 30.0, 0.2 * scale
    m = gmsh_shapes.load(gmsh_shapes.sphere(R, h, cap_angle=alpha))
    assert m.names == {"body": 1, "surface": 11, "origin": 12, "insertion": 13}
    cap = 2 * math.pi * R * R * (1 - math.cos(math.radians(alpha)))
    tol = (h / R) ** 2  # chordal deficit of the curved cap plus its polygonal rim
    assert m.area("origin") == pytest.approx(cap, rel=tol)
    assert m.area("insertion") == pytest.approx(cap, rel=tol)
    assert m.area("surface") + 2 * cap == pytest.approx(4 * math.pi * R * R, rel=tol)
    c = R * math.cos(math.radians(alpha))
    origin_x = m.points[np.unique(m.facets[m.facet_tags == m.names["origin"]]), 0]
    assert origin_x.max() < -c + 1e-9
    # The cut planes split the ball but add no group: the whole ball is still one "body".
    assert m.volume("body") == pytest.approx(4 * math.pi / 3, rel=tol)


@pytest.mark.parametrize("scale", NEARBY)
def test_bicep_three_regions_sum_to_total_and_match_profile_integral(scale):
    kw = dict(length=1.0, belly_radius=0.15, tendon_radius=0.04, tendon_length=0.15, h=0.06 * scale)
    m = gmsh_shapes.load(gmsh_shapes.bicep(**kw))
    assert m.names == {"tendon_origin": 1, "belly": 2, "tendon_insertion": 3, "origin": 11,
                       "insertion": 12, "side": 13}
    parts = [m.volume(n) for n in ("tendon_origin", "belly", "tendon_insertion")]
    assert min(parts) > 0
    assert sum(parts) == pytest.approx(m.volume(), rel=1e-12)

    x = np.linspace(0.0, kw["length"], 20001)
    r = gmsh_shapes.bicep_profile(x, kw["length"], kw["belly_radius"], kw["tendon_radius"],
                                  kw["tendon_length"])
    exact_total = np.trapz(np.pi * r * r, x)
    exact_tendon = math.pi * kw["tendon_radius"] ** 2 * kw["tendon_length"]
    tendon_h = min(kw["h"], 0.75 * kw["tendon_radius"])
    assert m.volume() == pytest.approx(exact_total, rel=polygon_deficit(kw["h"], 0.1))
    assert parts[0] == pytest.approx(exact_tendon, rel=polygon_deficit(tendon_h, 0.04))
    assert parts[2] == pytest.approx(exact_tendon, rel=polygon_deficit(tendon_h, 0.04))
    # The tendons are the thin ends: every tendon tet lies inside its x-range.
    centroid_x = m.points[m.tets].mean(axis=1)[:, 0]
    assert centroid_x[m.cell_tags == 1].max() < kw["tendon_length"]
    assert centroid_x[m.cell_tags == 3].min() > kw["length"] - kw["tendon_length"]
    area_cap = math.pi * kw["tendon_radius"] ** 2
    assert m.area("origin") == pytest.approx(area_cap, rel=polygon_deficit(tendon_h, 0.04))


@pytest.mark.parametrize("scale", NEARBY)
def test_bipennate_sheet_and_septum_cover_midplane(scale):
    L, W, H, s = 1.0, 0.4, 0.2, 0.5
    m = gmsh_shapes.load(gmsh_shapes.bipennate(L, W, H, h=0.08 * scale, sheet_start=s))
    assert m.names == {"half_neg": 1, "half_pos": 2, "sheet": 11, "origin": 12, "insertion": 13,
                       "septum": 14, "surface": 15}
    assert m.volume("half_neg") == pytest.approx(L * W * H / 2, rel=1e-12)
    assert m.volume("half_pos") == pytest.approx(L * W * H / 2, rel=1e-12)
    assert m.area("sheet") == pytest.approx((1 - s) * L * H, rel=1e-12)
    assert m.area("sheet") + m.area("septum") == pytest.approx(L * H, rel=1e-12)
    assert m.area("origin") == pytest.approx(2 * s * L * H, rel=1e-12)
    assert m.area("insertion") == pytest.approx(W * H, rel=1e-12)
    sheet_pts = m.points[np.unique(m.facets[m.facet_tags == m.names["sheet"]])]
    assert np.abs(sheet_pts[:, 1]).max() < 1e-12 and sheet_pts[:, 0].min() > s * L - 1e-12


def _p1_laplace(m, one, zero):
    """Solve the P1 Laplace problem u = 1 on facet group ``one``, u = 0 on ``zero``."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    p = m.points[m.tets]
    D = p[:, 1:] - p[:, :1]
    vol = np.linalg.det(D) / 6.0
    G = np.linalg.inv(D)  # rows: gradients of barycentric coords 1..3
    grads = np.concatenate([-G.sum(axis=1, keepdims=True), G], axis=1)
    K = np.einsum("cid,cjd,c->cij", grads, grads, vol)
    n = len(m.points)
    A = sp.coo_matrix((K.ravel(), (np.repeat(m.tets, 4, axis=1).ravel(),
                                   np.tile(m.tets, (1, 4)).ravel())), shape=(n, n)).tocsr()
    u = np.zeros(n)
    fixed_one = np.unique(m.facets[m.facet_tags == m.names[one]])
    fixed_zero = np.unique(m.facets[m.facet_tags == m.names[zero]])
    u[fixed_one] = 1.0
    fixed = np.union1d(fixed_one, fixed_zero)
    free = np.setdiff1d(np.arange(n), fixed)
    u[free] = spla.spsolve(A[free][:, free].tocsc(), -A[free][:, fixed] @ u[fixed])
    return np.einsum("cid,ci->cd", grads, u[m.tets])


@pytest.mark.parametrize("scale", NEARBY)
def test_bipennate_laplace_field_from_sheet_to_sides_is_a_chevron(scale):
    L, W, H = 1.0, 0.4, 0.2
    # h resolves each half's width with about 7 elements; coarser meshes skew the mean direction.
    m = gmsh_shapes.load(gmsh_shapes.bipennate(L, W, H, h=0.03 * scale))
    grad = _p1_laplace(m, "sheet", "origin")
    c = m.points[m.tets].mean(axis=1)
    vol = m.tet_volumes()
    mid = (c[:, 0] > 0.4 * L) & (c[:, 0] < 0.6 * L)
    means = {}
    for name in ("half_neg", "half_pos"):
        sel = mid & (m.cell_tags == m.names[name])
        d = (grad[sel] * vol[sel, None]).sum(axis=0)
        means[name] = d / np.linalg.norm(d)
    neg, pos = means["half_neg"], means["half_pos"]
    # Both halves point distally (+x) and toward the sheet, mirrored in y: a chevron whose angle
    # to the muscle axis lies well between parallel (0) and transverse (90 degrees).
    assert neg[0] > 0 and pos[0] > 0 and neg[1] > 0 > pos[1]
    assert neg[1] == pytest.approx(-pos[1], abs=0.1)
    angle = math.degrees(math.atan2(abs(neg[1]), neg[0]))
    assert 20.0 < angle < 70.0


def test_cache_hit_returns_same_file_without_running_gmsh(fresh_cache, monkeypatch):
    first = gmsh_shapes.cylinder(1.0, 0.2, 0.1)
    mtime = first.stat().st_mtime_ns

    def no_gmsh(*args, **kwargs):
        raise AssertionError("a cache hit must not run gmsh")

    monkeypatch.setattr(gmsh_shapes, "_write_mesh", no_gmsh)
    again = gmsh_shapes.generate("cylinder", length=1, radius=0.2, h=0.1)  # ints hash as floats
    assert again == first and first.parent == fresh_cache
    assert first.stat().st_mtime_ns == mtime
    assert not list(fresh_cache.glob("*.tmp.msh")), "no temporary file may be left behind"


def test_cache_key_changes_with_parameters_and_defaults_are_bound():
    a = gmsh_shapes.cache_path("cylinder", length=1.0, radius=0.2, h=0.1)
    assert a != gmsh_shapes.cache_path("cylinder", length=1.0, radius=0.2, h=0.05)
    assert gmsh_shapes.cache_path("cylinder") == gmsh_shapes.cache_path(
        "cylinder", length=1.0, radius=0.2, h=0.1)
    assert a.name.startswith("cylinder_") and a.suffix == ".msh"
    with pytest.raises(ValueError):
        gmsh_shapes.generate("torus", h=0.1)


def test_written_file_is_msh_41():
    path = gmsh_shapes.box(h=0.5)
    head = path.read_text().splitlines()[:2]
    assert head[0] == "$MeshFormat" and head[1].startswith("4.1")


# ----------------------------------------------------------------------------------------------
# Procedural animated surfaces
# ----------------------------------------------------------------------------------------------

from fem_skin.trimesh.geometry import area_vectors  # noqa: E402
from meshes import procedural  # noqa: E402


def edge_lengths(surface, frame):
    e = surface.edges()
    p = surface.frames[frame]
    return np.linalg.norm(p[e[:, 1]] - p[e[:, 0]], axis=1)


def test_rigid_motion_preserves_all_pairwise_distances():
    base = procedural.folded_sheet(n=6, angles=[90.0])
    s = procedural.rigid_motion(base.faces, base.frames[0], nframes=12, axis=(1.0, 2.0, 0.5),
                                angle_per_frame=0.37, velocity=(0.3, -0.1, 0.2))
    d0 = np.linalg.norm(s.frames[0][:, None] - s.frames[0][None], axis=2)
    for k in range(s.nframes):
        dk = np.linalg.norm(s.frames[k][:, None] - s.frames[k][None], axis=2)
        assert np.abs(dk - d0).max() < 1e-12
    assert np.abs(s.frames[-1] - s.frames[0]).max() > 1.0  # it did move


def test_folded_sheet_is_developable_in_every_frame():
    s = procedural.folded_sheet(n=20, nframes=25)
    assert s.faces.dtype == np.int64 and s.frames.dtype == np.float64
    assert len(s.faces) == 4 * 20 * 20
    rest = np.concatenate([s.info["rest_uv"], np.zeros((s.nverts, 1))], axis=1)
    e = s.edges()
    flat = np.linalg.norm(rest[e[:, 1]] - rest[e[:, 0]], axis=1)
    for k in range(s.nframes):
        assert np.abs(edge_lengths(s, k) - flat).max() < 1e-12
    assert s.info["angles_deg"][0] == 180.0 and s.info["angles_deg"][-1] < 0.0
    n_flat = area_vectors(s.frames[0], s.faces)
    assert (n_flat[:, 2] > 0).all(), "flat sheet normals are +z"
    assert set(np.unique(s.labels)) == {0, 1}


def _right_leaf_side_of_left_leaf(s, k):
    """Signed distance of the right leaf's vertices to the left leaf's plane, measured along the
    left leaf's (consistently oriented) normal: positive inside the wedge."""
    left = s.faces[s.labels == 0]
    n = area_vectors(s.frames[k], left).mean(axis=0)
    n /= np.linalg.norm(n)
    right = np.unique(s.faces[s.labels == 1])
    right = right[s.info["rest_uv"][right, 0] > 0.5]  # away from the hinge line
    return (s.frames[k][right] - s.frames[k][left[0, 0]]) @ n


def test_folded_sheet_leaves_interpenetrate_when_over_closed():
    s = procedural.folded_sheet(n=10, angles=[90.0, 30.0, 2.0, -10.0, -30.0])
    for k, theta in enumerate(s.info["angles_deg"]):
        side = _right_leaf_side_of_left_leaf(s, k)
        if theta > 0:
            assert (side > 0).all(), "an open wedge keeps each leaf on the other's inner side"
        else:
            assert (side < 0).all(), "over-closed: the right leaf has passed through the left"


def test_intersection_check_finds_crossing_triangles_only():
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    crossing = np.array([[0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.9, 0.9, 0.5]])
    assert len(procedural.intersecting_face_pairs(faces, np.vstack([a, crossing]))) == 1
    assert len(procedural.intersecting_face_pairs(faces, np.vstack([a, crossing + 2.0]))) == 0


def test_bent_tube_normals_outward_and_inner_side_self_intersects_only_when_tight():
    loose = procedural.bent_tube(radius=0.25, bend_radius=0.6, angles=[0.0, 90.0, 150.0],
                                 n_around=32, n_along=60)
    tight = procedural.bent_tube(radius=0.25, bend_radius=0.1, angles=[0.0, 150.0],
                                 n_around=32, n_along=60)
    rest = loose.frames[0]
    centre = area_vectors(rest, loose.faces)
    radial = rest[loose.faces].mean(axis=1) * np.array([0.0, 1.0, 1.0])
    assert (np.einsum("ij,ij->i", centre, radial) > 0).all()
    # A rigid cross-section keeps the circumference; the centre line keeps its length.
    for s in (loose, tight):
        for k in range(s.nframes):
            ring = s.frames[k][:32]
            assert np.linalg.norm(ring - ring.mean(axis=0), axis=1) == pytest.approx(0.25)
    for k in range(loose.nframes):
        assert len(procedural.intersecting_face_pairs(loose.faces, loose.frames[k])) == 0
    assert len(procedural.intersecting_face_pairs(tight.faces, tight.frames[0])) == 0
    assert len(procedural.intersecting_face_pairs(tight.faces, tight.frames[1])) > 0


@pytest.fixture(scope="module")
def raccoon():
    return procedural.raccoon_limb(nframes=41)


def test_raccoon_limb_size_finite_and_closed_with_outward_normals(raccoon):
    s = raccoon
    assert 18000 <= len(s.faces) <= 20000
    assert s.faces.dtype == np.int64 and s.frames.shape == (41, s.nverts, 3)
    assert np.isfinite(s.frames).all()
    # Closed and consistently oriented: every edge is shared by exactly two faces, and the
    # enclosed volume is positive.
    e = np.sort(np.concatenate([s.faces[:, [0, 1]], s.faces[:, [1, 2]], s.faces[:, [2, 0]]]), 1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).all()
    assert procedural.signed_volume(s.faces, s.info["rest"]) > 0
    assert set(np.unique(s.labels)) == {0, 1}


def test_raccoon_limb_moves_several_edge_lengths_per_frame_with_bounded_distortion(raccoon):
    s = raccoon
    h = s.info["mean_edge"]
    step = np.linalg.norm(np.diff(s.frames, axis=0), axis=2)
    assert step.mean(axis=1).min() > 2.0 * h, "every frame moves the mesh several edge lengths"
    assert s.info["bend_deg"].max() > 150.0
    e = s.edges()
    rest = s.info["rest"]
    L0 = np.linalg.norm(rest[e[:, 1]] - rest[e[:, 0]], axis=1)
    ratio = np.linalg.norm(s.frames[:, e[:, 1]] - s.frames[:, e[:, 0]], axis=2) / L0
    assert ratio.min() > 0.02 and ratio.max() < 3.5


def test_raccoon_limb_self_intersects_at_peak_bend_and_not_at_rest(raccoon):
    s = raccoon
    assert len(procedural.intersecting_face_pairs(s.faces, s.frames[0])) == 0
    peak = s.info["peak_frames"][0]
    pairs = procedural.intersecting_face_pairs(s.faces, s.frames[peak])
    assert len(pairs) > 100
    # Most crossings are the leg passing into the torso, not only the crease folding on itself.
    lab = s.labels[pairs]
    assert (lab[:, 0] != lab[:, 1]).sum() > 0.5 * len(pairs)


@pytest.fixture(scope="module")
def lbs():
    return procedural.lbs_limb()


def _axis(s, X, vertices):
    """Unit direction of the line through the centres of the rings (vertex // n_around) of
    ``vertices`` in the positions X: the tube's axis there."""
    rings = np.unique(vertices // s.info["n_around"])
    centres = np.array([X[r * s.info["n_around"]:(r + 1) * s.info["n_around"]].mean(axis=0) for r in rings])
    return np.linalg.svd(centres - centres.mean(axis=0), full_matrices=False)[2][0]


def test_lbs_limb_size_open_tube_outward_and_its_rigid_parts_bend_by_the_schedule(lbs):
    s = lbs
    assert 18000 <= len(s.faces) <= 20000 and np.isfinite(s.frames).all()
    e = np.sort(np.concatenate([s.faces[:, [0, 1]], s.faces[:, [1, 2]], s.faces[:, [2, 0]]]), 1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).sum() + (counts == 1).sum() == len(counts)
    assert (counts == 1).sum() == 2 * s.info["n_around"]          # the two open ends
    rest = s.info["rest"]
    n = np.cross(rest[s.faces[:, 1]] - rest[s.faces[:, 0]], rest[s.faces[:, 2]] - rest[s.faces[:, 0]])
    radial = rest[s.faces].mean(axis=1) * [0.0, 1.0, 1.0]
    assert (np.einsum("ij,ij->i", n, radial) > 0).all()           # outward normals
    assert set(np.unique(s.labels)) == {0, 1, 2}
    # the parts with one bone's full weight move rigidly; the angles between their axes are the
    # schedule's bends (the twist turns the foot about its own axis and leaves the angle alone)
    w = s.info["weights"]
    parts = [np.flatnonzero(w[:, b] > 1 - 1e-12) for b in range(3)]
    last = s.frames[-1]
    for p in parts:
        d0 = np.linalg.norm(rest[p[::7]][:, None] - rest[p[::7]][None], axis=2)
        d1 = np.linalg.norm(last[p[::7]][:, None] - last[p[::7]][None], axis=2)
        assert np.abs(d1 - d0).max() < 1e-12
    ang = lambda a, b: np.degrees(np.arccos(abs(_axis(s, last, a) @ _axis(s, last, b))))  # noqa: E731
    assert ang(parts[0], parts[1]) == pytest.approx(180.0 - s.info["bend1_deg"][-1], abs=1e-6)
    assert ang(parts[1], parts[2]) == pytest.approx(180.0 - s.info["bend2_deg"][-1], abs=1e-6)
    assert s.info["bend1_deg"][-1] >= 150 and s.info["bend2_deg"][-1] >= 150
    assert s.info["twist_deg"][-1] >= 120


def test_lbs_limb_collapses_and_self_intersects_at_its_joints_and_moves_fast(lbs):
    s = lbs
    h = s.info["mean_edge"]
    assert np.linalg.norm(np.diff(s.frames, axis=0), axis=2).mean(axis=1).min() > 3.0 * h
    assert len(procedural.intersecting_face_pairs(s.faces, s.frames[0])) == 0
    pairs = procedural.intersecting_face_pairs(s.faces, s.frames[-1])
    assert len(pairs) > 500
    # linear blending is no rotation: faces in the joints' blend zones shrink, the rigid ones do not
    area = lambda X: np.linalg.norm(np.cross(X[s.faces[:, 1]] - X[s.faces[:, 0]],  # noqa: E731
                                            X[s.faces[:, 2]] - X[s.faces[:, 0]]), axis=1)
    ratio = area(s.frames[-1]) / area(s.info["rest"])
    blended = s.info["weights"][s.faces].max(axis=2).min(axis=1) < 1 - 1e-12
    assert ratio[blended].min() < 0.05 and np.allclose(ratio[~blended], 1.0, atol=1e-9)
    crossing = np.unique(pairs)
    assert blended[crossing].mean() > 0.5          # the crossings are at the joints


def test_bicep_h_sets_the_belly_size_and_the_tendons_stay_fine():
    """h is the belly's element size (issue 19: every h from 0.035 to 0.1 gave one mesh, the
    tendon's size governing the lofted belly): at h = 0.04, 0.05, 0.06 the mean edge of the
    belly's widest part (r > 0.13, where 0.75 r > h) is h within 30 %, the tendon edges stay
    near 0.75 tendon_radius whatever h, and the vertex counts fall strictly with h."""
    counts = []
    for h in (0.04, 0.05, 0.06):
        m = gmsh_shapes.load(gmsh_shapes.bicep(h=h))
        counts.append(len(m.points))
        e = np.vstack([m.tets[:, [i, j]] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))])
        mid = m.points[e].mean(axis=1)
        length = np.linalg.norm(m.points[e[:, 0]] - m.points[e[:, 1]], axis=1)
        r = gmsh_shapes.bicep_profile(mid[:, 0], 1.0, 0.15, 0.04, 0.15)
        wide, tendon = r > 0.13, mid[:, 0] < 0.15
        assert np.mean(length[wide]) == pytest.approx(h, rel=0.3)
        assert np.mean(length[tendon]) < 1.3 * 0.75 * 0.04
    assert counts[0] > counts[1] > counts[2]
