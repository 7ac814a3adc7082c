"""Small-handle removal: tori and a plate with holes (analytic waists), and the no-op cases."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from paramcad.reconstruct.handles import cut_loops, genus, remove_small_handles, small_handle_loops
from paramcad.reconstruct.poisson import face_components


def _torus(minor: float = 3.0):
    m = trimesh.creation.torus(20.0, minor, major_sections=64, minor_sections=24)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _plate_with_holes(radius: float = 1.5):
    import manifold3d as mf

    plate = mf.Manifold.cube((40.0, 20.0, 2.0), center=True)
    for x in (-10.0, 10.0):
        plate = plate - mf.Manifold.cylinder(4.0, radius, radius, 48, center=True).translate((x, 0.0, 0.0))
    mesh = plate.refine_to_length(1.0).to_mesh()
    return np.asarray(mesh.vert_properties[:, :3], dtype=np.float64), np.asarray(mesh.tri_verts, dtype=np.int64)


def _closed_ok(v, f):
    m = trimesh.Trimesh(v, f, process=False)
    return m.is_watertight and m.is_winding_consistent and face_components(f, len(v)).max() == 0 and m.volume > 0


def test_genus_of_sphere_torus_and_plate():
    s = trimesh.creation.icosphere(3)
    assert genus(s.vertices, s.faces) == 0
    assert genus(*_torus()) == 1
    assert genus(*_plate_with_holes()) == 2


def test_torus_waist_is_found_and_cut_once():
    v, f = _torus(3.0)  # waist 2 pi 3 = 18.85 mm
    loops = small_handle_loops(v, f, 25.0)
    assert loops and loops[0][0] == pytest.approx(2 * np.pi * 3.0, rel=0.02)
    nv, nf, info = remove_small_handles(v, f, 25.0)
    assert info["genus_before"] == 1 and info["genus_after"] == 0 and genus(nv, nf) == 0
    assert info["loops_cut"] == 1 and info["loops_left"] >= 1  # the parallel waists are left uncut
    assert _closed_ok(nv, nf)
    # a capped torus keeps its volume within the cap's thin slab
    assert trimesh.Trimesh(nv, nf, process=False).volume == pytest.approx(trimesh.Trimesh(v, f).volume, rel=0.05)


def test_handles_wider_than_max_loop_stay():
    v, f = _torus(3.0)
    nv, nf, info = remove_small_handles(v, f, 15.0)
    assert info["genus_after"] == 1 and info["loops_cut"] == 0
    assert np.array_equal(nv, v) and np.array_equal(nf, f)


def test_plate_holes_never_leave_a_crossing_cap():
    """Sharp-rimmed holes: the shortest loops run along the rim, and a cap there can cross the
    plate's face; such loops stay uncut. Whatever is cut leaves a closed mesh without crossings."""
    from paramcad.reconstruct.checks import self_intersecting_pairs

    v, f = _plate_with_holes(1.5)  # waists 9.4 mm
    vol = trimesh.Trimesh(v, f, process=False).volume
    nv, nf, info = remove_small_handles(v, f, 14.0)
    assert info["genus_before"] == 2 and info["genus_after"] == 2 - info["loops_cut"] and info["loops_cut"] >= 1
    assert _closed_ok(nv, nf) and len(self_intersecting_pairs(nv, nf)) == 0
    filled = trimesh.Trimesh(nv, nf, process=False).volume - vol
    assert 0 < filled <= 2 * np.pi * 1.5**2 * 2.0 * 1.05  # at most the two holes' volume


def test_genus_zero_mesh_is_returned_unchanged():
    s = trimesh.creation.icosphere(3, radius=10.0)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    nv, nf, info = remove_small_handles(v, f, 50.0)
    assert info["genus_before"] == info["genus_after"] == 0 and info["rounds"] == 0
    assert np.array_equal(nv, v) and np.array_equal(nf, f)


def test_cut_opens_two_boundary_loops():
    v, f = _torus(3.0)
    (_, loop), *_ = small_handle_loops(v, f, 25.0)
    cv, cf, sides = cut_loops(v, f, [loop])
    assert len(sides) == 1 and len(cv) == len(v) + len(loop) and np.array_equal(cf.shape, f.shape)
    e = np.sort(np.concatenate([cf[:, [0, 1]], cf[:, [1, 2]], cf[:, [2, 0]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    assert (count == 1).sum() == 2 * len(loop) and set(count) <= {1, 2}


def test_open_mesh_is_left_alone():
    v, f = _torus(3.0)
    nv, nf, info = remove_small_handles(v, f[1:], 25.0)
    assert "skipped" in info and np.array_equal(nf, f[1:])
