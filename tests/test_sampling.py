"""Tests of paramcad.sampling: tessellation, uniform surface sampling, exact samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from paramcad.errors import GeometryError, PointCloudError
from paramcad.measure.mesh import check_closed_outward
from paramcad.sampling import (
    sample_solid,
    sample_solid_exact,
    sample_surface,
    tessellate,
    tessellate_faces,
    triangle_areas,
    weld,
)

bd = pytest.importorskip("build123d")

R, H = 20.0, 50.0


@pytest.fixture(scope="module")
def cylinder():
    return bd.Cylinder(R, H)


def test_tessellate_box_is_closed_outward_and_exact():
    v, f = tessellate(bd.Box(30, 20, 10))
    vol = check_closed_outward(v, f)  # raises if open / inconsistent / inward
    assert vol == pytest.approx(6000.0, rel=1e-12)  # planar faces: exact
    assert triangle_areas(v, f).sum() == pytest.approx(2 * (600 + 300 + 200), rel=1e-12)
    assert v.dtype == np.float64 and f.dtype == np.int64 and f.shape[1] == 3


@pytest.mark.parametrize("deflection", [0.05, 0.01])
def test_tessellation_lies_within_deflection(cylinder, deflection):
    v, f = tessellate(cylinder, deflection=deflection, angular=0.5)
    check_closed_outward(v, f)
    r = np.hypot(v[:, 0], v[:, 1])
    side = np.abs(np.abs(v[:, 2]) - H / 2) > 1e-9
    np.testing.assert_allclose(r[side], R, atol=1e-9)  # vertices on the surface
    # triangle interiors: every point of a side triangle is within `deflection` of the cylinder
    t = v[f]
    cen = t.mean(axis=1)
    on_side = np.abs(np.abs(cen[:, 2]) - H / 2) > 1e-9
    gap = R - np.hypot(cen[on_side, 0], cen[on_side, 1])
    assert gap.min() >= -1e-9 and gap.max() <= deflection + 1e-9
    assert triangle_areas(v, f).sum() == pytest.approx(2 * math.pi * R * (R + H), rel=2 * deflection / R)


def test_finer_deflection_gives_more_triangles(cylinder):
    _, f1 = tessellate(bd.Cylinder(R, H), deflection=0.1)
    _, f2 = tessellate(bd.Cylinder(R, H), deflection=0.01)
    assert len(f2) > len(f1)


def test_sample_surface_uniform_and_deterministic():
    # two triangles, areas 1 and 3
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [3, 0, 0], [5, 0, 0], [3, 3, 0]], dtype=float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    p1, n1, i1 = sample_surface(v, f, 40_000, np.random.default_rng(0))
    p2, n2, i2 = sample_surface(v, f, 40_000, np.random.default_rng(0))
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(i1, i2)
    frac = np.mean(i1 == 1)
    assert frac == pytest.approx(0.75, abs=0.01)  # 3 / (1 + 3)
    np.testing.assert_allclose(n1, np.tile([0, 0, 1.0], (len(n1), 1)))
    # points lie inside their triangle (barycentric coordinates in [0, 1])
    t = v[f[i1]]
    e1, e2, d = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], p1 - t[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    a = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
    b = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
    assert (a >= -1e-12).all() and (b >= -1e-12).all() and (a + b <= 1 + 1e-12).all()
    # uniform inside a triangle: mean is the centroid
    np.testing.assert_allclose(p1[i1 == 1].mean(axis=0), t[i1 == 1][0].mean(axis=0), atol=0.02)


def test_sample_surface_normals_outward_on_closed_mesh():
    v, f = tessellate(bd.Sphere(10))
    p, n, _ = sample_surface(v, f, 2000, np.random.default_rng(1))
    assert (np.einsum("ij,ij->i", p, n) > 0).all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    # OCCT's chordal error on a sphere reaches 2 x the deflection (module docstring)
    assert np.abs(np.linalg.norm(p, axis=1) - 10).max() <= 2.1 * 0.05


def test_sample_solid_convenience(cylinder):
    p, n = sample_solid(cylinder, 500, seed=3)
    q, _ = sample_solid(cylinder, 500, seed=3)
    assert p.shape == (500, 3) and n.shape == (500, 3)
    np.testing.assert_array_equal(p, q)


def test_sample_solid_exact_on_true_surface(cylinder):
    fms = tessellate_faces(cylinder, 0.5, 0.5)  # coarse mesh: chordal points would be 0.5 mm off
    p, n, k, _ = sample_solid_exact(fms, 5000, np.random.default_rng(0))
    side = np.abs(np.abs(p[:, 2]) - H / 2) > 1e-9
    np.testing.assert_allclose(np.hypot(p[side, 0], p[side, 1]), R, atol=1e-9)
    radial = np.c_[p[side, :2] / R, np.zeros(side.sum())]
    np.testing.assert_allclose(n[side], radial, atol=1e-9)  # exact outward normals
    np.testing.assert_allclose(k[side], 1 / R, rtol=1e-12)
    np.testing.assert_allclose(k[~side], 0.0, atol=1e-12)
    np.testing.assert_allclose(n[~side, 2], np.sign(p[~side, 2]), atol=1e-12)


def test_sample_solid_exact_generic_surface_path():
    # a torus goes through the pointwise BRepLProp path
    t = bd.Torus(30, 5)
    p, n, k, _ = sample_solid_exact(tessellate_faces(t, 0.1, 0.3), 2000, np.random.default_rng(0))
    rho = np.hypot(p[:, 0], p[:, 1])
    np.testing.assert_allclose(np.hypot(rho - 30, p[:, 2]), 5.0, atol=1e-7)
    centre = np.c_[p[:, :2] * (30 / rho)[:, None], np.zeros(len(p))]
    np.testing.assert_allclose(n, (p - centre) / 5.0, atol=1e-6)
    np.testing.assert_allclose(k, 1 / 5.0, rtol=1e-6)  # |k_max| of a torus tube is 1 / r


def test_weld_merges_duplicates():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [3, 5, 4], [1, 3, 4]])  # last one is degenerate after welding
    vw, fw, kept = weld(v, f)
    assert len(vw) == 4
    np.testing.assert_array_equal(kept, [0, 1])
    assert len(fw) == 2


def test_bad_inputs(cylinder):
    v, f = tessellate(cylinder)
    rng = np.random.default_rng(0)
    with pytest.raises(PointCloudError, match="n must"):
        sample_surface(v, f, 0, rng)
    with pytest.raises(PointCloudError, match="rng"):
        sample_surface(v, f, 10, 0)  # type: ignore[arg-type]
    with pytest.raises(PointCloudError, match="faces"):
        sample_surface(v, f.astype(float), 10, rng)
    with pytest.raises(PointCloudError, match="vertices"):
        sample_surface(v[:, :2], f, 10, rng)
    with pytest.raises(GeometryError, match="deflection"):
        tessellate(cylinder, deflection=-1.0)
    with pytest.raises(GeometryError, match="None"):
        tessellate(None)
    with pytest.raises(GeometryError):
        tessellate("not a shape")


def _read_brep(path):
    from OCP.BRep import BRep_Builder
    from OCP.BRepTools import BRepTools
    from OCP.TopoDS import TopoDS_Shape

    shape = TopoDS_Shape()
    assert BRepTools.Read_s(shape, str(path), BRep_Builder())
    return shape


def test_a_face_brepmesh_leaves_empty_is_meshed_coarser(monkeypatch):
    """A B-spline face of a fitted 2,048-point motor can (15 mm^2, 8 edges; stored as
    a .brep) that BRepMesh leaves without triangles at 0.02, 0.08 and 0.32 mm: it is
    meshed at 64 x 0.02 = 1.28 mm, the deflection is reported, and its nodes lie on
    the surface. Without the retries it raises, naming the face and its surface type."""
    from pathlib import Path

    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt
    from OCP.TopAbs import TopAbs_EDGE

    import paramcad.sampling as S

    path = Path(__file__).parent / "fixtures" / "untriangulable_bspline_face.brep"
    (fm,) = tessellate_faces(_read_brep(path), 0.02)
    assert fm.deflection == pytest.approx(0.02 * S.RETRY_DEFLECTION_FACTORS[-1])
    assert len(fm.triangles) > 0 and np.isfinite(fm.nodes).all()
    surf = BRep_Tool.Surface_s(fm.face)
    d = [GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, p)), surf).LowerDistance() for p in fm.nodes[::5]]
    # nodes on the edges lie on their 3D curves: within the edges' tolerance of the surface
    assert max(d) <= BRep_Tool.MaxTolerance_s(fm.face, TopAbs_EDGE) + 1e-9
    assert np.median(d) < 1e-6
    monkeypatch.setattr(S, "RETRY_DEFLECTION_FACTORS", ())
    with pytest.raises(GeometryError, match=r"face 0 .*BSplineSurface.*0\.02 mm"):
        tessellate_faces(_read_brep(path), 0.02)


def test_faces_report_the_asked_deflection(cylinder):
    assert {fm.deflection for fm in tessellate_faces(cylinder, 0.3, 0.5)} == {0.3}
