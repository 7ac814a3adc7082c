"""Snapping planar and cylindrical regions: analytic oracles (noisy box, cylinder, sphere) and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from paramcad.errors import GeometryError
from paramcad.reconstruct.snap import averaged_vertex_normals, snap_to_primitives


def _noisy(mesh: trimesh.Trimesh, sigma: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    return v + rng.normal(0, sigma, v.shape), np.asarray(mesh.faces, dtype=np.int64)


def _box(extents=(40.0, 30.0, 20.0), subdiv: int = 4) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    for _ in range(subdiv):
        m = m.subdivide()
    return m


def test_a_noisy_box_snaps_back_onto_its_six_faces():
    ext = np.array([40.0, 30.0, 20.0])
    v, f = _noisy(_box(tuple(ext)), 0.02)
    out, info = snap_to_primitives(v, f, distance=0.1)
    assert sorted(info["primitives"]) == ["plane"] * 6
    assert 0.5 < info["snapped"] < 1.0 and info["max_move"] <= 0.1
    moved = np.linalg.norm(out - v, axis=1) > 0
    # a snapped vertex lies on its face plane (within the plane fit's error, far below the noise)
    face_dist = np.min(np.abs(np.abs(out[moved]) - ext / 2), axis=1)
    assert np.median(face_dist) < 0.003 and face_dist.max() < 0.01
    # the vertices near an edge of the box (the rims) stay where they were
    near_edge = (np.abs(np.abs(v) - ext / 2) < 1.0).sum(axis=1) >= 2
    assert not moved[near_edge].any()


def test_a_noisy_cylinder_keeps_its_radius_and_a_sphere_is_left_alone():
    cyl = trimesh.creation.cylinder(radius=15.0, height=60.0, sections=128)
    cyl = cyl.subdivide_to_size(1.5)
    v, f = _noisy(cyl, 0.02, seed=1)
    out, info = snap_to_primitives(v, f, distance=0.1, min_area=0.05)
    assert "cylinder" in info["primitives"]
    side = (np.abs(out[:, 2]) < 25.0) & (np.linalg.norm(out - v, axis=1) > 0)
    assert side.sum() > 0.3 * len(v)
    r, r0 = np.hypot(out[side, 0], out[side, 1]), np.hypot(v[side, 0], v[side, 1])
    assert abs(r.mean() - 15.0) < 0.01  # a 128-gon's flats sag 0.0045 mm below its corners
    assert r.std() < 0.5 * r0.std()  # the 0.02 mm noise is gone but for the fitted axis's tilt
    sph = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    vs, fs = _noisy(sph, 0.02, seed=2)
    out_s, info_s = snap_to_primitives(vs, fs, distance=0.1)
    assert info_s["snapped"] < 0.05  # no plane or cylinder covers 1 % of a sphere within 0.1 mm


def test_averaged_normals_are_unit_and_smoother():
    v, f = _noisy(_box(), 0.05, seed=3)
    m = trimesh.Trimesh(v, f, process=False)
    raw, avg = averaged_vertex_normals(m, 0.0), averaged_vertex_normals(m, 5.0)
    assert np.allclose(np.linalg.norm(avg, axis=1), 1.0)
    centre = np.all(np.abs(v) < np.array([18, 13, 11]), axis=1) & (v[:, 2] > 9.9)  # the +z face, off its rim
    tilt = lambda n: np.degrees(np.arccos(np.clip(n[centre, 2], -1, 1)))  # noqa: E731
    assert np.median(tilt(avg)) < 0.5 * np.median(tilt(raw))
    # the box's edges are creases: the averaged normals of the faces beside them stay axis-aligned
    assert np.median(np.abs(avg).max(axis=1)) > 0.999


@pytest.mark.parametrize(
    "vertices, faces, kw, match",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), {}, "vertices"),
        (np.full((3, 3), np.nan), np.array([[0, 1, 2]]), {}, "vertices"),
        (np.eye(3), np.array([[0, 1, 5]]), {}, "faces"),
        (np.eye(3), np.array([[0, 1, 2]]), {"distance": 0.0}, "distance"),
        (np.eye(3), np.array([[0, 1, 2]]), {"min_area": 1.5}, "min_area"),
    ],
)
def test_bad_input_raises(vertices, faces, kw, match):
    with pytest.raises(GeometryError, match=match):
        snap_to_primitives(vertices, faces, **kw)
