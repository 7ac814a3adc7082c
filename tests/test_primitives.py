"""paramcad.primitives: least-squares fits and RANSAC against analytic truths."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paramcad.errors import PointCloudError
from paramcad.primitives import (
    Cylinder,
    Plane,
    _bending,
    _classify,
    _cylinder_hypotheses,
    _Hyp,
    detect_primitives,
    fit_circle,
    fit_circle_2d,
    fit_cylinder,
    fit_plane,
    orthonormal_frame,
    ransac_cylinders,
    ransac_planes,
)

NOISE = 0.01  # mm, Gaussian per coordinate


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two lines (sign ignored), degrees."""
    c = abs(float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _plane_points(rng, n, normal, offset, size=(50.0, 30.0)):
    e1, e2 = orthonormal_frame(normal)
    a = rng.uniform(-size[0] / 2, size[0] / 2, n)
    b = rng.uniform(-size[1] / 2, size[1] / 2, n)
    return normal * offset + np.outer(a, e1) + np.outer(b, e2), np.tile(normal, (n, 1))


def _cylinder_points(rng, n, point, direction, radius, length=30.0, span=2 * np.pi, start=0.0):
    e1, e2 = orthonormal_frame(direction)
    th = rng.uniform(start, start + span, n)
    t = rng.uniform(-length / 2, length / 2, n)
    radial = np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2)
    return point + np.outer(t, direction) + radius * radial, radial


def _noisy_normals(rng, normals, deg=1.0):
    n = normals + rng.normal(0.0, np.radians(deg), normals.shape)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# ---------------------------------------------------------------- planes


def test_fit_plane_noisy_accuracy():
    rng = np.random.default_rng(1)
    normal, offset = _random_unit(rng), 12.5
    p, _ = _plane_points(rng, 2000, normal, offset)
    p += rng.normal(0.0, NOISE, p.shape)
    pl = fit_plane(p)
    # expected normal error ~ sigma / (extent sqrt(n)) ~ 2e-5 rad
    assert _angle_deg(pl.normal, normal) < 0.01
    assert abs(abs(pl.offset) - offset) < 0.002
    assert np.sqrt(np.mean(pl.signed_distance(p) ** 2)) == pytest.approx(NOISE, rel=0.1)


def test_fit_plane_orients_along_normals_and_weights_matter():
    rng = np.random.default_rng(2)
    p, n = _plane_points(rng, 300, np.array([0.0, 0.0, 1.0]), 0.0)
    assert fit_plane(p, normals=-n).normal[2] < 0
    # a heavy off-plane point pulls the plane only when weighted
    q = np.vstack([p, [[0.0, 0.0, 5.0]]])
    w = np.ones(len(q))
    w[-1] = 1e-9
    assert abs(fit_plane(q, w).offset) < 1e-6
    assert abs(fit_plane(q).offset) > 1e-3


@settings(max_examples=30)
@given(
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(lambda t: np.linalg.norm(t) > 0.1),
    st.floats(-100, 100),
)
def test_plane_projection_lies_on_plane(normal, offset):
    rng = np.random.default_rng(0)
    n = np.array(normal) / np.linalg.norm(normal)
    p, _ = _plane_points(rng, 50, n, offset)
    pl = fit_plane(p + rng.normal(0, 0.5, p.shape))
    q = pl.project(rng.normal(0, 50, (20, 3)))
    assert np.abs(pl.signed_distance(q)).max() < 1e-9
    assert np.abs(pl.signed_distance(p)).max() < 5.0


# -------------------------------------------------------------- cylinders


@pytest.mark.parametrize("span_deg", [360.0, 90.0])
def test_fit_cylinder_noisy_accuracy(span_deg):
    rng = np.random.default_rng(3)
    direction, point, radius = _random_unit(rng), np.array([5.0, -3.0, 20.0]), 8.0
    p, n = _cylinder_points(rng, 3000, point, direction, radius, span=np.radians(span_deg))
    p += rng.normal(0.0, NOISE, p.shape)
    cy = fit_cylinder(p, _noisy_normals(rng, n))
    assert _angle_deg(cy.direction, direction) < 0.05
    assert abs(cy.radius - radius) < 0.005
    # the fitted axis passes through the true one
    d = cy.point - point
    assert np.linalg.norm(d - (d @ direction) * direction) < 0.01
    assert np.sqrt(np.mean(cy.signed_distance(p) ** 2)) == pytest.approx(NOISE, rel=0.15)


def test_fit_cylinder_needs_an_axis_source():
    rng = np.random.default_rng(4)
    p, _ = _cylinder_points(rng, 100, np.zeros(3), np.array([0, 0, 1.0]), 3.0)
    with pytest.raises(PointCloudError, match="normals or an initial"):
        fit_cylinder(p)
    cy = fit_cylinder(p, initial=Cylinder(np.zeros(3), np.array([0.05, 0.0, 1.0]) / np.hypot(0.05, 1.0), 2.0))
    assert cy.radius == pytest.approx(3.0, abs=1e-6)


@settings(max_examples=25)
@given(st.floats(0.5, 50.0), st.integers(0, 10_000))
def test_cylinder_projection_is_on_the_cylinder(radius, seed):
    rng = np.random.default_rng(seed)
    cy = Cylinder(rng.normal(0, 10, 3), _random_unit(rng), radius)
    q = cy.project(rng.normal(0, 30, (40, 3)))
    assert np.abs(cy.signed_distance(q)).max() < 1e-9 * max(1.0, radius)


# ----------------------------------------------------------------- circles


def test_fit_circle_hole_rim():
    rng = np.random.default_rng(5)
    axis, centre, radius = _random_unit(rng), np.array([10.0, 20.0, -5.0]), 5.0
    e1, e2 = orthonormal_frame(axis)
    th = rng.uniform(0, 2 * np.pi, 400)
    p = centre + radius * (np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2)) + rng.normal(0, NOISE, (400, 3))
    c = fit_circle(p)
    assert np.linalg.norm(c.centre - centre) < 0.005
    assert abs(c.radius - radius) < 0.005
    assert _angle_deg(c.axis, axis) < 0.2
    assert c.rms == pytest.approx(NOISE * np.sqrt(2), rel=0.2)


def test_fit_circle_2d_partial_arc_exact():
    th = np.linspace(0.2, 1.4, 30)
    centre, r = np.array([3.0, -2.0]), 7.0
    c, rr, rms = fit_circle_2d(centre + r * np.column_stack([np.cos(th), np.sin(th)]))
    assert np.allclose(c, centre, atol=1e-8) and rr == pytest.approx(r, abs=1e-8) and rms < 1e-8


# ------------------------------------------------------------------ RANSAC


def _slow_classify(hyp: _Hyp, p, n, thr, cos_thr):
    """Reference: one hypothesis and one point at a time."""
    out = np.zeros((len(hyp.a), len(p)), dtype=bool)
    for h in range(len(hyp.a)):
        for i in range(len(p)):
            if hyp.kind == "plane":
                d = abs(hyp.a[h] @ p[i] - hyp.b[h])
                c = abs(hyp.a[h] @ n[i])
            else:
                v = p[i] - hyp.b[h]
                perp = v - (v @ hyp.a[h]) * hyp.a[h]
                rho = np.linalg.norm(perp)
                d = abs(rho - hyp.r[h])
                c = abs(perp @ n[i]) / rho
            out[h, i] = d <= thr and c >= cos_thr
    return out


def test_vectorised_classification_matches_reference():
    rng = np.random.default_rng(6)
    p, n = _cylinder_points(rng, 80, np.zeros(3), np.array([0, 0, 1.0]), 5.0)
    p += rng.normal(0, 0.02, p.shape)
    n = _noisy_normals(rng, n, 3.0)
    idx = rng.integers(0, 80, 40)
    hyp = _cylinder_hypotheses(p, n, idx[:20], idx[20:], 0.05, (0.0, np.inf))
    assert len(hyp.a) > 0
    for h in (hyp, _Hyp("plane", n[idx[:10]], np.einsum("ij,ij->i", n[idx[:10]], p[idx[:10]]), np.empty(0))):
        fast, _ = _classify(h, p, n, 0.03, np.cos(np.radians(5)))
        assert np.array_equal(fast, _slow_classify(h, p, n, 0.03, np.cos(np.radians(5))))


def test_cylinder_hypothesis_from_two_points_is_exact():
    rng = np.random.default_rng(7)
    truth = Cylinder(np.array([1.0, 2.0, 3.0]), _random_unit(rng), 6.0)
    p, n = _cylinder_points(rng, 10, truth.point, truth.direction, truth.radius)
    hyp = _cylinder_hypotheses(p, n, np.arange(0, 5), np.arange(5, 10), 0.05, (0.0, np.inf))
    assert len(hyp.a) >= 4
    assert np.allclose(hyp.r, 6.0, atol=1e-9)
    for a in hyp.a:
        assert _angle_deg(a, truth.direction) < 1e-6


def test_detect_scene_of_two_planes_and_a_cylinder():
    """Floor, wall and a half-cylinder boss, noise 0.01 mm, 3% outliers."""
    rng = np.random.default_rng(8)
    floor, fn = _plane_points(rng, 3000, np.array([0, 0, 1.0]), 0.0, (80, 60))
    wall, wn = _plane_points(rng, 2000, np.array([1.0, 0, 0]), 40.0, (60, 60))
    boss, bn = _cylinder_points(rng, 2500, np.array([0.0, 0.0, 0.0]), np.array([0, 1.0, 0]), 10.0,
                                length=40, span=np.pi, start=0.0)
    outl = rng.uniform(-40, 40, (230, 3))
    on = _noisy_normals(rng, rng.normal(size=(230, 3)), 0)
    p = np.vstack([floor, wall, boss, outl]) + rng.normal(0, NOISE, (7730, 3))
    n = _noisy_normals(rng, np.vstack([fn, wn, bn, on]), 1.0)
    truth = np.concatenate([np.zeros(3000), np.ones(2000), np.full(2500, 2), np.full(230, -1)]).astype(int)
    det = detect_primitives(p, n, distance_threshold=0.04, angle_threshold_deg=5.0, min_support=300, seed=1)
    assert len(det) == 3
    kinds = sorted(d.kind for d in det)
    assert kinds == ["cylinder", "plane", "plane"]
    for d in det:
        lab = np.bincount(truth[d.inliers][truth[d.inliers] >= 0], minlength=3)
        k = int(np.argmax(lab))
        precision = lab[k] / len(d.inliers)
        recall = lab[k] / int((truth == k).sum())
        assert precision > 0.99 and recall > 0.95, (d.kind, precision, recall)
        if k == 0:
            assert _angle_deg(d.model.normal, np.array([0, 0, 1.0])) < 0.02
        elif k == 1:
            assert _angle_deg(d.model.normal, np.array([1.0, 0, 0])) < 0.02
            assert abs(abs(d.model.offset) - 40.0) < 0.003
        else:
            assert isinstance(d.model, Cylinder)
            assert abs(d.model.radius - 10.0) < 0.005
            assert _angle_deg(d.model.direction, np.array([0, 1.0, 0])) < 0.05
    # inlier sets are disjoint
    allin = np.concatenate([d.inliers for d in det])
    assert len(allin) == len(np.unique(allin))


def test_ransac_wrappers_and_component_callback():
    rng = np.random.default_rng(9)
    a, an = _plane_points(rng, 500, np.array([0, 0, 1.0]), 0.0, (20, 20))
    b, bn = _plane_points(rng, 500, np.array([0, 0, 1.0]), 0.0, (20, 20))
    b += [100.0, 0, 0]  # a coplanar but separate patch
    p, n = np.vstack([a, b]), np.vstack([an, bn])

    def larger_part(idx):  # the two patches are the "connected components"
        left = idx[p[idx, 0] < 50]
        right = idx[p[idx, 0] >= 50]
        return left if len(left) >= len(right) else right

    det = ransac_planes(p, n, distance_threshold=0.05, min_support=100, component=larger_part)
    assert len(det) == 2 and all(len(d.inliers) == 500 for d in det)
    assert ransac_cylinders(p, n, distance_threshold=0.05, min_support=100) == []


def test_detect_rejects_bad_arguments():
    p = np.zeros((10, 3))
    n = np.tile([0, 0, 1.0], (10, 1))
    with pytest.raises(ValueError, match="distance_threshold"):
        detect_primitives(p, n, distance_threshold=0.0, min_support=1)
    with pytest.raises(ValueError, match="kinds"):
        detect_primitives(p, n, distance_threshold=0.1, min_support=1, kinds=("sphere",))
    with pytest.raises(ValueError, match="bands"):
        detect_primitives(p, n, distance_threshold=0.1, min_support=1, bands=0)
    with pytest.raises(PointCloudError, match="normals"):
        detect_primitives(p, n[:5], distance_threshold=0.1, min_support=1)
    with pytest.raises(PointCloudError, match="not finite"):
        fit_plane(np.full((5, 3), np.nan))


def test_detection_is_deterministic():
    rng = np.random.default_rng(10)
    p, n = _cylinder_points(rng, 800, np.zeros(3), np.array([0, 0, 1.0]), 4.0)
    d1 = detect_primitives(p, n, distance_threshold=0.02, min_support=100, seed=3)
    d2 = detect_primitives(p, n, distance_threshold=0.02, min_support=100, seed=3)
    assert len(d1) == len(d2) == 1
    assert np.array_equal(d1[0].inliers, d2[0].inliers)
    assert isinstance(d1[0].model, Cylinder) and not isinstance(d1[0].model, Plane)


# ------------------------------------------------- density, acceptance test


def _sphere_cap(rng, n, radius, half_angle_deg):
    """Points and outward normals uniform by area on a spherical cap about +z."""
    z = rng.uniform(np.cos(np.radians(half_angle_deg)), 1.0, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    nrm = np.column_stack([s * np.cos(phi), s * np.sin(phi), z])
    return radius * nrm, nrm


@pytest.mark.parametrize("n", [2000, 16000])
def test_cylinder_is_found_at_any_density(n):
    """Partners are drawn by distance, not by neighbour rank: a large cylinder
    (r = 60 mm) is found in a dense cloud too (24 nearest neighbours of 16,000
    points are ~1.5 mm apart: normals 1.4 deg apart, below the 10 deg a pair
    needs, so no hypothesis came from them before)."""
    rng = np.random.default_rng(11)
    p, nrm = _cylinder_points(rng, n, np.zeros(3), np.array([0, 0, 1.0]), 60.0, length=40, span=np.pi)
    det = ransac_cylinders(p, nrm, distance_threshold=0.5, min_support=0.05 * n, seed=0)
    assert len(det) == 1
    assert det[0].model.radius == pytest.approx(60.0, abs=1e-6)
    assert len(det[0].inliers) == n


def test_bending_of_a_plane_on_a_sphere_is_the_missing_curvature():
    """Normals of a sphere (radius R) deviate from a tangent plane by u / R
    (u in-plane offset): the linear trend explains all of it."""
    rng = np.random.default_rng(12)
    p, nrm = _sphere_cap(rng, 3000, 100.0, 8.0)
    plane = fit_plane(p, normals=nrm)
    bend, scatter = _bending(plane, p, nrm)
    q = p - p.mean(axis=0)
    u = q - np.outer(q @ plane.normal, plane.normal)
    # exact for small angles: tangent part of n is u / R
    assert bend == pytest.approx(np.sqrt((u * u).sum(axis=1).mean()) / 100.0, rel=0.02)
    assert scatter < 0.05 * bend
    flat, fn = _plane_points(rng, 2000, np.array([0, 0, 1.0]), 0.0)
    b0, s0 = _bending(fit_plane(flat), flat, _noisy_normals(rng, fn, 2.0))
    assert b0 < 0.1 * s0  # noise only: no trend


def test_no_plane_or_cylinder_on_a_dome():
    """A spherical cap (R 80 mm, 40 deg) holds neither a plane nor a cylinder:
    every band cut through it fails the residual or bending test."""
    rng = np.random.default_rng(13)
    p, nrm = _sphere_cap(rng, 4000, 80.0, 40.0)
    det = detect_primitives(p, nrm, distance_threshold=0.8, min_support=80, seed=0)
    assert det == []
    # without the test (median residual up to the whole band, any bending)
    loose = detect_primitives(p, nrm, distance_threshold=0.8, min_support=80, seed=0,
                              max_median_residual=1.0, max_bending=10.0)
    assert len(loose) >= 3


def test_two_parallel_planes_closer_than_the_band_are_separated():
    """Two parallel planes 1 mm apart with a 1.5 mm band: the first fit takes
    both (median residual ~0.5 mm, a third of the band); the band is halved,
    and each plane comes out alone and exact."""
    rng = np.random.default_rng(14)
    a, an = _plane_points(rng, 1500, np.array([0, 0, 1.0]), 0.0, (60, 60))
    b, bn = _plane_points(rng, 1500, np.array([0, 0, 1.0]), 1.0, (60, 60))
    b[:, 0] += 20.0
    p, nrm = np.vstack([a, b]), np.vstack([an, bn])
    det = ransac_planes(p, nrm, distance_threshold=1.5, min_support=300, seed=0)
    assert len(det) == 2
    offsets = sorted(abs(d.model.offset) for d in det)
    assert offsets[0] == pytest.approx(0.0, abs=1e-9) and offsets[1] == pytest.approx(1.0, abs=1e-9)
    assert sorted(len(d.inliers) for d in det) == [1500, 1500]
    merged = ransac_planes(p, nrm, distance_threshold=1.5, min_support=300, seed=0, bands=1)
    assert all(len(d.inliers) != 1500 for d in merged)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 1e-6))
def test_orthonormal_frame_is_the_cross_product_frame(v):
    """The scalar version against its definition: e1 = unit(helper x d) with helper the
    least-aligned coordinate axis, e2 = d x e1; right-handed and orthonormal."""
    d = np.asarray(v) / np.linalg.norm(v)
    e1, e2 = orthonormal_frame(np.asarray(v))
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    ref1 = np.cross(helper, d)
    ref1 /= np.linalg.norm(ref1)
    np.testing.assert_allclose(e1, ref1, atol=1e-14)
    np.testing.assert_allclose(e2, np.cross(d, ref1), atol=1e-14)
    np.testing.assert_allclose(np.cross(e1, e2), d, atol=1e-14)
    assert abs(e1 @ e2) < 1e-14 and abs(np.linalg.norm(e1) - 1) < 1e-14 and abs(np.linalg.norm(e2) - 1) < 1e-14
