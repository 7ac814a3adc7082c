"""The facet fallback of the B-Rep fit: faces no split fits become their mesh triangles."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from paramcad.brep import BRepConfig, fit_brep
from paramcad.brep.mesh import check_closed_mesh, mesh_topology
from paramcad.brep.refine import facet_faces, facet_mask, facet_patches
from paramcad.brep.segmentation import patch_is_disc, segment

# a coarse icosphere: facets up to 0.44 mm from any smooth surface, so a fit with no
# split rounds leaves every patch over 0.05 mm
NO_SPLITS = dict(min_patches=20, max_patches=200, check_samples=5000, max_rounds=0)


def _coarse_sphere():
    m = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    return check_closed_mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))


def test_facet_patches_gives_each_triangle_its_own_exact_plane():
    v, f = _coarse_sphere()
    topo = mesh_topology(v, f)
    seg = segment(topo, BRepConfig(**NO_SPLITS))
    picked = np.array([0, 3])
    out = facet_patches(topo, seg, picked)
    faces = np.flatnonzero(np.isin(seg.labels, picked))
    assert out.n_patches == seg.n_patches - 2 + len(faces)
    # every faceted triangle is a patch of its own, a locked plane through its three vertices
    assert len(np.unique(out.labels[faces])) == len(faces)
    for face in faces:
        p = int(out.labels[face])
        assert out.kind(p) == "plane"
        plane = out.primitives[int(out.patch_primitive[p])]
        assert np.abs(plane.signed_distance(v[f[face]])).max() < 1e-9
        assert plane.normal @ topo.normals[face] > 0.999  # outward, as the mesh
    assert out.locked[faces].all()
    # the other patches keep their faces, in order
    rest = ~np.isin(seg.labels, picked)
    old, new = seg.labels[rest], out.labels[rest]
    assert all(len(np.unique(new[old == q])) == 1 for q in np.unique(old))
    assert np.all(np.diff(new[np.argsort(old, kind="stable")]) >= 0)
    assert patch_is_disc(topo, out.labels).all()
    mask = facet_mask(out, np.isin(np.arange(len(f)), faces))
    assert mask.sum() == len(faces) and set(np.flatnonzero(mask)) == set(out.labels[faces].tolist())
    assert facet_patches(topo, seg, []) is seg


def test_the_fallback_takes_the_faces_over_the_tolerance_within_its_share():
    v, f = _coarse_sphere()
    plain = fit_brep(v, f, BRepConfig(**NO_SPLITS, facet_rounds=0)).report
    assert plain.hausdorff > 0.3 and plain.n_facets == 0 and plain.facet_area_share == 0.0
    # unlimited, the whole mesh becomes its triangles: exact, valid, read back from STEP
    whole = fit_brep(v, f, BRepConfig(**NO_SPLITS, facet_max_share=1.0, facet_max_faces=1000)).report
    assert whole.n_facets == len(f) == whole.n_patches == whole.n_planes
    assert whole.facet_area_share == pytest.approx(1.0)
    assert whole.hausdorff < 1e-6 and whole.met and whole.step_valid
    # limited to 20 % of the area: the worst faces within it, no more, and the solid stays valid
    part = fit_brep(v, f, BRepConfig(**NO_SPLITS, facet_max_share=0.2, facet_max_faces=1000))
    rep = part.report
    assert 0 < rep.facet_area_share <= 0.2 + 1e-9 and 0 < rep.n_facets < len(f)
    assert rep.valid and rep.closed and rep.n_free_edges == 0 and abs(rep.volume_error) < 0.01
    assert "single-triangle facets" in rep.summary()


def test_facet_faces_takes_some_triangles_and_keeps_the_rest_discs():
    v, f = _coarse_sphere()
    topo = mesh_topology(v, f)
    seg = segment(topo, BRepConfig(**NO_SPLITS))
    n_f = np.bincount(seg.labels)
    p = int(np.argmax(n_f))
    faces = np.flatnonzero(seg.labels == p)
    picked = faces[: max(2, len(faces) // 3)]
    out = facet_faces(topo, seg, picked, BRepConfig(**NO_SPLITS))
    for face in picked:  # each picked triangle: a locked exact plane of its own
        q = int(out.labels[face])
        assert (out.labels == q).sum() == 1 and out.kind(q) == "plane" and out.locked[face]
        plane = out.primitives[int(out.patch_primitive[q])]
        assert np.abs(plane.signed_distance(v[f[face]])).max() < 1e-9
    rest = np.setdiff1d(faces, picked)
    assert not np.isin(out.labels[rest], out.labels[picked]).any()  # the remainder is no facet
    others = ~np.isin(seg.labels, [p])
    old, new = seg.labels[others], out.labels[others]
    assert all(len(np.unique(new[old == q])) == 1 for q in np.unique(old))
    assert patch_is_disc(topo, out.labels).all()
    assert facet_faces(topo, seg, []) is seg


def _dented_sphere():
    """A fine icosphere (r 30 mm, 5,120 triangles) with one vertex pushed in 0.4 mm: smooth but there."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    v = np.asarray(m.vertices, dtype=np.float64)
    v[0] *= 1.0 - 0.4 / 30.0
    return check_closed_mesh(v, np.asarray(m.faces, dtype=np.int64))


def test_the_fallback_takes_only_the_triangles_over_of_a_large_face():
    v, f = _dented_sphere()
    # facet_max_faces 0: no face is taken whole, only its triangles over the tolerance
    cfg = dict(NO_SPLITS, min_patches=40, max_patches=400, facet_max_faces=0)
    plain = fit_brep(v, f, BRepConfig(**cfg, facet_rounds=0)).report
    assert plain.hausdorff > 0.05 and not plain.met
    part = fit_brep(v, f, BRepConfig(**cfg))
    rep = part.report
    assert rep.met and rep.hausdorff < plain.hausdorff
    assert rep.valid and rep.closed and rep.n_free_edges == 0 and rep.step_valid
    # the facets lie around the dent (where the smoothed surface left the mesh), within the share
    seg = part.segmentation
    n_f = np.bincount(seg.labels)
    tri = np.flatnonzero(np.isin(seg.labels, np.flatnonzero(n_f == 1)))
    assert len(tri) == rep.n_facets > 0 and rep.facet_area_share <= 0.02
    assert np.linalg.norm(v[f[tri]].mean(axis=1) - v[0], axis=1).max() < 15.0
    off = fit_brep(v, f, BRepConfig(**cfg, facet_partial=False)).report
    assert off.n_facets == 0 and off.hausdorff == pytest.approx(plain.hausdorff)


@pytest.mark.parametrize("lift, expect_all", [(0.2, True), (0.01, False)])
def test_face_points_over_are_the_face_samples_off_the_mesh(lift, expect_all):
    from build123d import Face, Plane as BPlane

    from paramcad.brep.check import face_points_over

    box = trimesh.creation.box(extents=(40.0, 40.0, 10.0))  # top at z = 5 mm
    v, f = check_closed_mesh(np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64))
    topo = mesh_topology(v, f)
    face = Face.make_rect(20.0, 20.0, BPlane.XY.offset(5.0 + lift)).wrapped
    pts = face_points_over(face, topo, 400.0, float(topo.areas.sum()), 20_000, 0.05)
    if expect_all:  # every sample of a face 0.2 mm above the top lies 0.2 mm off the mesh
        assert len(pts) >= 16 and np.allclose(pts[:, 2], 5.2) and np.abs(pts[:, :2]).max() <= 10.0
    else:
        assert len(pts) == 0


def test_a_face_too_large_for_the_room_left_gives_its_triangles_over():
    """_facet_choice: a face small enough to take whole but larger than the room left under
    ``facet_max_share`` gives the triangles over the tolerance and their vertex neighbours
    instead; without ``facet_partial`` it is passed over. Planted distances: 0.1 mm on the
    triangles at the dent's vertex, 0 elsewhere."""
    from paramcad.brep import _facet_choice

    v, f = _dented_sphere()
    topo = mesh_topology(v, f)
    cfg = BRepConfig(**dict(NO_SPLITS, min_patches=40, max_patches=400), facet_max_faces=10_000)
    seg = segment(topo, cfg)
    tri_d = np.where((f == 0).any(axis=1), 0.1, 0.0)
    order = np.concatenate(seg.patch_faces())
    d_m2b = np.repeat(tri_d[order], 7)
    p = int(seg.labels[np.flatnonzero(tri_d)[0]])
    assert len(np.unique(seg.labels[tri_d > 0])) == 1  # the dent lies inside one patch
    per_patch = np.zeros(seg.n_patches)
    per_patch[p] = 0.1
    fp = np.flatnonzero(seg.labels == p)
    over = np.flatnonzero(tri_d > 0)
    ring = fp[np.isin(f[fp], f[over]).any(axis=1)]
    share = 0.5 * (topo.areas[ring].sum() + topo.areas[fp].sum()) / topo.areas.sum()  # between the two
    none = np.zeros(len(f), dtype=bool)
    roomy = _facet_choice(topo, seg, d_m2b, per_patch, none, dataclasses.replace(cfg, facet_max_share=1.0))
    assert set(roomy[0]) == set(fp) and roomy[1:] == (1, 0)  # room for it all: the whole face
    tight = _facet_choice(topo, seg, d_m2b, per_patch, none, dataclasses.replace(cfg, facet_max_share=share))
    assert set(tight[0]) == set(ring) and len(ring) < len(fp) and tight[1:] == (0, 1)
    off = _facet_choice(topo, seg, d_m2b, per_patch, none,
                        dataclasses.replace(cfg, facet_max_share=share, facet_partial=False))
    assert len(off[0]) == 0 and off[1:] == (0, 0)
