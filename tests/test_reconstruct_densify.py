"""Tangent-disc densification: analytic oracles (planes, spheres, a two-skin wall) and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paramcad.errors import PointCloudError
from paramcad.reconstruct.densify import densify_points, local_quadrics, same_side_radii


def _plane_cloud(n: int, normal: np.ndarray, offset: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    normal = normal / np.linalg.norm(normal)
    a = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(normal, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-50, 50, (n, 2))
    return offset * normal + uv[:, :1] * e1 + uv[:, 1:] * e2, np.tile(normal, (n, 1))


@settings(max_examples=25, deadline=None)
@given(
    normal=st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    offset=st.floats(-100, 100, allow_nan=False),
    n=st.integers(200, 900),
)
def test_points_stay_on_a_plane_and_reach_the_target(normal, offset, n):
    normal = np.asarray(normal)
    p, nrm = _plane_cloud(n, normal, offset)
    q, qn = densify_points(p, nrm, target_points=4000)
    unit = normal / np.linalg.norm(normal)
    assert len(q) >= 4000 and len(q) % n == 0
    assert np.array_equal(q[:n], p)  # the inputs come first, unmoved
    assert np.abs(q @ unit - offset).max() < 1e-9
    assert np.allclose(qn, unit)


def _sphere(n: int, radius: float, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    nrm = np.random.default_rng(seed).normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return radius * nrm, nrm


def test_sphere_points_lie_within_the_tangent_plane_bound():
    radius = 30.0
    p, nrm = _sphere(2048, radius)
    r = same_side_radii(p, nrm)
    q, _ = densify_points(p, nrm, target_points=16_384, quadric=False)
    assert len(q) == 8 * 2048
    # a point at r from the tangency point is sqrt(R^2 + r^2) - R <= r^2 / (2 R) off the sphere
    off = np.linalg.norm(q, axis=1) - radius
    assert off.min() > -1e-9 and off.max() <= r.max() ** 2 / (2 * radius) + 1e-9
    # and each disc stays within its radius of its source
    src = np.tile(p, (8, 1))
    assert np.linalg.norm(q - src, axis=1).max() <= r.max() + 1e-9


@pytest.mark.parametrize("radius", [10.0, 30.0, 80.0])
def test_quadric_discs_follow_a_sphere(radius):
    """Oracle: h = -(u^2 + v^2) / (2R) on a sphere; the quadric discs lie on it to a third-order
    error (tangent plane: r^2 / (2R)) and carry its normals."""
    p, nrm = _sphere(2048, radius)
    coef = local_quadrics(p, nrm)
    assert np.allclose(np.median(coef, axis=0), [-0.5 / radius, 0.0, -0.5 / radius], rtol=0.02, atol=1e-4 / radius)
    r = same_side_radii(p, nrm)
    q, qn = densify_points(p, nrm, target_points=16_384)
    off = np.abs(np.linalg.norm(q, axis=1) - radius)
    assert np.median(off) < 0.05 * np.median(r) ** 2 / (2 * radius)  # 20 x better than the plane
    assert off.max() < 0.25 * r.max() ** 2 / (2 * radius)
    radial = q / np.linalg.norm(q, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((qn * radial).sum(axis=1), -1, 1))).max() < 0.5


def test_quadric_discs_follow_a_cylinder_and_keep_its_straight_direction():
    """Cylinder R 20 along z: curvature 1/R around, 0 along the axis; points stay at R."""
    rng = np.random.default_rng(4)
    ang, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(-60, 60, 3000)
    nrm = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    p = 20.0 * nrm + np.stack([0 * z, 0 * z, z], axis=1)
    q, qn = densify_points(p, nrm, target_points=12_000)
    keep = np.abs(q[:, 2]) < 50  # away from the open ends
    rad = np.hypot(q[keep, 0], q[keep, 1])
    r = same_side_radii(p, nrm)
    assert np.abs(rad - 20.0).max() < 0.2 * r.max() ** 2 / 40.0
    assert np.abs(qn[keep, 2]).max() < 0.02


def test_a_box_edge_does_not_bend_the_discs():
    """Faces of a box meet at 90 deg: the other face's points are not same-side neighbours, so
    every disc stays flat in its own face."""
    rng = np.random.default_rng(5)
    pts, nrms = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            uv = rng.uniform(-20, 20, (400, 2))
            q = np.insert(uv, axis, sign * 20.0, axis=1)
            pts.append(q)
            nrms.append(np.tile(np.insert(np.zeros(2), axis, sign), (400, 1)))
    p, nrm = np.vstack(pts), np.vstack(nrms)
    q, qn = densify_points(p, nrm, target_points=9600)
    face_axis = np.argmax(np.abs(qn), axis=1)
    on_face = np.abs(np.abs(q[np.arange(len(q)), face_axis]) - 20.0)
    assert on_face.max() < 1e-9 and np.allclose(np.abs(qn).max(axis=1), 1.0)


def test_the_other_skin_of_a_thin_wall_does_not_shrink_the_disc():
    """Two skins 1 mm apart, sampled every ~4 mm with opposite normals: the disc
    radius follows the same skin's spacing, not the 1 mm to the other skin."""
    top, n_top = _plane_cloud(400, np.array([0, 0, 1.0]), 0.5, seed=2)
    bottom, n_bot = _plane_cloud(400, np.array([0, 0, 1.0]), -0.5, seed=3)
    p = np.vstack([top, bottom])
    nrm = np.vstack([n_top, -n_bot])
    r = same_side_radii(p, nrm, rank=3, radius_factor=0.6, max_radius=100.0)
    from scipy.spatial import cKDTree

    d_same = cKDTree(top).query(top, 4)[0][:, 3]
    assert np.allclose(r[:400], 0.6 * d_same)
    assert np.median(r) > 1.0  # the cross-wall neighbours (~1 mm) would give 0.6 mm or less
    q, qn = densify_points(p, nrm, target_points=3200)
    top_new = qn[:, 2] > 0
    assert np.abs(q[top_new, 2] - 0.5).max() < 1e-9 and np.abs(q[~top_new, 2] + 0.5).max() < 1e-9


def test_radius_is_capped_by_the_spacing():
    p, nrm = _plane_cloud(300, np.array([0, 1.0, 0]), 0.0)
    p[0] = [500.0, 0.0, 500.0]  # an isolated point
    r = same_side_radii(p, nrm, max_radius=3.0)
    from scipy.spatial import cKDTree

    spacing = np.median(cKDTree(p).query(p, 2)[0][:, 1])
    assert r.max() <= 3.0 * spacing + 1e-12


def test_large_clouds_are_returned_unchanged():
    p, nrm = _plane_cloud(500, np.array([1.0, 1.0, 0]), 2.0)
    q, qn = densify_points(p, nrm, target_points=500)
    assert q.shape == p.shape and np.array_equal(q, p)
    assert np.allclose(np.linalg.norm(qn, axis=1), 1.0)


@pytest.mark.parametrize(
    "points, normals, match",
    [
        (np.full((10, 3), np.nan), np.ones((10, 3)), "non-finite"),
        (np.zeros((10, 3)), np.ones((9, 3)), "does not match"),
        (np.random.default_rng(0).normal(size=(10, 3)), np.zeros((10, 3)), "zero-length"),
        (np.zeros((0, 3)), np.zeros((0, 3)), "points"),
    ],
)
def test_bad_input_raises(points, normals, match):
    with pytest.raises(PointCloudError, match=match):
        densify_points(points, normals)


def test_bad_settings_raise():
    p, nrm = _plane_cloud(100, np.array([0, 0, 1.0]), 0.0)
    with pytest.raises(ValueError, match="target_points"):
        densify_points(p, nrm, target_points=0)
    with pytest.raises(ValueError, match="rank"):
        same_side_radii(p, nrm, neighbours=4, rank=5)
    with pytest.raises(ValueError, match="max_bend"):
        densify_points(p, nrm, target_points=400, max_bend=0.0)


def test_config_bounds_are_named():
    from paramcad.errors import SpecError
    from paramcad.reconstruct import DensifyConfig, HandleConfig

    with pytest.raises(SpecError, match="target_points"):
        DensifyConfig(target_points=0)
    with pytest.raises(SpecError, match="radius_factor"):
        DensifyConfig(radius_factor=-1.0)
    with pytest.raises(SpecError, match="loop_factor"):
        HandleConfig(loop_factor=0.0)
