"""The facet fallback of the B-Rep fit: faces no split fits become their mesh triangles."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from paramcad.brep import BRepConfig, fit_brep
from paramcad.brep.mesh import check_closed_mesh, mesh_topology
from paramcad.brep.refine import facet_mask, facet_patches
from paramcad.brep.segment import patch_is_disc, segment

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
