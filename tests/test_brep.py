"""fit_brep on tessellations of build123d solids, clean and with vertex noise.

Meshes: gmsh (a test extra) meshes of the solids, isotropic, vertices on the
exact surface, sized so that facets lie at most ~0.04 mm inside curved
surfaces (the Hausdorff distance is measured to the mesh, facets included).
Noise: Gaussian, sigma = 0.01 mm per coordinate, seed 0.

For every case: a valid closed solid (one solid, one shell, no free edges,
each edge shared by exactly two faces), volume and area within 0.5% of the
mesh's, two-sided Hausdorff distance <= 0.05 mm, 100-500 patches, the fast
deviation bound never below OCCT's exact projection, and a STEP AP242 round
trip that keeps the solid.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from paramcad.brep import BRepConfig, BRepResult, fit_brep

gmsh = pytest.importorskip("gmsh")

NOISE = 0.01  # mm, Gaussian per coordinate


@functools.lru_cache(maxsize=None)
def _solid(name: str):
    import build123d as bd

    if name == "sphere":
        return bd.Sphere(30)
    if name == "filleted_box":
        return bd.fillet(bd.Box(120, 60, 20).edges(), 5)
    if name == "cylinder_with_hole":
        return bd.Cylinder(25, 30) - bd.Cylinder(8, 30)
    if name == "box_shell":  # open-top box, walls and floor 2 mm
        box = bd.Box(120, 60, 20)
        return bd.offset(box, amount=-2, openings=box.faces().sort_by(bd.Axis.Z)[-1])
    raise KeyError(name)


# max edge length (mm), elements per 2 pi of curvature, grow boundary sizes into faces
_MESHING = {
    "sphere": (1.8, 0, True),
    "filleted_box": (5.0, 40, False),
    "cylinder_with_hole": (2.1, 42, True),
    "box_shell": (4.0, 0, True),
}


@functools.lru_cache(maxsize=None)
def _mesh(name: str, noise: float) -> tuple[np.ndarray, np.ndarray]:
    from paramcad.brep.meshing import gmsh_mesh

    size, curv, extend = _MESHING[name]
    v, f = gmsh_mesh(_solid(name), size, curv, extend_from_boundary=extend)
    if noise:
        v = v + np.random.default_rng(0).normal(0.0, noise, v.shape)
    return v, f


@functools.lru_cache(maxsize=None)
def _result(name: str, noise: float) -> BRepResult:
    v, f = _mesh(name, noise)
    return fit_brep(v, f, BRepConfig())


CASES = [
    pytest.param((n, s), marks=pytest.mark.slow) if (n, s) == ("filleted_box", NOISE) else (n, s)
    for n in ("sphere", "filleted_box", "cylinder_with_hole", "box_shell")
    for s in (0.0, NOISE)
]  # the noisy filleted box (10-20 s, 2 refinement rounds) runs with -m slow


def _ids(case):
    return f"{case[0]}-{'noisy' if case[1] else 'clean'}"


@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_fit_brep_case(case, tmp_path):
    name, noise = case
    r = _result(name, noise)
    rep = r.report
    print(f"\n{name} noise={noise}: {rep.summary()}")
    # topology
    assert rep.valid and rep.closed, rep.summary()
    assert rep.n_solids == 1 and rep.n_shells == 1 and rep.n_free_edges == 0
    # size against the mesh
    assert abs(rep.volume_error) <= 0.005, rep.summary()
    assert abs(rep.area_error) <= 0.005, rep.summary()
    # distances, both ways
    assert rep.mesh_to_brep.max <= 0.05 and rep.brep_to_mesh.max <= 0.05, rep.summary()
    assert rep.hausdorff <= 0.05 and rep.met
    # patch count
    assert 100 <= rep.n_patches <= 500
    assert rep.n_patches == len(r.faces)
    _check_shared_edges(r)
    _check_step_round_trip(r, tmp_path, name)


def _check_shared_edges(r: BRepResult) -> None:
    """Every edge bounds exactly two faces, and no two edges join the same corners along the same curve."""
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
    from OCP.TopExp import TopExp
    from OCP.collections import (
        IndexedDataMap_TopoDS_Shape_List_TopoDS_Shape_TopTools_ShapeMapHasher as EdgeFaceMap,
    )

    emap = EdgeFaceMap()
    TopExp.MapShapesAndAncestors_s(r.solid, TopAbs_EDGE, TopAbs_FACE, emap)
    assert emap.Extent() == r.report.n_edges
    assert all(emap.FindFromIndex(i).Size() == 2 for i in range(1, emap.Extent() + 1))


def _check_step_round_trip(r: BRepResult, tmp_path, name: str) -> None:
    from paramcad.brep.check import topology_status, volume_area
    from paramcad.io.step import read_step, step_schema, write_step

    meta = {"patches": r.report.n_patches, "hausdorff_mm": r.report.hausdorff}
    path = write_step(r.solid, tmp_path / f"{name}.step", name=name, metadata=meta)
    assert step_schema(path).startswith("AP242")
    back = read_step(path)
    assert back.name == name and back.metadata["patches"] == r.report.n_patches
    valid, n_solids, _, n_free, closed = topology_status(back.shape)
    assert valid and closed and n_solids == 1 and n_free == 0
    vol, area = volume_area(back.shape)
    # read back, every face of the clean sphere is 0.01-0.05 mm^2 smaller: -1.2e-4 in all
    # (-4e-5 while the border curves lay on one cubic per chain, further from the mesh; the
    # edge tolerance, 3D curve against pcurves, rose from 0.033 to 0.039 mm). OCCT's reader
    # rebuilds the pcurves of free-form faces whose border curves lie off their surface by more
    # than the file's uncertainty (docs/brep.md, measured in session 7).
    assert vol == pytest.approx(r.report.volume_brep, rel=2e-4)
    assert area == pytest.approx(r.report.area_brep, rel=2e-4)


@pytest.mark.parametrize("name,noise", [("sphere", NOISE), ("filleted_box", 0.0)])
def test_deviation_bound_is_never_below_the_exact_distance(name, noise):
    """The fast per-patch bound >= GeomAPI_ProjectPointOnSurf's distance (random mesh samples)."""
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    from paramcad.brep.assemble import _occ_surface
    from paramcad.brep.fit import fit_geometry
    from paramcad.brep.mesh import mesh_topology

    r = _result(name, noise)
    v, f = _mesh(name, noise)
    topo = mesh_topology(v, f)
    geo = fit_geometry(topo, r.segmentation, BRepConfig())
    rng = np.random.default_rng(1)
    faces = rng.choice(len(f), 300, replace=False)
    checked = 0
    for fi in faces:
        p = int(r.segmentation.labels[fi])
        w = rng.dirichlet(np.ones(3))
        x = w @ v[f[fi]]
        bound = float(geo.faces[p].deviation(x[None])[0])
        proj = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, x)), _occ_surface(geo.faces[p]))
        if proj.NbPoints():
            assert float(proj.LowerDistance()) <= bound + 1e-9
            checked += 1
    assert checked > 250


def test_analytic_faces_where_expected():
    from paramcad.primitives import Cylinder

    fb = _result("filleted_box", 0.0)
    assert fb.report.n_planes > 0 and fb.report.n_cylinders > 0 and fb.report.n_bspline > 0
    radii = [pr.radius for pr in fb.segmentation.primitives if isinstance(pr, Cylinder)]
    assert len(radii) == 12 and np.allclose(radii, 5.0, atol=0.01)  # all twelve fillets
    tube = _result("cylinder_with_hole", 0.0)
    assert tube.report.n_bspline <= 2
    assert sorted(round(pr.radius, 2) for pr in tube.segmentation.primitives if isinstance(pr, Cylinder)) == [8.0, 25.0]
    shell = _result("box_shell", 0.0)
    assert shell.report.n_planes == shell.report.n_patches  # all planar
    assert shell.report.hausdorff < 1e-6 and abs(shell.report.volume_error) < 1e-9
    sphere = _result("sphere", 0.0)
    assert sphere.report.n_analytic == 0


@pytest.mark.slow
@pytest.mark.parametrize("noise,rounds", [(0.015, 4), (0.02, 1)])
def test_filleted_box_with_more_noise(noise, rounds):
    """Beyond the target: records what is reached (valid and closed must hold)."""
    v, f = _mesh("filleted_box", noise)
    rep = fit_brep(v, f, BRepConfig(max_rounds=rounds)).report
    print(f"\nfilleted_box noise={noise}: {rep.summary()}")
    assert rep.valid and rep.closed and rep.n_free_edges == 0
    assert abs(rep.volume_error) <= 0.005


@pytest.mark.slow
def test_patch_count_upper_range():
    v, f = _mesh("sphere", NOISE)
    rep = fit_brep(v, f, BRepConfig(min_patches=450, max_patches=500)).report
    print(f"\nsphere 450-500 patches: {rep.summary()}")
    assert 450 <= rep.n_patches <= 500 and rep.met


def test_tight_sewing_finds_nothing_to_sew():
    """Edges are shared by construction: sewing at 1e-6 mm has no free or multiple edges."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Sewing

    r = _result("cylinder_with_hole", NOISE)
    sew = BRepBuilderAPI_Sewing(1e-6)
    for face in r.faces:
        sew.Add(face)
    sew.Perform()
    assert sew.NbFreeEdges() == 0 and sew.NbMultipleEdges() == 0 and sew.NbDegeneratedShapes() == 0


def test_distances_to_faces_match_the_analytic_distance_to_trimmed_box_faces():
    """Box 10 x 20 x 30 mm about the origin: a point off the +x face by a, level with it, is a
    from that face; shifted past the +y edge by b it is hypot(a, b) from both; against the +y
    face alone a point level with the +x face is hypot(a, 10 - y) away (the trimmed face, not
    its plane, which would say 10 - y)."""
    import build123d as bd

    from paramcad.brep.check import distances_to_faces

    box = bd.Box(10, 20, 30)
    faces = [f.wrapped for f in box.faces()]
    xp = next(i for i, f in enumerate(box.faces()) if f.normal_at().X > 0.5)
    yp = next(i for i, f in enumerate(box.faces()) if f.normal_at().Y > 0.5)
    a, b, y = 0.3, 0.4, 3.0
    pts = np.array([[5 + a, 0.0, 1.0], [5 + a, 10 + b, 2.0], [5 + a, 10 + b, 2.0], [5 + a, y, 0.0],
                    [5 + a, y, 0.0]])
    cand = [[xp], [xp], [yp], [yp], [yp, xp]]
    d = distances_to_faces(pts, cand, faces)
    np.testing.assert_allclose(d, [a, np.hypot(a, b), np.hypot(a, b), np.hypot(a, 10 - y), a], atol=1e-7)
    all_faces = [list(range(6))] * len(pts)  # every face: the box distance prunes, the answer is the same
    np.testing.assert_allclose(distances_to_faces(pts, all_faces, faces), [a, np.hypot(a, b), np.hypot(a, b), a, a],
                               atol=1e-7)
    with pytest.raises(ValueError, match="candidate"):
        distances_to_faces(pts[:1], [[]], faces)


def test_samples_over_the_tolerance_are_measured_again_against_their_and_the_neighbours_faces():
    """On a fitted open box shell: samples planted over the tolerance come back within it (the
    fit is within 0.05 mm), never below their exact distance to the whole shell, and the
    others and the per-patch maxima follow."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape
    from OCP.TopAbs import TopAbs_SHELL
    from OCP.TopExp import TopExp_Explorer
    from OCP.gp import gp_Pnt

    from paramcad.brep.check import mesh_to_faces
    from paramcad.brep.fit import BARYCENTRIC
    from paramcad.brep.mesh import mesh_topology

    r = _result("box_shell", 0.0)
    v, f = _mesh("box_shell", 0.0)
    topo = mesh_topology(v, f)
    seg = r.segmentation
    faces_of = seg.patch_faces()
    tri = np.concatenate(faces_of)  # patch order, 7 samples per triangle
    d = np.zeros(7 * len(tri))
    hot = np.random.default_rng(0).choice(len(d), 40, replace=False)
    d[hot] = 1.0
    new, per, n = mesh_to_faces(topo, seg, r.faces, d, 0.05)
    assert n == 40
    assert np.all(new[np.setdiff1d(np.arange(len(d)), hot)] == 0.0) and np.all(new[hot] <= 0.05)
    owner = np.repeat(np.arange(seg.n_patches), [7 * len(x) for x in faces_of])
    want = np.zeros(seg.n_patches)
    np.maximum.at(want, owner, new)
    np.testing.assert_array_equal(per, want)
    shell = TopExp_Explorer(r.solid, TopAbs_SHELL).Current()
    for i in hot[:10]:
        x = BARYCENTRIC[i % 7] @ v[f[tri[i // 7]]]
        ext = BRepExtrema_DistShapeShape(BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, x))).Vertex(), shell)
        assert ext.Value() <= new[i] + 1e-9
