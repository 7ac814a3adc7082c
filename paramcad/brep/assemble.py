"""Assembly of the B-Rep solid on the OpenCascade kernel from fitted geometry.

Topology (:func:`build_solid`): one ``TopoDS_Vertex`` per corner, one
``TopoDS_Edge`` per border (3D curve on [0, 1]) carrying a pcurve on each of
its two faces: the affine image of its poles on planes and height fields
(exact), a least-squares fit of the sampled (angle, height) on cylinders.
Each face's wire reuses the edges of its loop (reversed where the loop runs
against the border), so the shell is closed by construction: no sewing, no
ShapeFix. Edge tolerances are 1.25 times the largest sampled gap between
the 3D curve and its images on the two faces; vertex tolerances cover their
edges'. One shell per connected group of patches (a void is a second shell).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from paramcad.brep.bspline import CurveFit, fit_curve
from paramcad.brep.fit import FaceGeometry, Geometry
from paramcad.brep.segmentation import Segmentation

__all__ = ["BuiltSolid", "build_solid"]


def _pcurve(fg: FaceGeometry, cf: CurveFit) -> tuple[CurveFit, np.ndarray]:
    """The pcurve of a 3D curve on a face and the 2D points it should pass at check params."""
    if fg.kind in ("plane", "bspline"):
        q = cf.poles - fg.origin
        return CurveFit(np.column_stack([q @ fg.e1, q @ fg.e2]), cf.knots, cf.degree), np.empty(0)
    m = int(max(24, 8 * len(cf.poles)))
    t = np.linspace(0.0, 1.0, m + 1)
    uv = fg.to_uv(cf(t))
    uv[:, 0] = np.unwrap(uv[:, 0])
    if uv[:, 0].mean() < 0:
        uv[:, 0] += 2 * np.pi
    n = int(min(m // 2, max(len(cf.poles) + 3, 6)))
    return fit_curve(uv, t, n, 3), uv


def _edge_gap(fg: FaceGeometry, cf: CurveFit, pc: CurveFit, t: np.ndarray) -> float:
    return float(np.linalg.norm(cf(t) - fg.evaluate(pc(t)), axis=1).max())


def _occ_arrays(knots: np.ndarray) -> tuple[Any, Any]:
    from OCP.collections import Array1_double, Array1_int

    uk, mult = np.unique(np.round(knots, 15), return_counts=True)
    ka = Array1_double(1, len(uk))
    ma = Array1_int(1, len(uk))
    for i, (k, m) in enumerate(zip(uk, mult)):
        ka.SetValue(i + 1, float(k))
        ma.SetValue(i + 1, int(m))
    return ka, ma


def _occ_curve3d(cf: CurveFit) -> Any:
    from OCP.Geom import Geom_BSplineCurve
    from OCP.collections import Array1_gp_Pnt
    from OCP.gp import gp_Pnt

    poles = Array1_gp_Pnt(1, len(cf.poles))
    for i, p in enumerate(cf.poles):
        poles.SetValue(i + 1, gp_Pnt(*map(float, p)))
    ka, ma = _occ_arrays(cf.knots)
    return Geom_BSplineCurve(poles, ka, ma, cf.degree)


def _occ_curve2d(cf: CurveFit) -> Any:
    from OCP.Geom2d import Geom2d_BSplineCurve
    from OCP.collections import Array1_gp_Pnt2d
    from OCP.gp import gp_Pnt2d

    poles = Array1_gp_Pnt2d(1, len(cf.poles))
    for i, p in enumerate(cf.poles):
        poles.SetValue(i + 1, gp_Pnt2d(float(p[0]), float(p[1])))
    ka, ma = _occ_arrays(cf.knots)
    return Geom2d_BSplineCurve(poles, ka, ma, cf.degree)


def _occ_surface(fg: FaceGeometry) -> Any:
    from OCP.Geom import Geom_BSplineSurface, Geom_CylindricalSurface, Geom_Plane
    from OCP.collections import Array2_gp_Pnt
    from OCP.gp import gp_Ax3, gp_Dir, gp_Pnt

    o = gp_Pnt(*map(float, fg.origin))
    if fg.kind == "plane":
        return Geom_Plane(gp_Ax3(o, gp_Dir(*map(float, fg.normal)), gp_Dir(*map(float, fg.e1))))
    if fg.kind == "cylinder":
        ax = gp_Ax3(o, gp_Dir(*map(float, fg.normal)), gp_Dir(*map(float, fg.e1)))
        if not fg.direct:
            ax.YReverse()
        return Geom_CylindricalSurface(ax, float(fg.radius))
    assert fg.field is not None
    poles = fg.poles()
    nu, nv = poles.shape[:2]
    arr = Array2_gp_Pnt(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            arr.SetValue(i + 1, j + 1, gp_Pnt(*map(float, poles[i, j])))
    ku, mu = _occ_arrays(fg.field.knots_u)
    kv, mv = _occ_arrays(fg.field.knots_v)
    return Geom_BSplineSurface(arr, ku, kv, mu, mv, fg.field.degree_u, fg.field.degree_v)


@dataclass(frozen=True)
class BuiltSolid:
    """The solid and its parts: one TopoDS_Face and Geom_Surface per patch, one
    TopoDS_Edge per border (with its tolerance and its two patches)."""

    solid: Any
    faces: tuple[Any, ...]
    surfaces: tuple[Any, ...]
    edges: tuple[Any, ...]
    max_edge_tolerance: float
    edge_tolerances: np.ndarray = field(repr=False)
    edge_faces: tuple[tuple[int, int], ...] = field(repr=False, default=())


def _patch_groups(seg: Segmentation) -> np.ndarray:
    """Connected component of every patch in the patch adjacency (shared borders)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    p = seg.n_patches
    a = np.array([bd.left for bd in seg.borders], dtype=np.int64)
    c = np.array([bd.right for bd in seg.borders], dtype=np.int64)
    g = coo_matrix((np.ones(len(a)), (a, c)), shape=(p, p))
    return connected_components(g, directed=False)[1]


def build_solid(seg: Segmentation, geo: Geometry, cache: dict[Any, Any] | None = None) -> BuiltSolid:
    """Assemble the OCP solid from shared vertices, edges and faces (see the module docstring).

    ``cache`` : each border's pcurve and gap on a face by the curve and face objects (from
    :func:`~paramcad.brep.fit.fit_geometry`'s cache; the entry keeps them alive), across
    the builds of one fit: the gaps were two thirds of a build.
    """
    from OCP.BRep import BRep_Builder
    from OCP.TopAbs import TopAbs_FORWARD, TopAbs_REVERSED
    from OCP.TopoDS import TopoDS_Edge, TopoDS_Face, TopoDS_Shell, TopoDS_Solid, TopoDS_Vertex, TopoDS_Wire
    from OCP.TopLoc import TopLoc_Location
    from OCP.gp import gp_Pnt

    b = BRep_Builder()
    surfaces = [_occ_surface(fg) for fg in geo.faces]
    faces = []
    for s in surfaces:
        f = TopoDS_Face()
        b.MakeFace(f, s, TopLoc_Location(), 1e-7)
        b.NaturalRestriction(f, False)
        faces.append(f)
    t = np.linspace(0.0, 1.0, 61)
    etol = np.zeros(len(geo.edges))
    pcs: list[tuple[CurveFit, CurveFit]] = []

    def on_face(fg: FaceGeometry, cf: CurveFit) -> tuple[CurveFit, float]:
        key = ("pcurve", id(fg), id(cf))
        if cache is not None and key in cache:
            return cache[key][2:]
        pc, _ = _pcurve(fg, cf)
        gap = _edge_gap(fg, cf, pc, t)
        if cache is not None:
            cache[key] = (fg, cf, pc, gap)
        return pc, gap

    for i, (eg, bd) in enumerate(zip(geo.edges, seg.borders)):
        pl, gl = on_face(geo.faces[bd.left], eg.curve)
        pr, gr = on_face(geo.faces[bd.right], eg.curve)
        etol[i] = max(1e-6, 1.25 * max(gl, gr) + 1e-6)
        pcs.append((pl, pr))
    vtol = np.full(len(geo.corner_points), 1e-6)
    for i, eg in enumerate(geo.edges):
        vtol[eg.start] = max(vtol[eg.start], 1.1 * etol[i])
        vtol[eg.end] = max(vtol[eg.end], 1.1 * etol[i])
    verts = []
    for p, tol in zip(geo.corner_points, vtol):
        v = TopoDS_Vertex()
        b.MakeVertex(v, gp_Pnt(*map(float, p)), float(tol))
        verts.append(v)
    edges = []
    for i, (eg, bd) in enumerate(zip(geo.edges, seg.borders)):
        e = TopoDS_Edge()
        b.MakeEdge(e, _occ_curve3d(eg.curve), float(etol[i]))
        b.Add(e, verts[eg.start].Oriented(TopAbs_FORWARD))
        b.Add(e, verts[eg.end].Oriented(TopAbs_REVERSED))
        b.Range(e, 0.0, 1.0)
        pl, pr = pcs[i]
        b.UpdateEdge(e, _occ_curve2d(pl), faces[bd.left], float(etol[i]))
        b.UpdateEdge(e, _occ_curve2d(pr), faces[bd.right], float(etol[i]))
        b.Range(e, faces[bd.left], 0.0, 1.0)
        b.Range(e, faces[bd.right], 0.0, 1.0)
        b.SameRange(e, True)
        b.SameParameter(e, True)
        edges.append(e)
    # one shell per connected group of patches (a void inside the solid is a second shell;
    # its faces point into the void, out of the material, as the mesh's do)
    group = _patch_groups(seg)
    shells = []
    for _ in range(int(group.max()) + 1):
        sh = TopoDS_Shell()
        b.MakeShell(sh)
        shells.append(sh)
    for p, f in enumerate(faces):
        w = TopoDS_Wire()
        b.MakeWire(w)
        for bid, fwd in seg.loops[p]:
            b.Add(w, edges[bid] if fwd else edges[bid].Reversed())
        w.Closed(True)
        b.Add(f, w)
        b.Add(shells[group[p]], f)
    solid = TopoDS_Solid()
    b.MakeSolid(solid)
    for sh in shells:
        sh.Closed(True)
        b.Add(solid, sh)
    pairs = tuple((bd.left, bd.right) for bd in seg.borders)
    return BuiltSolid(solid, tuple(faces), tuple(surfaces), tuple(edges), float(etol.max(initial=0.0)), etol, pairs)
