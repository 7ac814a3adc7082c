"""Loop subdivision of meshes too coarse for the B-Rep tolerance: the sagitta estimate and the rule."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from paramcad.errors import GeometryError, SpecError
from paramcad.reconstruct import SubdivisionConfig, edge_sagitta, subdivide_coarse
from paramcad.reconstruct.checks import check_mesh


def test_sagitta_of_a_cube_is_the_arc_height_over_the_centroid_chord():
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    s = edge_sagitta(box.vertices, box.faces)
    c = box.triangles_center[box.face_adjacency]
    d = np.linalg.norm(c[:, 0] - c[:, 1], axis=1)
    right = box.face_adjacency_angles > 1.0  # the 12 cube edges: normals at 90 deg
    assert right.sum() == 12 and np.allclose(s[~right], 0.0, atol=1e-12)
    np.testing.assert_allclose(s[right], d[right] * (np.pi / 2) / 8, rtol=1e-12)


def test_sagitta_of_a_sphere_is_d_squared_over_8r():
    r = 20.0
    s = trimesh.creation.icosphere(3, radius=r)
    sag = edge_sagitta(s.vertices, s.faces)
    c = s.triangles_center[s.face_adjacency]
    d = np.linalg.norm(c[:, 0] - c[:, 1], axis=1)
    rc = np.linalg.norm(c, axis=2).mean(axis=1)  # the centroids' sphere, a little inside r
    ratio = sag / (d * d / (8 * rc))  # face normals are not quite radial on an icosphere: per edge +-30 %
    assert abs(ratio.mean() - 1.0) < 0.01 and 0.6 < ratio.min() and ratio.max() < 1.3


def test_a_fine_sphere_is_left_alone_and_a_coarse_one_is_subdivided():
    fine = trimesh.creation.icosphere(4, radius=40.0)  # 2 mm faces on R 40: sagitta ~0.01 mm
    v, f, info = subdivide_coarse(fine.vertices, fine.faces)
    assert info["iterations"] == 0 and info["stopped"] == "fine" and np.array_equal(v, fine.vertices)
    coarse = trimesh.creation.icosphere(2, radius=10.0)  # 2.5 mm faces on R 10: ~0.08 mm
    v, f, info = subdivide_coarse(coarse.vertices, coarse.faces)
    assert info["iterations"] == 1 and len(f) == 4 * len(coarse.faces) == info["faces_after"]
    assert info["share_after"] < info["share_before"] and info["share_before"] > 0.8
    check_mesh(v, f)  # closed, manifold, outward
    assert np.abs(np.linalg.norm(v, axis=1) - 10.0).max() < 0.6  # Loop stays near the sphere


def test_the_face_limit_and_the_iteration_limit_stop_it():
    coarse = trimesh.creation.icosphere(1, radius=10.0)
    _, f, info = subdivide_coarse(coarse.vertices, coarse.faces, max_faces=4 * len(coarse.faces) - 1)
    assert info["stopped"] == "max_faces" and len(f) == len(coarse.faces)
    _, f, info = subdivide_coarse(coarse.vertices, coarse.faces, max_iterations=2)
    assert info["iterations"] == 2 and len(f) == 16 * len(coarse.faces)


def test_bad_settings_raise():
    s = trimesh.creation.icosphere(1)
    with pytest.raises(GeometryError, match="max_sagitta"):
        subdivide_coarse(s.vertices, s.faces, max_sagitta=0.0)
    with pytest.raises(SpecError, match="SubdivisionConfig"):
        SubdivisionConfig(max_share=1.5)
