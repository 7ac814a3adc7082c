"""Poisson, largest component, hole filling, smoothing and the mesh checks."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paramcad.errors import GeometryError, PointCloudError
from paramcad.reconstruct import _analytic as A
from paramcad.reconstruct.checks import (
    _tri_tri_overlap,
    check_mesh,
    mesh_report,
    raise_if_failed,
    self_intersecting_pairs,
    signed_volume,
)
from paramcad.reconstruct.poisson import close_small_holes, largest_component, screened_poisson
from paramcad.reconstruct.smoothing import despike, kink_angles, smooth_mesh, taubin_nu, untangle

# ---------------------------------------------------------------- Poisson


@pytest.mark.parametrize("gen, volume", [
    (A.sphere, 4 / 3 * np.pi * 40**3),
    (A.torus, 2 * np.pi**2 * 40 * 12**2),
], ids=["sphere", "torus"])
def test_poisson_true_normals_watertight_close_to_truth(gen, volume):
    p, n, dist = gen(2048)
    v, f = screened_poisson(p, n, depth=12, point_weight=0.001)
    v, f, info = largest_component(v, f)
    assert info["components"] == 1
    rep = check_mesh(v, f)
    assert rep["volume"] == pytest.approx(volume, rel=0.01)
    assert dist(v).mean() < 0.1  # mm


def test_poisson_rejects_bad_arguments():
    p, n, _ = A.sphere(200)
    with pytest.raises(PointCloudError, match="normals"):
        screened_poisson(p, n[:10])
    with pytest.raises(PointCloudError, match="depth"):
        screened_poisson(p, n, depth=0)
    with pytest.raises(PointCloudError, match="point_weight"):
        screened_poisson(p, n, point_weight=-1.0)


def test_largest_component_keeps_the_bigger_part():
    big = trimesh.creation.icosphere(3, radius=5.0)
    small = trimesh.creation.icosphere(1, radius=1.0)
    small.apply_translation([20, 0, 0])
    both = trimesh.util.concatenate([small, big])
    v, f, info = largest_component(both.vertices, both.faces)
    assert info == {"components": 2, "faces_dropped": len(small.faces)}
    assert len(f) == len(big.faces) and len(v) == len(big.vertices)
    assert np.allclose(np.sort(v, axis=0), np.sort(big.vertices, axis=0))


def test_close_small_holes_makes_watertight():
    s = trimesh.creation.icosphere(3, radius=5.0)
    v, f, info = close_small_holes(s.vertices, s.faces[1:])
    assert info["boundary_edges_before"] == 3 and info["boundary_edges_after"] == 0
    check_mesh(v, f)
    v2, f2, info2 = close_small_holes(s.vertices, s.faces)
    assert info2["boundary_edges_before"] == 0 and len(f2) == len(s.faces)


# -------------------------------------------------------------- smoothing


def _slow_taubin(v, f, lamb, nu, iterations):
    nbrs = [set() for _ in range(len(v))]
    for a, b, c in f:
        nbrs[a] |= {b, c}
        nbrs[b] |= {a, c}
        nbrs[c] |= {a, b}
    v = v.copy()
    for it in range(iterations):
        avg = np.array([v[sorted(nb)].mean(axis=0) for nb in nbrs])
        v = v + (lamb if it % 2 == 0 else -nu) * (avg - v)
    return v


def test_taubin_matches_slow_reference():
    s = trimesh.creation.icosphere(2, radius=3.0)
    rng = np.random.default_rng(0)
    v0 = s.vertices + 0.05 * rng.normal(size=s.vertices.shape)
    got = smooth_mesh(v0, s.faces, iterations=20, lamb=0.3, method="taubin")
    ref = _slow_taubin(v0, s.faces, 0.3, taubin_nu(0.3), 20)
    np.testing.assert_allclose(got, ref, atol=1e-10)
    assert 1 / 0.3 - 1 / taubin_nu(0.3) == pytest.approx(0.05)


def test_smoothing_reduces_noise_and_keeps_volume():
    s = trimesh.creation.icosphere(4, radius=20.0)
    rng = np.random.default_rng(1)
    v0 = s.vertices + 0.2 * rng.normal(size=s.vertices.shape)
    err0 = np.abs(np.linalg.norm(v0, axis=1) - 20).mean()
    vol0 = signed_volume(v0, s.faces)
    for method in ("taubin", "laplacian"):
        v = smooth_mesh(v0, s.faces, method=method)
        assert np.abs(np.linalg.norm(v, axis=1) - 20).mean() < err0
        assert signed_volume(v, s.faces) == pytest.approx(vol0, rel=5e-3)
        check_mesh(v, s.faces)


def test_smoothing_rejects_bad_method():
    s = trimesh.creation.icosphere(1)
    with pytest.raises(GeometryError, match="method"):
        smooth_mesh(s.vertices, s.faces, method="bilateral")


def test_untangle_reverts_a_fold():
    s = trimesh.creation.icosphere(3, radius=10.0)
    bad = s.vertices.copy()
    bad[0] = -1.2 * bad[0]  # drag one vertex through the sphere: its fan pierces the far side
    assert len(self_intersecting_pairs(bad, s.faces)) > 0
    fixed, info = untangle(s.vertices, bad, s.faces)
    assert info["intersecting_pairs"] > 0 and info["reverted_vertices"] >= 1
    assert len(self_intersecting_pairs(fixed, s.faces)) == 0
    np.testing.assert_allclose(fixed[0], s.vertices[0])


def _brute_force_pairs(v, f):
    from paramcad.reconstruct.checks import _tri_tri_overlap

    i, j = np.triu_indices(len(f), k=1)
    share = np.any(f[i][:, :, None] == f[j][:, None, :], axis=(1, 2))
    i, j = i[~share], j[~share]
    hit = _tri_tri_overlap(v[f[i]], v[f[j]], 1e-9 * max(float(np.ptp(v, axis=0).max()), 1.0))
    return np.stack([i[hit], j[hit]], axis=1)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n_big=st.integers(0, 12), big_size=st.floats(2.0, 40.0))
def test_self_intersecting_pairs_equals_brute_force_with_large_faces(seed, n_big, big_size):
    """Small random triangles plus up to 12 large ones of different sizes (the candidate search
    treats faces above the 90th-percentile radius apart): the same pairs as all-pairs testing."""
    rng = np.random.default_rng(seed)
    n = 150
    small = rng.uniform(0, 20, (n, 1, 3)) + rng.normal(0, 0.8, (n, 3, 3))
    sizes = big_size * rng.uniform(0.2, 1.0, (n_big, 1, 1))
    large = rng.uniform(0, 20, (n_big, 1, 3)) + rng.normal(0, 1.0, (n_big, 3, 3)) * sizes
    v = np.concatenate([small, large]).reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    f[1::7, 0] = f[0:-1:7, 1][: len(f[1::7])]  # every 7th face shares a vertex with the one before
    got = self_intersecting_pairs(v, f)
    want = _brute_force_pairs(v, f)
    assert {tuple(p) for p in got.tolist()} == {tuple(p) for p in want.tolist()}


def test_kink_angles_of_a_cube_and_a_fine_sphere():
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    # each triangle: one coplanar and two perpendicular neighbours of equal area -> arccos(1/sqrt 3)
    np.testing.assert_allclose(kink_angles(box.vertices, box.faces), np.degrees(np.arccos(1 / np.sqrt(3))),
                               atol=1e-9)
    s = trimesh.creation.icosphere(4, radius=20.0)
    assert kink_angles(s.vertices, s.faces).max() < 5.0


def test_despike_flattens_a_bump_and_leaves_the_rest():
    s = trimesh.creation.icosphere(4, radius=20.0)
    same, info = despike(s.vertices, s.faces)  # nothing over the threshold: nothing moves
    assert info["kinks_before"] == 0 and info["steps"] == 0 and np.array_equal(same, s.vertices)
    bumped = s.vertices.copy()
    bumped[7] *= 1.08  # a 1.6 mm bump at one vertex (edges ~1.6 mm)
    assert (kink_angles(bumped, s.faces) > 35).sum() >= 5  # its fan (vertex 7 has valence 5)
    v, info = despike(bumped, s.faces)
    assert info["kinks_before"] >= 5 and info["kinks_after"] == 0 and 1 <= info["steps"] <= 8
    assert abs(np.linalg.norm(v[7]) - 20.0) < 0.5 * abs(np.linalg.norm(bumped[7]) - 20.0)
    far = np.linalg.norm(s.vertices - s.vertices[7], axis=1) > 8.0  # beyond a few rings: untouched
    assert far.sum() > 2000 and np.array_equal(v[far], bumped[far])
    check_mesh(v, s.faces)  # still closed and outward; faces are never changed
    assert info["moved_vertices"] < 100 and 0 < info["max_move"] < 1.6


@pytest.mark.parametrize("kw, match", [({"max_kink_deg": 0.0}, "max_kink_deg"), ({"lamb": 1.5}, "lamb"),
                                       ({"iterations": -1}, "iterations")])
def test_despike_rejects_bad_settings(kw, match):
    s = trimesh.creation.icosphere(1)
    with pytest.raises(GeometryError, match=match):
        despike(s.vertices, s.faces, **kw)


# ----------------------------------------------------------------- checks


def _seg_tri(p, q, t):
    n = np.cross(t[1] - t[0], t[2] - t[0])
    dp, dq = (p - t[0]) @ n, (q - t[0]) @ n
    if dp * dq > 0 or dp == dq:
        return False
    x = p + (q - p) * dp / (dp - dq)
    m = np.array([t[1] - t[0], t[2] - t[0]]).T
    b, c = np.linalg.lstsq(m, x - t[0], rcond=None)[0]
    return b >= 0 and c >= 0 and b + c <= 1


def _slow_tri_tri(a, b):
    return any(_seg_tri(a[i], a[(i + 1) % 3], b) for i in range(3)) or any(
        _seg_tri(b[i], b[(i + 1) % 3], a) for i in range(3))


@settings(max_examples=300)
@given(arrays(np.float64, (2, 3, 3), elements=st.floats(-1, 1, allow_nan=False)))
def test_property_triangle_test_matches_slow_reference(t):
    a, b = t[0], t[1]
    area = lambda x: np.linalg.norm(np.cross(x[1] - x[0], x[2] - x[0]))  # noqa: E731
    if area(a) < 1e-3 or area(b) < 1e-3:
        return  # degenerate triangles: the reference's plane test is undefined
    fast = bool(_tri_tri_overlap(a[None], b[None], 1e-12)[0])
    slow = _slow_tri_tri(a, b)
    if fast != slow:
        # may differ only where the triangles merely touch (the fast test calls
        # touching separated): shrinking both a little about their centroids
        # must then separate them for both tests
        shrink = lambda x: x.mean(0) + (1 - 1e-6) * (x - x.mean(0))  # noqa: E731
        a2, b2 = shrink(a), shrink(b)
        assert not _slow_tri_tri(a2, b2), (a, b)
        assert not _tri_tri_overlap(a2[None], b2[None], 1e-12)[0], (a, b)


def test_check_mesh_accepts_closed_outward_mesh():
    s = trimesh.creation.icosphere(3, radius=5.0)
    rep = check_mesh(s.vertices, s.faces)
    assert rep["watertight"] and rep["winding"] and rep["manifold3d"] == "NoError"
    assert rep["volume"] > 0 and rep["self_intersections"] == 0 and rep["euler"] == 2


def test_check_mesh_names_each_failed_check():
    s = trimesh.creation.icosphere(3, radius=5.0)
    with pytest.raises(GeometryError, match="'watertight'"):
        check_mesh(s.vertices, s.faces[1:], name="probe")
    with pytest.raises(GeometryError, match="'outward'"):
        check_mesh(s.vertices, s.faces[:, ::-1])
    other = trimesh.creation.icosphere(3, radius=5.0)
    other.apply_translation([3.0, 0, 0])
    both = trimesh.util.concatenate([s, other])
    with pytest.raises(GeometryError, match="'self_intersection'"):
        check_mesh(both.vertices, both.faces)
    with pytest.raises(GeometryError, match="'shape'"):
        check_mesh(s.vertices, s.faces + len(s.vertices))
    flipped = s.faces.copy()
    flipped[0] = flipped[0, ::-1]
    rep = mesh_report(s.vertices, flipped)
    assert "winding" in rep["failed"] and "manifold3d" in rep["failed"]


def test_check_mesh_message_names_the_mesh():
    s = trimesh.creation.icosphere(2)
    with pytest.raises(GeometryError, match="^probe: check 'watertight'"):
        check_mesh(s.vertices, s.faces[2:], name="probe")


def test_fidelity_flags_a_surface_away_from_the_points():
    s = trimesh.creation.icosphere(4, radius=10.0)
    pts, _, _ = A.sphere(3000, radius=10.0)
    rep = mesh_report(s.vertices, s.faces, points=pts)
    assert "fidelity" not in rep["failed"] and rep["fidelity"]["max_ratio"] < 5
    upper = pts[pts[:, 2] > 0]  # the points only cover half of the mesh
    rep = mesh_report(s.vertices, s.faces, points=upper, support_share=None)
    assert rep["failed"] == ["fidelity"] and rep["fidelity"]["far_share"] > 0.3
    with pytest.raises(GeometryError, match="^probe: check 'fidelity'.*input point"):
        raise_if_failed(rep, "probe")


def test_coverage_flags_points_the_surface_misses():
    """The mirror of fidelity: a mesh of only the upper half of the cloud (a cap closed at
    z = 0, where half of the points are more than 6 spacings away) fails; the whole sphere
    passes, with every point within a spacing. ``coverage_share=None`` reports only."""
    pts, _, _ = A.sphere(3000, radius=10.0)
    s = trimesh.creation.icosphere(4, radius=10.0)
    rep = mesh_report(s.vertices, s.faces, points=pts)
    assert "coverage" not in rep["failed"] and rep["coverage"]["max_ratio"] < 1.0
    cap = trimesh.creation.icosphere(4, radius=10.0)
    v = cap.vertices.copy()
    v[:, 2] = np.maximum(v[:, 2], 9.0)  # everything below z = 9 flattened onto the plane z = 9
    # the cap is closed: every point with 9 - z beyond 6 spacings is at least that far from it
    far = np.mean(9.0 - pts[:, 2] > 6 * rep["coverage"]["spacing"])
    rep = mesh_report(v, cap.faces, points=pts, self_intersection=False)
    assert far > 0.5 and "coverage" in rep["failed"] and rep["coverage"]["far_share"] >= far
    with pytest.raises(GeometryError, match="coverage.*from the mesh"):
        raise_if_failed({**rep, "failed": ["coverage"]}, "probe")
    rep = mesh_report(v, cap.faces, points=pts, self_intersection=False, coverage_share=None)
    assert "coverage" not in rep["failed"] and rep["coverage"]["far_share"] > 0.5


def test_support_flags_a_sheet_that_fidelity_cannot_see():
    """A sphere's points (r = 10 mm, spacing ~0.30 mm) and a mesh of that sphere plus a second,
    inner one at r = 8.5 mm (a sheet ~5 spacings inside: within fidelity's 6). The inner sphere
    is 8.5^2 / (10^2 + 8.5^2) of the area, and all of it lies beyond 3 spacings, so support's share is that
    (up to the sampling of 20,000 probes and the gaps of random points); fidelity passes. An inner sphere at r = 9.7 mm (about
    a spacing in) is not seen: support says nothing about surface nearer the points than that."""
    pts, _, _ = A.sphere(3000, radius=10.0)
    outer = trimesh.creation.icosphere(4, radius=10.0)
    rep = mesh_report(outer.vertices, outer.faces, points=pts, self_intersection=False)
    # random points leave gaps: a disc of 3 median spacings holds ~6.2 points on average, so
    # ~e^-6.2 = 0.2 % of the area of a perfect mesh lies beyond 3 spacings
    assert rep["failed"] == [] and rep["support"]["far_share"] < 0.01

    def with_cavity(r_in):
        inner = trimesh.creation.icosphere(4, radius=r_in)
        return (np.vstack([outer.vertices, inner.vertices]),
                np.vstack([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)]))  # inward: a cavity

    for r_in, share in ((8.5, 8.5**2 / (10**2 + 8.5**2)), (9.7, 0.0)):
        rep = mesh_report(*with_cavity(r_in), points=pts, self_intersection=False)
        assert rep["support"]["far_share"] == pytest.approx(share, abs=0.015)
        assert "fidelity" not in rep["failed"] and ("support" in rep["failed"]) == (share > 0)
    rep = mesh_report(*with_cavity(8.5), points=pts, self_intersection=False)
    with pytest.raises(GeometryError, match="^probe: check 'support'.*area.*does not support"):
        raise_if_failed(rep, "probe")
    rep = mesh_report(*with_cavity(8.5), points=pts, self_intersection=False, support_share=None)
    assert rep["failed"] == [] and rep["support"]["far_share"] > 0.3


def test_support_of_a_mesh_without_area_is_measured_at_its_vertices():
    """mesh_report never raises for a bad mesh: four faces collapsed onto one point far from the
    cloud fail support (every probe is far), not the report."""
    pts, _, _ = A.sphere(500, radius=10.0)
    v = np.full((4, 3), 50.0)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    rep = mesh_report(v, f, points=pts, self_intersection=False)
    assert rep["support"]["far_share"] == 1.0 and "support" in rep["failed"]


def test_check_config_names_a_bad_bound():
    from paramcad.errors import SpecError
    from paramcad.reconstruct import CheckConfig

    with pytest.raises(SpecError, match="support_share = 1.5"):
        CheckConfig(support_share=1.5)
    with pytest.raises(SpecError, match="support_ratio = 0"):
        CheckConfig(support_ratio=0)
    assert CheckConfig(support_share=None).support_share is None


def test_self_intersection_check_skipped_above_limit():
    s = trimesh.creation.icosphere(2)
    rep = mesh_report(s.vertices, s.faces, max_faces_self_intersection=10)
    assert rep["self_intersections"] is None and rep["failed"] == []
