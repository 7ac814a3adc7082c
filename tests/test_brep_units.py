"""paramcad.brep building blocks: mesh checks, B-spline numerics, segmentation, OCCT agreement."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from paramcad.brep import BRepConfig, fit_brep
from paramcad.brep.bspline import (
    CurveFit,
    basis_matrix,
    chord_parameters,
    clamped_knots,
    fit_curve,
    fit_height_field,
    fitted_knots,
    greville,
)
from paramcad.brep.assemble import _occ_curve2d, _occ_curve3d, _occ_surface, _pcurve
from paramcad.brep.fit import fit_geometry, wire_crossings
from paramcad.brep.mesh import check_closed_mesh, mesh_topology, mesh_volume_area, refine_longest_edges
from paramcad.brep.cells import gauss_map_areas, scale_normals
from paramcad.brep.segmentation import extract_borders, patch_is_disc, segment
from paramcad.errors import GeometryError


def _icosphere(subdivisions: int = 3, radius: float = 30.0):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


SMALL = BRepConfig(min_patches=20, max_patches=200, check_samples=5000)


# ------------------------------------------------------------ mesh checks


def test_check_closed_mesh_names_what_failed():
    v, f = _icosphere(1)
    check_closed_mesh(v, f)
    cases = [
        ((np.empty((0, 3)), np.empty((0, 3), dtype=int)), "empty"),
        ((np.where(np.arange(len(v))[:, None] == 3, np.nan, v), f), "not finite"),
        ((v, f[1:]), "not closed"),
        ((v, f[:, ::-1]), "outward"),
        ((v, np.vstack([f[:1, [0, 2, 1]], f[1:]])), "oriented consistently"),
        ((v, f.astype(float)), "integer"),
        ((v, f + len(v)), "indices"),
        ((v[:, :2], f), "shape"),
    ]
    for (vv, ff), msg in cases:
        with pytest.raises(GeometryError, match=msg):
            check_closed_mesh(vv, ff)
    # two spheres touching at one vertex: closed and oriented, but not manifold there
    vb = 2 * v[0] - v  # point reflection through vertex 0 (reverses orientation)
    fb = f[:, ::-1] + len(v)
    fb[fb == len(v)] = 0
    v2 = np.vstack([v, vb])
    f2 = np.vstack([f, fb])
    with pytest.raises(GeometryError, match="manifold"):
        check_closed_mesh(v2, f2)


def test_fit_brep_rejects_bad_meshes():
    v, f = _icosphere(1)
    with pytest.raises(GeometryError, match="not closed"):
        fit_brep(v, f[:-1])
    with pytest.raises(GeometryError, match="empty"):
        fit_brep(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    bad = v.copy()
    bad[0, 0] = np.inf
    with pytest.raises(GeometryError, match="not finite"):
        fit_brep(bad, f)


def test_config_validation():
    with pytest.raises(ValueError, match="tolerance"):
        BRepConfig(tolerance=0.0)
    with pytest.raises(ValueError, match="min_patches"):
        BRepConfig(min_patches=600, max_patches=500)
    with pytest.raises(ValueError, match="degree_cap"):
        BRepConfig(degree_cap=5)
    assert BRepConfig().inlier_distance == pytest.approx(0.03)
    with pytest.raises(ValueError, match="patch_budget"):
        BRepConfig(patch_budget="area")
    with pytest.raises(ValueError, match="normal_scale"):
        BRepConfig(normal_scale=-1.0)
    with pytest.raises(ValueError, match="extra_patches"):
        BRepConfig(extra_patches=float("nan"))


def test_refine_longest_edges_keeps_the_surface():
    import build123d as bd

    from paramcad.sampling import tessellate

    v, f = tessellate(bd.Box(40, 20, 10), 0.05)
    v2, f2 = refine_longest_edges(v, f, 3.0)
    v2, f2 = check_closed_mesh(v2, f2)
    t = mesh_topology(v2, f2)
    assert np.linalg.norm(v2[t.edges[:, 0]] - v2[t.edges[:, 1]], axis=1).max() <= 3.0
    vol, area = mesh_volume_area(v2, f2)
    assert vol == pytest.approx(8000.0, rel=1e-12) and area == pytest.approx(2 * (800 + 400 + 200), rel=1e-12)


# ------------------------------------------------------------- B-splines


def _slow_basis(t: float, knots: np.ndarray, p: int, i: int) -> float:
    """Cox-de Boor recursion, one function at one parameter (reference)."""
    if p == 0:
        last = knots[i + 1] == knots[-1] and t == knots[-1] and knots[i] < knots[i + 1]
        return 1.0 if (knots[i] <= t < knots[i + 1]) or last else 0.0
    a = 0.0 if knots[i + p] == knots[i] else (t - knots[i]) / (knots[i + p] - knots[i]) * _slow_basis(t, knots, p - 1, i)
    b = 0.0
    if knots[i + p + 1] != knots[i + 1]:
        b = (knots[i + p + 1] - t) / (knots[i + p + 1] - knots[i + 1]) * _slow_basis(t, knots, p - 1, i + 1)
    return a + b


@pytest.mark.parametrize("n,p", [(4, 3), (7, 3), (5, 2), (6, 1)])
def test_basis_matrix_matches_recursion(n, p):
    knots = fitted_knots(np.sort(np.random.default_rng(n).uniform(0, 1, 12)), n, p)
    knots[0], knots[-1] = 0.0, 1.0
    t = np.linspace(0, 1, 23)
    fast = basis_matrix(t, knots, p, n)
    slow = np.array([[_slow_basis(x, knots, p, i) for i in range(n)] for x in t])
    assert np.allclose(fast, slow, atol=1e-12)
    assert np.allclose(fast.sum(axis=1), 1.0) and (fast >= -1e-15).all()


def test_greville_gives_the_identity():
    k = clamped_knots(7, 3, -2.0, 5.0)
    g = greville(k, 3, 7)
    t = np.linspace(-2, 5, 31)
    assert np.allclose(basis_matrix(t, k, 3, 7) @ g, t, atol=1e-12)


@settings(max_examples=25)
@given(st.integers(0, 10_000), st.integers(2, 9))
def test_curve_fit_is_affine_invariant(seed, n):
    """Data on a plane give poles on that plane (the property that keeps plane edges exact)."""
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    x = rng.normal(0, 10, (12, 3))
    x -= np.outer(x @ normal - 3.0, normal)
    t = chord_parameters(x)
    for tan in (None, ((x[1] - x[0]) / np.linalg.norm(x[1] - x[0]), (x[-1] - x[-2]) / np.linalg.norm(x[-1] - x[-2]))):
        cf = fit_curve(x, t, n, 3, tangents=tan)
        assert np.abs(cf.poles @ normal - 3.0).max() < 1e-8
        assert np.allclose(cf(np.array([0.0, 1.0])), x[[0, -1]], atol=1e-9)


def test_curve_tangent_constraint():
    t = np.linspace(0, 1, 30)
    x = np.column_stack([t, np.sin(2 * t), t**2])
    d = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    cf = fit_curve(x, t, 6, 3, tangents=(d, None))
    lead = cf.poles[1] - cf.poles[0]
    assert np.linalg.norm(np.cross(lead, d)) < 1e-12 and lead @ d > 0


def test_height_field_reproduces_a_plane_and_a_quadric():
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-5, 5, (2, 400))
    box = (-5.5, 5.5, -5.5, 5.5)
    hf = fit_height_field(u, v, 0.3 * u - 0.2 * v + 1.0, np.ones(400), box, 6, 6)
    uu, vv = rng.uniform(-5, 5, (2, 50))
    assert np.abs(hf(uu, vv) - (0.3 * uu - 0.2 * vv + 1.0)).max() < 1e-6
    hq = fit_height_field(u, v, 0.02 * (u * u + v * v), np.ones(400), box, 4, 4, smoothing=0.0)
    assert np.abs(hq(uu, vv) - 0.02 * (uu * uu + vv * vv)).max() < 1e-9


# ---------------------------------------------- numpy geometry == OCCT geometry


def _sphere_result():
    v, f = _icosphere(3)
    topo = mesh_topology(*check_closed_mesh(v, f))
    seg = segment(topo, SMALL)
    return topo, seg, fit_geometry(topo, seg, SMALL)


@pytest.fixture(scope="module")
def sphere_parts():
    return _sphere_result()


def test_occt_evaluates_our_curves_and_surfaces(sphere_parts):
    from OCP.gp import gp_Pnt2d

    topo, seg, geo = sphere_parts
    t = np.linspace(0, 1, 11)
    for eg in geo.edges[:40]:
        oc = _occ_curve3d(eg.curve)
        ours = eg.curve(t)
        occ = np.array([[oc.Value(float(x)).X(), oc.Value(float(x)).Y(), oc.Value(float(x)).Z()] for x in t])
        assert np.abs(ours - occ).max() < 1e-9
    for p, fg in enumerate(geo.faces[:20]):
        surf = _occ_surface(fg)
        uv = fg.to_uv(topo.centroids[seg.labels == p])
        ours = fg.evaluate(uv)
        occ = np.array([[q.X(), q.Y(), q.Z()] for q in (surf.Value(float(a), float(b)) for a, b in uv)])
        assert np.abs(ours - occ).max() < 1e-9
        # a pcurve is the exact image of its 3D curve on planes and height fields
        b, _ = seg.loops[p][0]
        pc, _ = _pcurve(fg, geo.edges[b].curve)
        pc_occ = _occ_curve2d(pc)
        q = pc_occ.Value(0.37)
        assert np.allclose([q.X(), q.Y()], pc(np.array([0.37]))[0], atol=1e-9)
        assert isinstance(q, gp_Pnt2d)


def _torus(R: float = 30.0, r: float = 10.0, n: int = 96, m: int = 48):
    m_ = trimesh.creation.torus(major_radius=R, minor_radius=r, major_sections=n, minor_sections=m)
    return np.asarray(m_.vertices, dtype=np.float64), np.asarray(m_.faces, dtype=np.int64)


@pytest.mark.parametrize("radius", [0.0, 2.0, 5.0])
def test_gauss_map_area_is_the_total_absolute_curvature(radius):
    """Oracles: integral |K| dA = 4 pi on a convex surface (sphere, box), 8 pi on a torus
    (4 pi of positive and 4 pi of negative curvature), at any normal scale."""
    box = trimesh.creation.box(extents=(40.0, 30.0, 20.0)).subdivide().subdivide().subdivide()
    for (v, f), want in ((_icosphere(3), 4 * np.pi), (_torus(), 8 * np.pi),
                         ((np.asarray(box.vertices, float), np.asarray(box.faces, np.int64)), 4 * np.pi)):
        topo = mesh_topology(*check_closed_mesh(v, f))
        g = gauss_map_areas(topo, scale_normals(topo, radius))
        assert g.min() >= 0 and g.sum() == pytest.approx(want, rel=0.03), (len(f), radius)


def test_scale_normals_averages_noise_and_keeps_planes_and_spheres():
    v, f = _icosphere(4)
    topo = mesh_topology(*check_closed_mesh(v, f))
    assert np.array_equal(scale_normals(topo, 0.0), topo.normals)
    radial = topo.centroids / np.linalg.norm(topo.centroids, axis=1, keepdims=True)
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", scale_normals(topo, 3.0), radial), -1, 1)))
    assert err.max() < 1.0  # averaging over 3 mm of a 30 mm sphere keeps the normals radial
    # radial noise of 0.1 mm on 1.6 mm edges tilts face normals by degrees; the averaged field far less
    rng = np.random.default_rng(0)
    vn = v * (1 + rng.normal(0, 0.1, (len(v), 1)) / 30.0)
    noisy = mesh_topology(*check_closed_mesh(vn, f))
    raw = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", noisy.normals, radial), -1, 1)))
    avg = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", scale_normals(noisy, 3.0), radial), -1, 1)))
    assert np.median(avg) < 0.5 * np.median(raw)
    box = trimesh.creation.box(extents=(40.0, 30.0, 20.0)).subdivide().subdivide()
    bt = mesh_topology(*check_closed_mesh(np.asarray(box.vertices, float), np.asarray(box.faces, np.int64)))
    inner = (np.abs(bt.centroids) < np.array([20, 15, 10]) - 6).sum(axis=1) == 2  # 6 mm from every edge
    assert np.allclose(scale_normals(bt, 1.0)[inner], bt.normals[inner], atol=1e-12)


def test_the_patch_budget_does_not_count_face_noise_as_curvature():
    """A noisy sphere: the turning rate of raw face normals asks for many times the patches of
    the clean one; the Gauss map of the scale-averaged normals stays near 4 pi / cone."""
    from dataclasses import replace

    from paramcad.brep.segmentation import _allocate

    v, f = _icosphere(5, radius=30.0)
    rng = np.random.default_rng(1)
    vn = v * (1 + rng.normal(0, 0.05, (len(v), 1)) / 30.0)
    topo = mesh_topology(*check_closed_mesh(vn, f))
    one = np.zeros(len(f), dtype=np.int64)
    kinds = np.array([-1])
    cfg = BRepConfig(min_patches=1, max_patches=100_000, patch_margin=0.0)
    old = _allocate(topo, one, kinds, replace(cfg, normal_scale=0.0, patch_budget="curvature"),
                    scale_normals(topo, 0.0))[0]
    new = _allocate(topo, one, kinds, cfg, scale_normals(topo, cfg.normal_scale))[0]
    cone = 2 * np.pi * (1 - np.cos(np.radians(cfg.max_patch_normal_deg) / 2))
    assert new == pytest.approx(4 * np.pi / cone, rel=0.1)
    assert old > 3 * new


def test_segmentation_gives_discs_and_consistent_borders(sphere_parts):
    topo, seg, _ = sphere_parts
    assert SMALL.min_patches <= seg.n_patches <= SMALL.max_patches
    assert patch_is_disc(topo, seg.labels).all()
    # each border: one patch on each side of its first edge, ends at corners
    corners = set(seg.corners.tolist())
    for bd in seg.borders:
        assert bd.left != bd.right
        assert int(bd.vertices[0]) in corners and int(bd.vertices[-1]) in corners
        a, b = bd.vertices[0], bd.vertices[1]
        he = np.flatnonzero((topo.faces == a).any(axis=1) & (topo.faces == b).any(axis=1))
        assert set(seg.labels[he].tolist()) == {bd.left, bd.right}
    # every border is used by exactly its two patches, once forward, once reversed
    use: dict[int, list[tuple[int, bool]]] = {}
    for p, loop in enumerate(seg.loops):
        for b, fwd in loop:
            use.setdefault(b, []).append((p, fwd))
    for b, bd in enumerate(seg.borders):
        assert sorted(use[b]) == sorted([(bd.left, True), (bd.right, False)])
    # consecutive borders of a loop meet at a corner
    for loop in seg.loops:
        ends = []
        for b, fwd in loop:
            v = seg.borders[b].vertices
            ends.append((v[0], v[-1]) if fwd else (v[-1], v[0]))
        for (s0, e0), (s1, e1) in zip(ends, ends[1:] + ends[:1]):
            assert e0 == s1
    # re-extraction is deterministic
    c2, b2, l2 = extract_borders(topo, seg.labels)
    assert np.array_equal(c2, seg.corners) and l2 == seg.loops


def test_small_sphere_end_to_end():
    """An icosphere (edges 2.35 mm, facets up to 0.034 mm deep), only 20+ patches."""
    v, f = _icosphere(4)
    r = fit_brep(v, f, SMALL)
    rep = r.report
    assert rep.valid and rep.closed and rep.n_solids == 1 and rep.n_free_edges == 0
    assert rep.n_patches == len(r.faces) == len(r.kinds)
    assert abs(rep.volume_error) < 0.005 and abs(rep.area_error) < 0.005
    assert rep.mesh_to_brep.n_points == 7 * len(f)
    assert sum(rep.mesh_to_brep.histogram) == rep.mesh_to_brep.n_points
    assert rep.seconds.total >= rep.seconds.fit > 0
    assert rep.met, rep.summary()


def test_step_round_trip_of_a_valid_solid_and_patches_at_triangle_centroids():
    from paramcad.brep.mesh import mesh_topology
    from paramcad.brep.roundtrip import patches_at, step_round_trip

    v, f = _icosphere(4)
    r = fit_brep(v, f, SMALL)
    assert r.report.step_valid is True and r.report.met
    rt = step_round_trip(r.solid)
    assert rt.valid and rt.uncertainty is None and rt.broken_centroids.shape == (0, 3)  # OCCT's own choice
    topo = mesh_topology(v, f)
    pick = np.array([0, len(f) // 2, len(f) - 1])
    labels = r.segmentation.labels
    assert np.array_equal(patches_at(v[f[pick]].mean(axis=1) * 1.001, topo, labels), np.unique(labels[pick]))
    assert patches_at(np.zeros((0, 3)), topo, labels).size == 0


def test_a_face_that_breaks_read_back_from_step_takes_a_repair_round(monkeypatch):
    """The best solid goes through STEP; the patch whose face breaks there is repaired, and a solid
    that survives is preferred; one that never does is reported (step_valid False, not met)."""
    import sys

    from paramcad.brep.roundtrip import RoundTrip

    brep = sys.modules["paramcad.brep"]  # the package, whose names fit_brep looks up
    v, f = _icosphere(4)
    plain = fit_brep(v, f, SMALL).report
    sent = []
    spot = v[f[0]].mean(axis=0)

    def first_breaks(solid):
        sent.append(solid)
        return RoundTrip(len(sent) > 1, None, np.zeros((0, 3)) if len(sent) > 1 else spot[None])

    monkeypatch.setattr(brep, "step_round_trip", first_breaks)
    r = fit_brep(v, f, SMALL)
    assert len(sent) == 2 and sent[0] is not sent[1] and r.solid is sent[1]
    assert r.report.step_valid is True and r.report.rounds == plain.rounds + 1
    assert r.report.n_patches != plain.n_patches  # the patch at ``spot`` was split or merged
    monkeypatch.setattr(brep, "step_round_trip", lambda solid: RoundTrip(False, None, spot[None]))
    rep = fit_brep(v, f, SMALL).report
    assert rep.step_valid is False and not rep.met and rep.valid
    assert rep.rounds >= plain.rounds + SMALL.repair_rounds  # every repair tried, then the best kept
    # broken where no face points at a patch (an invalid shell, no solid): no repair round repeats the solid
    monkeypatch.setattr(brep, "step_round_trip", lambda solid: RoundTrip(False, None, np.zeros((0, 3))))
    blind = fit_brep(v, f, SMALL).report
    assert blind.step_valid is False and blind.rounds == plain.rounds and blind.n_patches == plain.n_patches
    off = fit_brep(v, f, dataclasses.replace(SMALL, step_check=False)).report
    assert off.step_valid is None and off.met


def _built_of(r):
    from OCP.BRep import BRep_Tool

    from paramcad.brep.assemble import BuiltSolid

    return BuiltSolid(r.solid, r.faces, tuple(BRep_Tool.Surface_s(f) for f in r.faces), (), 0.0, np.zeros(0))


def test_healed_solid_matches_the_read_back_faces_to_the_patches_or_gives_none():
    from paramcad.brep.check import volume_area
    from paramcad.brep.roundtrip import healed_solid, step_round_trip

    v, f = _icosphere(4)
    r = fit_brep(v, f, SMALL)
    rt = step_round_trip(r.solid)
    assert rt.valid and rt.solid is not None and rt.solid is not r.solid
    h = healed_solid(_built_of(r), rt.solid)
    assert h is not None and h.solid is rt.solid and len(h.faces) == len(r.faces) == r.report.n_patches
    assert len(h.edges) == r.report.n_edges and h.max_edge_tolerance == pytest.approx(h.edge_tolerances.max())
    # the reader rebuilds pcurves of border curves off their surface (test_brep: -1.2e-4 in area)
    assert volume_area(h.solid) == pytest.approx(volume_area(r.solid), rel=2e-4)
    reordered = dataclasses.replace(_built_of(r), faces=r.faces[1:] + r.faces[:1])
    assert healed_solid(reordered, rt.solid) is None  # face 0 is not patch 0's any more: no guess
    assert healed_solid(dataclasses.replace(_built_of(r), faces=r.faces[:-1]), rt.solid) is None


def test_healed_solid_matches_planes_and_a_concave_cylinder():
    pytest.importorskip("gmsh")
    import build123d as bd

    from paramcad.brep.meshing import gmsh_mesh
    from paramcad.brep.roundtrip import healed_solid, step_round_trip

    v, f = gmsh_mesh(bd.Box(40, 30, 12) - bd.Cylinder(8, 12), 1.0)
    r = fit_brep(v, f)
    assert r.report.n_cylinders >= 1 and r.report.n_planes >= 6, r.report.summary()
    rt = step_round_trip(r.solid)
    assert rt.valid and healed_solid(_built_of(r), rt.solid) is not None


def _box_shell(reverse: int | None = None, drop: int | None = None):
    from OCP.BRep import BRep_Builder
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.TopoDS import TopoDS_Shell

    from paramcad.brep.roundtrip import _subshapes

    faces = _subshapes(BRepPrimAPI_MakeBox(10.0, 20.0, 30.0).Shape())
    shell, builder = TopoDS_Shell(), BRep_Builder()
    builder.MakeShell(shell)
    for i, face in enumerate(faces):
        if i != drop:
            builder.Add(shell, face.Reversed() if i == reverse else face)
    return shell


def test_misoriented_faces_finds_a_reversed_face_and_an_open_border():
    from paramcad.brep.roundtrip import _broken_centroids, misoriented_faces

    assert misoriented_faces(_box_shell()) == []
    bad = misoriented_faces(_box_shell(reverse=2))
    assert 2 in bad and len(bad) == 5  # the face and its 4 neighbours: every shared edge runs the same way twice
    assert len(misoriented_faces(_box_shell(drop=0))) == 4  # the neighbours of the hole own an edge alone
    assert _broken_centroids(_box_shell(reverse=2)).shape == (5, 3)
    assert _broken_centroids(_box_shell()).shape == (0, 3)


def test_a_solid_invalid_in_memory_that_reads_back_valid_is_returned_healed(monkeypatch):
    """fit_brep returns (and measures) the read-back solid when its own is invalid and the
    STEP file's is valid; where the faces do not match, the fitted solid stays."""
    import sys

    from paramcad.brep.check import topology_status

    brep = sys.modules["paramcad.brep"]
    v, f = _icosphere(4)
    monkeypatch.setattr(brep, "_invalid_faces", lambda built: [0])  # every round "finds" face 0 invalid
    r = fit_brep(v, f, SMALL)
    rep = r.report
    assert rep.step_healed and rep.step_valid is True and "healed" in rep.summary()
    assert rep.valid and rep.closed and rep.n_solids == 1 and rep.n_free_edges == 0
    assert topology_status(r.solid)[0]  # the returned solid itself is BRepCheck-valid
    assert r.faces[0] is not None and len(r.faces) == rep.n_patches
    assert rep.hausdorff < 0.5 and abs(rep.volume_error) < 0.005
    monkeypatch.setattr(brep, "healed_solid", lambda built, solid: None)
    kept = fit_brep(v, f, SMALL).report
    assert not kept.step_healed and kept.step_valid is True


def _plant_stubborn_face(monkeypatch, brep) -> None:
    """Plant BRepCheck's verdict in ``brep`` (the package module): the patch holding mesh
    face 0 is "invalid" while it has more than one triangle."""
    state: dict = {}
    real_build = brep.build_solid

    def spy_build(seg, geo, **kw):
        state["seg"] = seg
        return real_build(seg, geo, **kw)

    def stubborn(built):
        labels = state["seg"].labels
        return [int(labels[0])] if (labels == labels[0]).sum() > 1 else []

    monkeypatch.setattr(brep, "build_solid", spy_build)
    monkeypatch.setattr(brep, "_invalid_faces", stubborn)


def test_a_face_that_stays_invalid_after_the_repairs_becomes_facets(monkeypatch):
    """Once ``repair_rounds`` are used up, a face BRepCheck still rejects becomes its triangles,
    each a plane face (``facet_repairs``); without that last resort the solid stays invalid in
    memory and only the STEP reader's healing makes it valid. BRepCheck's verdict is planted:
    the patch holding mesh face 0 is "invalid" while it has more than one triangle."""
    import sys

    brep = sys.modules["paramcad.brep"]
    v, f = _icosphere(4)
    _plant_stubborn_face(monkeypatch, brep)
    config = dataclasses.replace(SMALL, repair_rounds=1, step_check=False)
    r = fit_brep(v, f, config)
    labels = r.segmentation.labels
    assert (labels == labels[0]).sum() == 1 and r.kinds[labels[0]] == "plane"  # face 0 is a facet now
    assert r.report.n_facets >= 4 and r.report.valid and not r.report.step_healed
    assert r.report.hausdorff < 0.5 and abs(r.report.volume_error) < 0.005
    kept = fit_brep(v, f, dataclasses.replace(config, facet_repairs=0))
    labels = kept.segmentation.labels
    assert (labels == labels[0]).sum() > 1 and kept.report.n_facets < r.report.n_facets  # the "invalid" face stays
    with pytest.raises(ValueError, match="facet_repairs"):
        dataclasses.replace(SMALL, facet_repairs=-1)


def test_a_repair_that_changes_nothing_is_not_repeated(monkeypatch):
    """A repair round that leaves the invalid face on the same triangles is not repeated
    ``repair_rounds`` times: the next build finds the same face and its triangles become
    facets at once. The repair is planted as a no-op (a copy of the segmentation)."""
    import sys

    brep = sys.modules["paramcad.brep"]
    v, f = _icosphere(4)
    calls: list[bool] = []
    real_refine = brep._refine
    _plant_stubborn_face(monkeypatch, brep)

    def no_op_repair(topo, seg, patches, config, split_analytic=False, **kw):
        calls.append(bool(kw.get("lock")))
        return dataclasses.replace(seg) if kw.get("lock") else real_refine(topo, seg, patches, config, split_analytic, **kw)

    monkeypatch.setattr(brep, "_refine", no_op_repair)
    r = fit_brep(v, f, dataclasses.replace(SMALL, step_check=False, facet_max_share=0.05))  # the patch: 2.9 %
    assert calls.count(True) == 1 < SMALL.repair_rounds  # one repair, then the facets
    labels = r.segmentation.labels
    assert (labels == labels[0]).sum() == 1 and r.kinds[labels[0]] == "plane"



def test_a_read_back_repair_that_changes_nothing_is_not_repeated(monkeypatch):
    """The same rule for faces that break read back from STEP: the repair (planted as a no-op)
    runs once, then the broken face's triangles become facets, not ``repair_rounds`` repeats of
    the same solid. The reader's verdict is planted: the face at mesh face 0 always breaks."""
    import sys

    from paramcad.brep.roundtrip import RoundTrip

    brep = sys.modules["paramcad.brep"]
    v, f = _icosphere(4)
    spot = v[f[0]].mean(axis=0)
    calls: list[bool] = []
    faceted: list[np.ndarray] = []
    real_refine, real_facets = brep._refine, brep.facet_faces

    def no_op_repair(topo, seg, patches, config, split_analytic=False, **kw):
        calls.append(bool(kw.get("lock")))
        return dataclasses.replace(seg) if kw.get("lock") else real_refine(topo, seg, patches, config, split_analytic, **kw)

    def spy_facets(topo, seg, tri, *args):
        faceted.append(np.asarray(tri))
        return real_facets(topo, seg, tri, *args)

    monkeypatch.setattr(brep, "_refine", no_op_repair)
    monkeypatch.setattr(brep, "facet_faces", spy_facets)
    monkeypatch.setattr(brep, "step_round_trip", lambda solid: RoundTrip(False, None, spot[None]))
    r = fit_brep(v, f, dataclasses.replace(SMALL, facet_max_share=0.05))
    assert len(faceted) == 1 and 0 in faceted[0] and len(faceted[0]) > 1  # the patch at face 0, as facets
    # one repair of the patch, one of the facet that breaks in its place, each found stuck after
    assert calls.count(True) == 2 < SMALL.repair_rounds
    assert r.report.step_valid is False and not r.report.met

def test_solid_with_an_internal_void_gets_two_shells():
    pytest.importorskip("gmsh")
    import build123d as bd

    from paramcad.brep.meshing import gmsh_mesh

    v, f = gmsh_mesh(bd.Box(40, 30, 20) - bd.Box(20, 10, 10), 3.0)
    rep = fit_brep(v, f).report
    assert rep.valid and rep.closed and rep.n_solids == 1 and rep.n_shells == 2 and rep.n_free_edges == 0
    assert rep.volume_brep == pytest.approx(40 * 30 * 20 - 20 * 10 * 10, rel=1e-9)
    assert rep.n_planes == rep.n_patches and rep.hausdorff < 1e-6


# ------------------------------------------------------ borders on the mesh


def test_chain_neighbourhood_projects_like_trimesh_closest_point():
    """Points near a chain go to their closest mesh point (oracle: trimesh over the whole mesh)."""
    from paramcad.brep.chain_surface import chain_neighbourhood, vertex_neighbours
    from paramcad.brep.fit import _vertex_normals

    v, f = _icosphere(3)
    topo = mesh_topology(*check_closed_mesh(v, f))
    mesh = trimesh.Trimesh(v, f, process=False)
    # a chain: a shortest vertex path across a quarter of the sphere
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    e = topo.edges
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(v), len(v)))
    a, b = int(np.argmax(v[:, 0])), int(np.argmax(v[:, 1]))
    _, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
    chain = [b]
    while chain[-1] != a:
        chain.append(int(pred[chain[-1]]))
    chain = np.array(chain[::-1])
    assert len(chain) > 5
    vn = _vertex_normals(topo)
    near = chain_neighbourhood(topo, chain, vn, vertex_neighbours(topo))
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(chain) - 1, 200)
    w = rng.random((200, 1))
    x = (1 - w) * v[chain[idx]] + w * v[chain[idx + 1]] + rng.normal(0.0, 0.3, (200, 3))
    ours = near.project(x)
    oracle, dist, _ = trimesh.proximity.closest_point(mesh, x)
    assert np.allclose(np.linalg.norm(ours - x, axis=1), dist, atol=1e-9)
    assert np.abs(trimesh.proximity.signed_distance(mesh, ours)).max() < 1e-9
    nrm = near.normal_at(x)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert np.all((nrm * x).sum(1) > 0)  # outward on a sphere about the origin


def test_corners_stay_near_their_mesh_vertex(sphere_parts):
    """A free-form corner moves onto its 2-ring quadric by at most CORNER_MOVE * tolerance
    (on the coarse icosphere the quadric lies up to 0.0102 mm off, so the clamp acts)."""
    from paramcad.brep.fit import CORNER_MOVE

    topo, seg, geo = sphere_parts
    moved = np.linalg.norm(geo.corner_points - topo.vertices[seg.corners], axis=1)
    assert moved.max() <= CORNER_MOVE * SMALL.tolerance + 1e-12


def test_border_curves_and_surfaces_follow_the_mesh():
    """Icosphere, 2.35 mm edges, facets up to 0.034 mm deep: the border curves lie within the
    accept bound (0.8 * tolerance) of the mesh, most within their own 0.6 * 0.8 * tolerance, and
    every patch bound is within the tolerance. With the curves moved onto one cubic of each chain's
    neighbourhood (the first version) the curves were up to 0.050 mm off (13 % within 0.024 mm)
    and the patch bounds up to 0.086 mm."""
    from paramcad.metrics import point_to_surface

    v, f = _icosphere(4)
    topo = mesh_topology(*check_closed_mesh(v, f))
    seg = segment(topo, SMALL)
    geo = fit_geometry(topo, seg, SMALL)
    tol = SMALL.tolerance
    t = np.linspace(0.0, 1.0, 41)
    d = point_to_surface(np.vstack([e.curve(t) for e in geo.edges]), topo.vertices, topo.faces)
    per_curve = d.reshape(len(geo.edges), len(t)).max(axis=1)
    assert per_curve.max() <= SMALL.accept_fraction * tol, per_curve.max()
    assert np.mean(per_curve <= 0.6 * SMALL.accept_fraction * tol) >= 0.75
    assert geo.bounds.max() <= tol, geo.bounds.max()


def test_surface_cache_returns_the_same_fits(sphere_parts):
    """A second fit_geometry with the cache of the first fits nothing again and gives the same curves and surfaces."""
    topo, seg, geo = sphere_parts
    cache: dict = {}
    first = fit_geometry(topo, seg, SMALL, cache=cache)
    n = len(cache)
    assert n >= sum(fg.kind == "bspline" for fg in first.faces)
    again = fit_geometry(topo, seg, SMALL, cache=cache)
    assert len(cache) == n
    for a, b, c in zip(geo.faces, first.faces, again.faces):
        assert a.kind == b.kind == c.kind
        if a.kind == "bspline":
            assert np.array_equal(a.poles(), b.poles()) and c is b
    assert len(first.edges) == len(geo.edges) == len(again.edges)
    assert np.array_equal(geo.corner_points, first.corner_points)
    assert np.array_equal(geo.corner_points, again.corner_points)
    for a, b, c in zip(geo.edges, first.edges, again.edges):
        # the same curve with a cache as without, and again from the filled cache
        for x in (b, c):
            assert np.array_equal(a.curve.poles, x.curve.poles) and np.array_equal(a.curve.knots, x.curve.knots)


def test_build_solid_cache_gives_the_same_edges(sphere_parts):
    """build_solid with a cache (the pcurves and gaps of one fit's builds) gives the edge
    tolerances it gives without, and a second build from the filled cache adds nothing."""
    from paramcad.brep.assemble import build_solid

    topo, seg, geo = sphere_parts
    plain = build_solid(seg, geo)
    cache: dict = {}
    first = build_solid(seg, geo, cache=cache)
    n = len(cache)
    assert n == 2 * len(seg.borders)
    again = build_solid(seg, geo, cache=cache)
    assert len(cache) == n
    assert np.array_equal(plain.edge_tolerances, first.edge_tolerances)
    assert np.array_equal(first.edge_tolerances, again.edge_tolerances)


def test_wire_crossings_cache_follows_the_curves(sphere_parts):
    """A planted crossing is found with and without the cache, and the cache does not hide a changed curve."""
    topo, seg, geo = sphere_parts
    curves = [eg.curve for eg in geo.edges]
    cache: dict = {}
    assert wire_crossings(seg, geo.faces, curves) == wire_crossings(seg, geo.faces, curves, cache) == set()
    p = next(q for q, loop in enumerate(seg.loops) if len(loop) >= 4)
    b1, b2 = seg.loops[p][0][0], seg.loops[p][2][0]  # two borders of one face that do not meet
    centre = topo.centroids[seg.labels == p].mean(axis=0)
    far = curves[b2](np.array([0.5]))[0]
    far = far + 0.5 * (far - centre)  # beyond b2, outside the face
    a, z = curves[b1](np.array([0.0, 1.0]))
    planted = list(curves)
    planted[b1] = CurveFit(np.array([a, far, z]), np.array([0.0, 0.0, 0.5, 1.0, 1.0]), 1)
    found = wire_crossings(seg, geo.faces, planted)
    assert (min(b1, b2), max(b1, b2)) in found
    assert wire_crossings(seg, geo.faces, planted, cache) == found
    assert wire_crossings(seg, geo.faces, curves, cache) == set()


def test_mesh_to_brep_cache_gives_the_same_distances(sphere_parts):
    """The per-patch cache of mesh -> B-Rep distances returns the uncached figures, and is keyed by the surface."""
    from dataclasses import replace

    from paramcad.brep.assemble import build_solid
    from paramcad.brep.check import mesh_to_brep

    topo, seg, geo = sphere_parts
    built = build_solid(seg, geo)
    # exact projections as well (every sample over 0), then the bound alone (the moved surface below)
    exact = mesh_to_brep(topo, seg, geo, built.surfaces, 0.05, exact_above=0.0)
    assert np.array_equal(exact[0], mesh_to_brep(topo, seg, geo, built.surfaces, 0.05, exact_above=0.0, cache={})[0])
    plain = mesh_to_brep(topo, seg, geo, built.surfaces, 0.05, exact_above=1e9)
    cache: dict = {}
    first = mesh_to_brep(topo, seg, geo, built.surfaces, 0.05, exact_above=1e9, cache=cache)
    assert len(cache) == seg.n_patches
    again = mesh_to_brep(topo, seg, geo, built.surfaces, 0.05, exact_above=1e9, cache=cache)
    assert len(cache) == seg.n_patches
    for a, b, c in zip(plain, first, again):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    # a moved surface is a new key: its distances are measured again
    p = next(q for q, fg in enumerate(geo.faces) if fg.kind == "bspline")
    faces = list(geo.faces)
    faces[p] = replace(faces[p], origin=faces[p].origin + 0.1 * faces[p].normal)
    moved = replace(geo, faces=tuple(faces))
    d, per, _ = mesh_to_brep(topo, seg, moved, built.surfaces, 0.05, exact_above=1e9, cache=cache)
    assert len(cache) == seg.n_patches + 1
    assert abs(per[p] - 0.1) < 0.1 and per[p] != plain[1][p]


def test_a_face_that_stays_invalid_is_merged_not_split_again(monkeypatch):
    """fit_brep's repair: an invalid patch is split; when the faces of one of its halves
    are reported invalid again, that patch is merged whole into a neighbour instead
    (``dissolve``), and a patch too small to split is merged at once. BRepCheck's verdict
    is replaced by a planted one (the real invalid faces come from noisy Poisson meshes)."""
    import paramcad.brep as B

    v, f = _icosphere(3)
    calls: list[dict] = []
    real_refine = B._refine
    state: dict = {}

    def fake_invalid(built):
        seg = state["seg"]
        if len(calls) == 0:  # first: the largest patch
            n_f = np.bincount(seg.labels)
            state["faces"] = np.flatnonzero(seg.labels == int(np.argmax(n_f)))
            return [int(np.argmax(n_f))]
        if len(calls) == 1:  # then: one of its halves
            return [int(seg.labels[state["faces"][0]])]
        return []

    def spy_refine(topo, seg, patches, config, split_analytic=False, **kw):
        calls.append({"patches": np.asarray(patches), "dissolve": kw.get("dissolve"), "seg": seg})
        new = real_refine(topo, seg, patches, config, split_analytic, **kw)
        state["seg"] = new
        return new

    real_build = B.build_solid

    def spy_build(seg, geo, **kw):
        state["seg"] = seg
        return real_build(seg, geo, **kw)

    monkeypatch.setattr(B, "_invalid_faces", fake_invalid)
    monkeypatch.setattr(B, "_refine", spy_refine)
    monkeypatch.setattr(B, "build_solid", spy_build)
    r = fit_brep(v, f, dataclasses.replace(SMALL, max_rounds=0))
    repairs = [c for c in calls if c["dissolve"] is not None]
    assert len(repairs) == 2
    first, second = repairs
    assert len(first["dissolve"]) == 0  # a large patch, never repaired: split
    assert list(second["dissolve"]) == list(second["patches"])  # on repaired faces: merged
    assert r.report.valid


def test_a_folded_invalid_face_is_cut_by_its_facing_sides(monkeypatch):
    """fit_brep's repair of an invalid face that folds over its mean plane (some triangle
    facing away from its mean normal): the patch is cut into its facing pieces (``unfold``)
    instead of being split by 2-means or merged, and no piece folds. The fold is a real
    one (a sphere with a vertex pulled through to 40 % of the radius, every disc accepted
    by the segmentation, whose own cut of folds is off); BRepCheck's first verdict is
    replaced by the folded patches."""
    import paramcad.brep as B
    from paramcad.brep.mesh import mesh_topology
    from paramcad.brep.folds import folded_patches

    v, f = _icosphere(3)
    v[0] *= 0.4  # a deep dimple: its 5 faces turn by more than 90 deg from their neighbours
    topo = mesh_topology(v, f)
    calls: list[dict] = []
    real_refine, real_invalid = B._refine, B._invalid_faces
    state: dict = {}

    def planted_invalid(built):
        if not calls:
            state["folded"] = folded_patches(topo, state["seg"].labels)
            state["faces"] = np.isin(state["seg"].labels, state["folded"])
            return [int(q) for q in state["folded"]]
        return real_invalid(built)

    def spy_refine(topo_, seg, patches, config, split_analytic=False, **kw):
        calls.append({"patches": np.asarray(patches), "unfold": kw.get("unfold"), "dissolve": kw.get("dissolve")})
        new = real_refine(topo_, seg, patches, config, split_analytic, **kw)
        calls[-1]["new"] = new
        return new

    real_build = B.build_solid

    def spy_build(seg, geo, **kw):
        state["seg"] = seg
        return real_build(seg, geo, **kw)

    monkeypatch.setattr(B, "_invalid_faces", planted_invalid)
    monkeypatch.setattr(B, "_refine", spy_refine)
    monkeypatch.setattr(B, "build_solid", spy_build)
    fit_brep(v, f, dataclasses.replace(SMALL, max_rounds=0, spread_rounds=0, unfold_patches=False))
    assert len(state["folded"]) >= 1  # the dimple folds the patch that holds it
    first = next(c for c in calls if c["unfold"] is not None)
    assert sorted(first["unfold"]) == sorted(state["folded"]) and not np.isin(first["dissolve"], state["folded"]).any()
    new = first["new"]
    pieces = np.unique(new.labels[state["faces"]])
    assert len(pieces) > len(state["folded"]) and not len(folded_patches(topo, new.labels, pieces))
    assert new.locked is not None and new.locked[state["faces"]].all()


def test_the_segmentation_cuts_folded_patches():
    """With ``unfold_patches`` (the default) no free-form patch of the segmentation folds,
    also where the disc loop accepts every disc (the dimpled sphere above); without it
    the dimple's patch folds."""
    from paramcad.brep.mesh import mesh_topology
    from paramcad.brep.folds import folded_patches
    from paramcad.brep.segmentation import patch_is_disc, segment

    v, f = _icosphere(3)
    v[0] *= 0.4
    topo = mesh_topology(v, f)
    cfg = dataclasses.replace(SMALL, spread_rounds=0)
    off = segment(topo, dataclasses.replace(cfg, unfold_patches=False))
    assert len(folded_patches(topo, off.labels, np.flatnonzero(off.patch_primitive < 0))) >= 1
    on = segment(topo, cfg)
    assert not len(folded_patches(topo, on.labels, np.flatnonzero(on.patch_primitive < 0)))
    assert patch_is_disc(topo, on.labels).all() and on.n_patches > off.n_patches


def _polyline_curve(points) -> CurveFit:
    """A degree-1 CurveFit through the points (a chain), uniform parameters."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    inner = np.linspace(0.0, 1.0, n)[1:-1]
    return CurveFit(pts, np.concatenate([[0.0, 0.0], inner, [1.0, 1.0]]), 1)


def test_face_crossings_finds_a_curve_that_crosses_itself():
    """face_crossings reports (b, b) for a curve that loops in the face's plane (a figure
    of eight), nothing for a simple one; neighbouring segments that share a point do not count."""
    from paramcad.brep.borders import face_crossings
    from paramcad.brep.geometry import FaceGeometry

    fg = FaceGeometry("bspline", np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), -1)
    loop = _polyline_curve([[0, 0, 0], [2, 2, 0.3], [2, 0, 0.1], [0, 2, 0.0]])  # crosses at (1, 1)
    simple = _polyline_curve([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]])
    curves = [loop, simple]
    assert face_crossings(fg, [0], curves) == {(0, 0)}
    assert face_crossings(fg, [1], curves) == set()
    far = _polyline_curve([[10, 0, 0], [12, 0, 0]])
    assert face_crossings(fg, [1, 2], [loop, simple, far]) == set()
    assert face_crossings(fg, [0, 2], [loop, simple, far]) == {(0, 0)}


def test_frame_candidates_untangle_chains_that_cross_in_the_mean_plane():
    """Two chains leaving a shared corner cross in the xy plane (their mean plane) but
    not when seen along a tilted direction: _frame_candidates offers, least tilted first,
    a direction in which face_crossings finds nothing; every candidate is a unit vector
    on the mean's side."""
    from paramcad.brep.borders import face_crossings
    from paramcad.brep.fit import TILTS_DEG, _frame_candidates
    from paramcad.brep.geometry import FaceGeometry
    from paramcad.primitives import orthonormal_frame

    a = _polyline_curve([[0, 0, 0], [2, 0.1, 0], [4, 0, 0]])
    b = _polyline_curve([[0, 0, 0], [2, -0.1, 1.0], [4, 0.3, 2.0]])  # climbs while it crosses a in xy
    mean = np.array([0.0, 0.0, 1.0])
    flat = FaceGeometry("bspline", np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), mean, -1)
    assert face_crossings(flat, [0, 1], [a, b]) == {(0, 1)}
    loop = np.array([[0, 0, 0], [2, 0.1, 0], [4, 0, 0], [4, 0.3, 2.0], [2, -0.1, 1.0]], dtype=np.float64)
    normals = np.tile(mean, (4, 1))
    cands = _frame_candidates(loop, normals, np.ones(4), mean)
    assert len(cands) >= 12 * len(TILTS_DEG)
    assert np.allclose(np.linalg.norm(cands, axis=1), 1.0) and all(c @ mean > 0 for c in cands)
    tilts = [float(np.degrees(np.arccos(np.clip(c @ mean, -1, 1)))) for c in cands]
    assert tilts == sorted(tilts)
    ok = []
    for n in cands:
        e1, e2 = orthonormal_frame(n)
        ok.append(not face_crossings(FaceGeometry("bspline", np.zeros(3), e1, e2, n, -1), [0, 1], [a, b]))
    assert any(ok)
    assert not any(o for o, t in zip(ok, tilts) if t < 1e-6)  # the mean direction itself is no cure
    assert 0 < tilts[ok.index(True)] <= max(TILTS_DEG)


def test_one_patch_that_cannot_be_fitted_does_not_stop_the_splits_of_the_others(monkeypatch):
    """fit_brep's split rounds go on while the count of patches over the tolerance falls by
    5 % a round, even when the worst bound stays (on a 2,048-point knob one 0.897 mm patch
    stopped the splits of 550 others after one round). The bounds are planted: the patch
    that holds face 0 stays at 1 mm, and the patches holding the first ``k`` of 30 fixed
    faces are over the tolerance, ``k`` falling 30, 20, 10, 0 with the rounds."""
    import paramcad.brep as B

    v, f = _icosphere(3)
    rng = np.random.default_rng(0)
    watched = rng.choice(np.arange(1, len(f)), 30, replace=False)
    real_fit = B.fit_geometry
    rounds: list[int] = []

    def planted(topo, seg, config, **kw):
        geo = real_fit(topo, seg, config, **kw)
        k = max(30 - 10 * len(rounds), 0)
        over = set(seg.labels[watched[:k]].tolist())
        rounds.append(len(over))
        faces = [dataclasses.replace(fg, bound=0.5 if p in over else min(fg.bound, 0.01))
                 for p, fg in enumerate(geo.faces)]
        stuck = int(seg.labels[0])
        faces[stuck] = dataclasses.replace(faces[stuck], bound=1.0)
        return dataclasses.replace(geo, faces=tuple(faces))

    real_refine = B._refine
    split_rounds: list[int] = []  # splits for the bounds: they hold the stuck patch (bound 1 mm)

    def spy_refine(topo, seg, patches, config, split_analytic=False, **kw):
        if int(seg.labels[0]) in set(np.asarray(patches).tolist()):
            split_rounds.append(len(patches))
        return real_refine(topo, seg, patches, config, split_analytic, **kw)

    monkeypatch.setattr(B, "fit_geometry", planted)
    monkeypatch.setattr(B, "_refine", spy_refine)
    monkeypatch.setattr(B, "_invalid_faces", lambda built: [])
    fit_brep(v, f, dataclasses.replace(SMALL, max_rounds=3, max_patches=2000))
    # the worst bound (1 mm) never fell: the old rule split for the bounds once
    assert len(split_rounds) >= 2
    assert split_rounds[0] > split_rounds[1]


def test_a_face_over_the_tolerance_too_small_to_split_is_merged_into_a_neighbour(monkeypatch):
    """A free-form face that the check finds over the tolerance (its fitted bound fine) and that
    has fewer than 2 * min_patch_faces faces cannot be split; the next round merges it whole
    into a neighbour (refine_segmentation's dissolve) instead of leaving it over."""
    import sys

    brep = sys.modules["paramcad.brep"]
    v, f = _icosphere(4)
    cfg = dataclasses.replace(SMALL, min_patch_faces=60)
    real_check, real_again, real_refine = brep.mesh_to_brep, brep.mesh_to_faces, brep.refine_segmentation
    state: dict = {}

    def check(topo, seg, geo, surfaces, tol, **kw):
        out = real_check(topo, seg, geo, surfaces, tol, **kw)
        if "q" not in state:  # the first check: the smallest free-form face is found over
            n_f = np.bincount(seg.labels, minlength=seg.n_patches)
            free = np.flatnonzero((seg.patch_primitive < 0) & (geo.bounds <= tol))
            q = int(free[np.argmin(n_f[free])])
            assert n_f[q] < 2 * cfg.min_patch_faces
            state.update(q=q, faces=np.flatnonzero(seg.labels == q), n=seg.n_patches)
        return out

    def again(topo, seg, faces, d, tol):
        d, per, n = real_again(topo, seg, faces, d, tol)
        if "q" in state and not state.get("planted"):
            state["planted"] = True
            per = per.copy()
            per[state["q"]] = 4 * tol
        return d, per, n

    def refine(topo, seg, config, **kw):
        if "q" in state:
            state.setdefault("calls", []).append(kw)
        out = real_refine(topo, seg, config, **kw)
        if "q" in state:
            state.setdefault("after", out)
        return out

    monkeypatch.setattr(brep, "mesh_to_brep", check)
    monkeypatch.setattr(brep, "mesh_to_faces", again)
    monkeypatch.setattr(brep, "refine_segmentation", refine)
    r = fit_brep(v, f, cfg)
    first = state["calls"][0]
    assert state["q"] in list(first["dissolve"]) and state["q"] not in list(first["split"])
    after = state["after"]
    host = np.unique(after.labels[state["faces"]])
    assert len(host) == 1 and (after.labels == host[0]).sum() > len(state["faces"])  # merged whole, into another
    assert after.n_patches == state["n"] - 1
    assert r.report.valid


def test_a_small_patch_over_the_tolerance_keeps_the_best_of_its_other_projection_directions(monkeypatch):
    """_reframe_small fits the patch along the first REFRAME_TRIES candidate directions and keeps
    the smallest bound, the mean-normal fit included (stubbed fits: bound by direction)."""
    import paramcad.brep.fit as F
    from paramcad.brep.geometry import FaceGeometry

    dirs = [np.array(d, dtype=float) / np.linalg.norm(d) for d in
            ([1, 0, 1], [0, 1, 1], [1, 1, 1], [0, 0.2, 1])]
    dirs += [np.array([0.1 * k, 0, 1.0]) / np.hypot(0.1 * k, 1.0) for k in range(1, 8)]
    bound_of = {tuple(np.round(d, 6)): b for d, b in zip(dirs, [0.3, 0.08, 0.1, 0.07] + [0.09] * 4 + [0.01] * 3)}
    tried: list = []

    def fake_fit(topo, faces, boundary, config, frame=None, lawson=3):
        tried.append(frame.normal)
        return dataclasses.replace(frame, bound=bound_of[tuple(np.round(frame.normal, 6))])

    monkeypatch.setattr(F, "_bspline_face", fake_fit)
    monkeypatch.setattr(F, "_frame_candidates", lambda loop, normals, areas, mean: list(dirs))
    monkeypatch.setattr(F, "_loop_points", lambda topo, seg, p: np.zeros((3, 3)))

    class Topo:
        normals = np.tile([0.0, 0.0, 1.0], (6, 1))
        areas = np.ones(6)

    z = np.array([0.0, 0.0, 1.0])
    fitted = FaceGeometry("bspline", np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), z, -1, bound=0.2)
    best = F._reframe_small(Topo(), None, 0, np.arange(6), np.zeros((4, 3)), BRepConfig(), fitted)
    assert len(tried) == F.REFRAME_TRIES == 8  # only the first 8 candidates, not the last three 0.01s
    assert best.bound == 0.07 and np.allclose(best.normal, dirs[3])
    worse = [d for d in dirs[:2]]
    monkeypatch.setattr(F, "_frame_candidates", lambda loop, normals, areas, mean: worse)
    fitted = dataclasses.replace(fitted, bound=0.05)
    assert F._reframe_small(Topo(), None, 0, np.arange(6), np.zeros((4, 3)), BRepConfig(), fitted) is fitted


def test_segment_runs_once_where_no_primitive_was_found(monkeypatch):
    """Over ``max_patches`` the mesh is segmented again without analytic regions; with no
    primitive found that second run would repeat the first, and is skipped. With primitives
    (a cylinder's planes and side) it still runs."""
    import paramcad.brep.segmentation as mod
    calls: list[bool] = []
    inner = mod._segment

    def counting(topo, config, analytic, normals):
        calls.append(analytic)
        return inner(topo, config, analytic, normals)

    monkeypatch.setattr(mod, "_segment", counting)
    topo = mesh_topology(*check_closed_mesh(*_icosphere(3)))
    cfg = BRepConfig(min_patches=2, max_patches=4)
    seg = segment(topo, cfg)
    assert not seg.primitives and seg.n_patches > cfg.max_patches
    assert calls == [True]
    free = inner(topo, cfg, False, scale_normals(topo, cfg.normal_scale))
    assert np.array_equal(seg.labels, free.labels)

    calls.clear()
    can = trimesh.creation.cylinder(radius=20.0, height=30.0, sections=96)
    topo_c = mesh_topology(*check_closed_mesh(can.vertices, can.faces))
    one = BRepConfig(min_patches=1, max_patches=1)
    with_prims = segment(topo_c, one)
    assert calls == [True, False] and with_prims.n_patches >= 3
    assert inner(topo_c, one, True, scale_normals(topo_c, one.normal_scale)).primitives


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 30), st.integers(2, 30), st.floats(0.0, 3.0))
def test_segments_cross_with_box_culling_equals_all_pairs(seed, k, m, shift):
    """The culled test against every pair of segments, on random walks that share an end
    point (a loop's borders at a corner) or are shifted apart."""
    from paramcad.brep.borders import _crossing_matrix, _segments_cross

    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(size=(k, 2)), axis=0)
    q = np.cumsum(rng.normal(size=(m, 2)), axis=0) + p[-1] + np.array([shift, 0.0])
    if shift < 1.0:
        q[0] = p[-1]
    assert _segments_cross(p, q) == bool(_crossing_matrix(p, q).any())
    assert _segments_cross(q, p) == bool(_crossing_matrix(q, p).any())


@pytest.mark.parametrize("edge_rounds, expected", [(0, [None]), (2, [None, 1, 2])])
def test_border_curves_off_the_mesh_are_tightened_after_the_split_rounds(monkeypatch, edge_rounds, expected):
    """A border curve off the mesh takes the next escalation levels (tight, then the chain)
    in ``edge_rounds`` rounds of their own once ``max_rounds`` is used up (before session 23
    in none: a 25,000-point knob ended at 0.0546 mm with only two border curves over). The
    check is told that border 0 lies off the mesh (the coarse sphere has others over too);
    fit_geometry's levels are recorded."""
    import paramcad.brep as B

    real_b2m, real_fit = B.brep_to_mesh, B.fit_geometry
    seen: list[dict] = []

    def fake_b2m(built, topo, areas, n, distance=None):
        d, per, per_edge = real_b2m(built, topo, areas, n, distance)
        per_edge = per_edge.copy()
        per_edge[0] = 1.0
        return d, per, per_edge

    def spy_fit(topo, seg, config, edge_levels=None, cache=None):
        seen.append(dict(edge_levels or {}))
        return real_fit(topo, seg, config, edge_levels=edge_levels, cache=cache)

    monkeypatch.setattr(B, "brep_to_mesh", fake_b2m)
    monkeypatch.setattr(B, "fit_geometry", spy_fit)
    v, f = _icosphere(3)
    # no facet step: its refit would be one more round (the facets take what fits of the faces over)
    config = dataclasses.replace(SMALL, max_rounds=0, edge_rounds=edge_rounds, step_check=False, facet_rounds=0)
    r = fit_brep(v, f, config)
    assert [lv.get(0) for lv in seen] == expected  # border 0: smooth, tight, the chain
    assert r.report.rounds == edge_rounds and r.report.edges_over_tolerance >= 1


def test_border_curves_are_refit_past_the_round_budget_when_only_they_are_over(monkeypatch):
    """With every face within the tolerance of a valid solid and only a border curve over, the
    curve takes its next escalation levels even with no round left (``edge_rounds=0``): two
    rounds at most, since the levels stop at the chain (level 2). A 2,048-point hub cap ended at
    0.0505 mm with one curve over and its edge rounds used up before the facet step."""
    import paramcad.brep as B

    real_b2m, real_m2f, real_fit = B.brep_to_mesh, B.mesh_to_faces, B.fit_geometry
    seen: list[dict] = []

    def fake_b2m(built, topo, areas, n, distance=None):
        d, per, per_edge = real_b2m(built, topo, areas, n, distance)
        per_edge = np.zeros_like(per_edge)
        per_edge[0] = 1.0
        return np.minimum(d, 0.0), np.zeros_like(per), per_edge

    def fake_m2f(topo, seg, faces, d, tol):
        d, per, rest = real_m2f(topo, seg, faces, d, tol)
        return np.zeros_like(d), np.zeros_like(per), rest

    def spy_fit(topo, seg, config, edge_levels=None, cache=None):
        seen.append(dict(edge_levels or {}))
        return real_fit(topo, seg, config, edge_levels=edge_levels, cache=cache)

    monkeypatch.setattr(B, "brep_to_mesh", fake_b2m)
    monkeypatch.setattr(B, "mesh_to_faces", fake_m2f)
    monkeypatch.setattr(B, "fit_geometry", spy_fit)
    v, f = _icosphere(3)
    config = dataclasses.replace(SMALL, max_rounds=0, edge_rounds=0, step_check=False, facet_rounds=0)
    r = fit_brep(v, f, config)
    assert [lv.get(0) for lv in seen] == [None, 1, 2]
    assert r.report.rounds == 2


def test_chain_neighbourhood_projects_onto_its_nearest_triangle():
    """ChainNeighbourhood.project: the closest point over all its triangles (brute force with
    trimesh's closest_point), and on a flat patch the foot point (x, y, 0) inside it."""
    import trimesh

    from paramcad.brep.chain_surface import ChainNeighbourhood

    m = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    tri = np.asarray(m.vertices)[np.asarray(m.faces)][:120]
    hood = ChainNeighbourhood(tri, tri[:5, 0], np.tile([0.0, 0.0, 1.0], (5, 1)))
    x = np.random.default_rng(7).normal(0, 8, (30, 3))
    got = hood.project(x)
    every = trimesh.triangles.closest_point(np.repeat(tri, len(x), axis=0), np.tile(x, (len(tri), 1)))
    every = every.reshape(len(tri), len(x), 3)
    want = every[np.linalg.norm(every - x[None], axis=2).argmin(axis=0), np.arange(len(x))]
    np.testing.assert_allclose(got, want, atol=1e-9)
    square = np.array([[[0, 0, 0], [10, 0, 0], [10, 10, 0]], [[0, 0, 0], [10, 10, 0], [0, 10, 0]]], float)
    flat = ChainNeighbourhood(square, square[0], np.tile([0.0, 0.0, 1.0], (3, 1)))
    np.testing.assert_allclose(flat.project(np.array([[3.0, 4.0, 2.5], [12.0, 5.0, -1.0]])),
                               [[3.0, 4.0, 0.0], [10.0, 5.0, 0.0]], atol=1e-12)
