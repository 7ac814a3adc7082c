"""Checks of a fitted B-Rep solid against its mesh, and the fit report.

Topology: ``BRepCheck_Analyzer`` valid, exactly one solid with one closed
shell, no free edges (every edge in exactly two faces).

Size: volume and area from ``BRepGProp`` (adaptive integration, relative
precision 1e-4: on a 3,009-face fit 8 s against 19 s at 1e-7, the volume and area
within 1e-7 of those at 1e-7, where the check's bound is 0.5 %) against the mesh's
(divergence theorem, sum of triangle areas).

Distances, both ways, on points of the actual OCCT geometry:

* mesh -> B-Rep: the 7 barycentric points of every triangle (vertices, edge
  midpoints, centroid) against their own patch's surface. First the bound of
  :meth:`paramcad.brep.fit.FaceGeometry.deviation` (distance along the
  surface's projection direction, never below the true distance); every point
  whose bound exceeds ``exact_above * tolerance`` is then projected onto the
  face's ``Geom_Surface`` with ``GeomAPI_ProjectPointOnSurf`` and takes the
  exact distance. Points under that threshold keep their (upper) bound.
  A point still over the tolerance then takes its exact distance to the
  *trimmed* faces of its own patch and of the patches that share a border with
  it (``BRepExtrema_DistShapeShape``, :func:`mesh_to_faces`), the smallest of
  them: the surface of its own patch is neither the whole solid (a point by a
  border is often nearer the neighbour's face) nor the trimmed face (the
  projection may land outside the face's wire). For these points the result is
  the distance to a subset of the solid's faces, so never below their distance
  to the solid.
* B-Rep -> mesh: a UV grid on every face, kept where ``IntTools_FClass2d``
  classifies it inside the face's wire, evaluated on the face's surface, plus
  points along every edge's 3D curve; each point's exact distance to the
  triangle mesh (:class:`paramcad.metrics.MeshDistance`, libigl's AABB tree,
  built once per fit).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from paramcad.brep.assemble import BuiltSolid
from paramcad.brep.fit import BARYCENTRIC, Geometry
from paramcad.brep.mesh import MeshTopology
from paramcad.brep.segmentation import Segmentation
from paramcad.metrics import MeshDistance

__all__ = [
    "HISTOGRAM_EDGES",
    "DeviationStats",
    "StageSeconds",
    "BRepReport",
    "topology_status",
    "volume_area",
    "mesh_to_brep",
    "mesh_to_faces",
    "distances_to_faces",
    "brep_to_mesh",
    "face_points_over",
    "deviation_stats",
]

HISTOGRAM_EDGES: tuple[float, ...] = (0.0, 0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.2, float("inf"))
"""Bin edges of the deviation histograms, mm."""


@dataclass(frozen=True)
class DeviationStats:
    """Distances of one direction: max, mean (mm), histogram counts over ``HISTOGRAM_EDGES``,
    number of points, and how many of them were measured exactly (see the module docstring)."""

    max: float
    mean: float
    histogram: tuple[int, ...]
    n_points: int
    n_exact: int


@dataclass(frozen=True)
class StageSeconds:
    """Wall-clock seconds per stage (sums over the refinement rounds)."""

    validate: float
    segment: float
    fit: float
    assemble: float
    check: float
    total: float


@dataclass(frozen=True)
class BRepReport:
    """What :func:`paramcad.brep.fit_brep` measured on its result.

    Counts: patches (= faces), plane / cylinder / B-spline faces, edges,
    vertices, refinement rounds run. Topology: valid (BRepCheck), solids,
    shells, free edges, closed. Size: volumes (mm^3) and areas (mm^2) of mesh
    and B-Rep and their relative errors (B-Rep / mesh - 1). Distances: both
    directions (:class:`DeviationStats`), the two-sided Hausdorff distance,
    the largest edge tolerance (3D curve vs. pcurves), the numbers of patches
    (own samples, both ways) and of edges (curve samples) over the tolerance.
    ``step_valid``: the solid read back from a STEP file by OCCT's reader is
    BRepCheck-valid (None: not checked, ``BRepConfig.step_check`` off);
    ``step_uncertainty``: the file's length uncertainty (mm) at which it did (None: OCCT's
    own choice, or not valid); ``step_healed``: the fitted solid was invalid in memory and
    the solid returned (and measured here) is the valid one OCCT's reader healed from the file.
    ``n_facets``: plane faces that are one mesh triangle each (the facet fallback,
    ``BRepConfig.facet_rounds``; counted among the planes), ``facet_area_share`` their share
    of the mesh area. ``met`` is True when the solid is
    valid and closed (and not found invalid read back from STEP), both relative errors are within
    ``size_tolerance`` and the Hausdorff distance is within ``tolerance``.
    """

    n_patches: int
    n_planes: int
    n_cylinders: int
    n_bspline: int
    n_edges: int
    n_vertices: int
    rounds: int
    valid: bool
    n_solids: int
    n_shells: int
    n_free_edges: int
    closed: bool
    volume_mesh: float
    volume_brep: float
    volume_error: float
    area_mesh: float
    area_brep: float
    area_error: float
    mesh_to_brep: DeviationStats
    brep_to_mesh: DeviationStats
    hausdorff: float
    max_edge_tolerance: float
    patches_over_tolerance: int
    edges_over_tolerance: int
    step_valid: bool | None
    tolerance: float
    size_tolerance: float
    seconds: StageSeconds
    histogram_edges: tuple[float, ...] = field(default=HISTOGRAM_EDGES)
    step_uncertainty: float | None = None
    step_healed: bool = False
    n_facets: int = 0
    facet_area_share: float = 0.0

    @property
    def n_analytic(self) -> int:
        return self.n_planes + self.n_cylinders

    @property
    def met(self) -> bool:
        return (
            self.valid
            and self.closed
            and self.n_solids == 1
            and self.n_free_edges == 0
            and self.step_valid is not False
            and abs(self.volume_error) <= self.size_tolerance
            and abs(self.area_error) <= self.size_tolerance
            and self.hausdorff <= self.tolerance
        )

    def summary(self) -> str:
        s = self.seconds
        return (
            f"{self.n_patches} patches ({self.n_planes} planes, {self.n_cylinders} cylinders, "
            f"{self.n_bspline} B-splines; {self.n_facets} single-triangle facets, {100 * self.facet_area_share:.2f}% of the area), "
            f"{self.n_edges} edges; valid={self.valid} closed={self.closed} "
            f"free edges={self.n_free_edges}; volume {100 * self.volume_error:+.3f}%, area "
            f"{100 * self.area_error:+.3f}%; mesh->B-Rep max {self.mesh_to_brep.max:.4f} mean "
            f"{self.mesh_to_brep.mean:.4f} mm, B-Rep->mesh max {self.brep_to_mesh.max:.4f} mean "
            f"{self.brep_to_mesh.mean:.4f} mm; Hausdorff {self.hausdorff:.4f} mm (target "
            f"{self.tolerance:g}); STEP read back valid={self.step_valid}{' (healed solid)' if self.step_healed else ''}; edge tolerance <= {self.max_edge_tolerance:.4f} mm; {self.rounds} rounds; "
            f"seconds: segment {s.segment:.2f}, fit {s.fit:.2f}, assemble {s.assemble:.2f}, "
            f"check {s.check:.2f}, total {s.total:.2f}"
        )


def deviation_stats(d: np.ndarray, n_exact: int) -> DeviationStats:
    d = np.asarray(d, dtype=np.float64)
    hist, _ = np.histogram(d, bins=np.array(HISTOGRAM_EDGES))
    return DeviationStats(float(d.max(initial=0.0)), float(d.mean()) if len(d) else 0.0,
                          tuple(int(x) for x in hist), int(len(d)), int(n_exact))


# ------------------------------------------------------------------ topology


def topology_status(shape: Any) -> tuple[bool, int, int, int, bool]:
    """(valid, solids, shells, free edges, every shell closed) of a shape."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID
    from OCP.TopExp import TopExp, TopExp_Explorer
    from OCP.TopoDS import TopoDS
    from OCP.collections import (
        IndexedDataMap_TopoDS_Shape_List_TopoDS_Shape_TopTools_ShapeMapHasher as EdgeFaceMap,
    )

    valid = bool(BRepCheck_Analyzer(shape).IsValid())
    counts = []
    for kind in (TopAbs_SOLID, TopAbs_SHELL):
        exp = TopExp_Explorer(shape, kind)
        n = 0
        while exp.More():
            n += 1
            exp.Next()
        counts.append(n)
    emap = EdgeFaceMap()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, emap)
    free = 0
    for i in range(1, emap.Extent() + 1):
        if BRep_Tool.Degenerated_s(TopoDS.Edge(emap.FindKey(i))):
            continue
        if emap.FindFromIndex(i).Size() != 2:
            free += 1
    closed = True
    exp = TopExp_Explorer(shape, TopAbs_SHELL)
    while exp.More():
        closed &= bool(BRep_Tool.IsClosed_s(exp.Current()))
        exp.Next()
    return valid, counts[0], counts[1], free, closed and counts[1] > 0


def volume_area(shape: Any, eps: float = 1e-4) -> tuple[float, float]:
    """Volume (mm^3) and area (mm^2) by adaptive ``BRepGProp`` integration."""
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    g = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, g, eps, False)
    vol = float(g.Mass())
    g = GProp_GProps()
    BRepGProp.SurfaceProperties_s(shape, g, eps, False)
    return vol, float(g.Mass())


# ----------------------------------------------------------------- distances


def mesh_to_brep(
    topo: MeshTopology,
    seg: Segmentation,
    geo: Geometry,
    surfaces: Sequence[Any],
    tolerance: float,
    exact_above: float = 0.5,
    cache: dict[bytes, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Mesh -> B-Rep distances (module docstring).

    Returns the distance of every sample (7 per triangle, mm), the largest per
    patch, and the number of samples measured exactly. ``cache`` : each patch's
    distances by its faces and its surface (frame, heights, knots), across the
    refinement rounds of one fit.
    """
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    faces_of = seg.patch_faces()
    out = []
    per_patch = np.zeros(seg.n_patches)
    n_exact = 0
    for p, faces in enumerate(faces_of):
        key = b""
        if cache is not None:
            key = _patch_key(faces, geo.faces[p], tolerance, exact_above)
            if key in cache:
                d, k = cache[key]
                n_exact += k
                per_patch[p] = d.max()
                out.append(d)
                continue
        tri = topo.vertices[topo.faces[faces]]
        pts = np.einsum("sj,kjd->ksd", BARYCENTRIC, tri).reshape(-1, 3)
        d = geo.faces[p].deviation(pts)
        hot = np.flatnonzero(d > exact_above * tolerance)
        if len(hot):
            bounds = surfaces[p].Bounds()
            proj = None
            if all(abs(b) < 1e99 for b in bounds):
                # one projector per face: its extrema grid is built once, not per point (~2.4x faster
                # on a B-spline patch, same distances to 1e-15)
                proj = GeomAPI_ProjectPointOnSurf()
                proj.Init(surfaces[p], *bounds)
            for i in hot:
                pnt = gp_Pnt(*map(float, pts[i]))
                if proj is None:
                    one = GeomAPI_ProjectPointOnSurf(pnt, surfaces[p])
                else:
                    proj.Perform(pnt)
                    one = proj
                if one.NbPoints() > 0:
                    d[i] = min(d[i], float(one.LowerDistance()))
            n_exact += len(hot)
        if cache is not None:
            cache[key] = (d, len(hot))
        per_patch[p] = d.max()
        out.append(d)
    return np.concatenate(out), per_patch, n_exact


def distances_to_faces(points: np.ndarray, candidates: Sequence[Sequence[int]], faces: Sequence[Any]) -> np.ndarray:
    """Exact distance (mm) of each point to the nearest of its candidate trimmed faces.

    points : (k, 3) mm; candidates : k lists of indices into ``faces`` (TopoDS_Face),
    each non-empty. A face whose bounding box is farther than the best distance so far
    is skipped (the box distance is a lower bound).
    """
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape
    from OCP.gp import gp_Pnt

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(candidates) != len(pts):
        raise ValueError(f"{len(candidates)} candidate lists for {len(pts)} points")
    boxes: dict[int, np.ndarray] = {}

    def box(f: int) -> np.ndarray:
        if f not in boxes:
            b = Bnd_Box()
            BRepBndLib.Add_s(faces[f], b)
            lo, hi = b.CornerMin(), b.CornerMax()
            boxes[f] = np.array([lo.X(), lo.Y(), lo.Z(), hi.X(), hi.Y(), hi.Z()])
        return boxes[f]

    out = np.full(len(pts), np.inf)
    for i, (q, cand) in enumerate(zip(pts, candidates)):
        if not len(cand):
            raise ValueError(f"point {i} has no candidate face")
        gaps = [float(np.linalg.norm(np.maximum(0.0, np.maximum(box(f)[:3] - q, q - box(f)[3:])))) for f in cand]
        vertex = None
        for gap, f in sorted(zip(gaps, cand)):
            if gap >= out[i]:
                break
            if vertex is None:
                vertex = BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, q))).Vertex()
            ext = BRepExtrema_DistShapeShape(vertex, faces[f])
            if ext.IsDone() and ext.NbSolution() > 0:
                out[i] = min(out[i], float(ext.Value()))
    return out


def mesh_to_faces(
    topo: MeshTopology, seg: Segmentation, faces: Sequence[Any], d: np.ndarray, tolerance: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Mesh -> B-Rep distances of ``mesh_to_brep`` with every sample over ``tolerance`` measured
    again against the trimmed faces of its own patch and its border neighbours (module docstring).

    faces : the solid's TopoDS_Face per patch (``BuiltSolid.faces``); d : ``mesh_to_brep``'s
    distances (7 per triangle, patch order). Returns the distances, the largest per patch and
    the number of samples measured again.
    """
    faces_of = seg.patch_faces()
    sizes = np.array([7 * len(f) for f in faces_of], dtype=np.int64)
    owner = np.repeat(np.arange(seg.n_patches), sizes)
    hot = np.flatnonzero(d > tolerance)
    d = d.copy()
    if len(hot):
        nbrs: list[set[int]] = [{p} for p in range(seg.n_patches)]
        for bd in seg.borders:
            nbrs[bd.left].add(bd.right)
            nbrs[bd.right].add(bd.left)
        start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        local = hot - start[owner[hot]]
        tri = np.array([faces_of[p][k // 7] for p, k in zip(owner[hot], local)], dtype=np.int64)
        pts = np.einsum("kj,kjd->kd", BARYCENTRIC[local % 7], topo.vertices[topo.faces[tri]])
        d[hot] = distances_to_faces(pts, [sorted(nbrs[p]) for p in owner[hot]], faces)
    per_patch = np.zeros(seg.n_patches)
    np.maximum.at(per_patch, owner, d)
    return d, per_patch, len(hot)


def _patch_key(faces: np.ndarray, fg: Any, tolerance: float, exact_above: float) -> bytes:
    """The exact inputs of one patch's mesh -> B-Rep distances, hashed."""
    h = hashlib.sha1(b"m2b" + fg.kind.encode() + bytes([fg.direct]))
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    for a in (fg.origin, fg.e1, fg.e2, fg.normal, fg.radius, tolerance, exact_above):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    if fg.field is not None:
        hf = fg.field
        for a in (hf.heights, hf.knots_u, hf.knots_v):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        h.update(bytes([hf.degree_u, hf.degree_v]))
    return h.digest()


def _face_points(face: Any, n: int) -> np.ndarray:
    """About n points of a face: a UV grid inside its wire, on its surface."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepTools import BRepTools
    from OCP.IntTools import IntTools_FClass2d
    from OCP.TopAbs import TopAbs_IN
    from OCP.gp import gp_Pnt2d

    u0, u1, v0, v1 = BRepTools.UVBounds_s(face)
    surf = BRep_Tool.Surface_s(face)
    # grid proportional to the extent of the parameter box in 3D
    pu = [surf.Value(u, 0.5 * (v0 + v1)) for u in np.linspace(u0, u1, 9)]
    pv = [surf.Value(0.5 * (u0 + u1), v) for v in np.linspace(v0, v1, 9)]
    lu = sum(pu[i].Distance(pu[i + 1]) for i in range(8)) + 1e-9
    lv = sum(pv[i].Distance(pv[i + 1]) for i in range(8)) + 1e-9
    area_box = lu * lv
    step = np.sqrt(area_box / max(n, 1) * 0.7)
    nu = int(np.clip(np.ceil(lu / step), 3, 400))
    nv = int(np.clip(np.ceil(lv / step), 3, 400))
    cls = IntTools_FClass2d(face, 1e-7)
    out = []
    for u in u0 + (np.arange(nu) + 0.5) * (u1 - u0) / nu:
        for v in v0 + (np.arange(nv) + 0.5) * (v1 - v0) / nv:
            if cls.Perform(gp_Pnt2d(float(u), float(v))) == TopAbs_IN:
                p = surf.Value(float(u), float(v))
                out.append((p.X(), p.Y(), p.Z()))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _edge_points(edge: Any, n: int = 24) -> np.ndarray:
    from OCP.BRepAdaptor import BRepAdaptor_Curve

    curve = BRepAdaptor_Curve(edge)
    a, b = curve.FirstParameter(), curve.LastParameter()
    out = []
    for t in np.linspace(a, b, n):
        p = curve.Value(float(t))
        out.append((p.X(), p.Y(), p.Z()))
    return np.array(out)


def brep_to_mesh(
    built: BuiltSolid, topo: MeshTopology, face_areas: np.ndarray, n_samples: int,
    distance: MeshDistance | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B-Rep -> mesh distances of face and edge samples (module docstring).

    ``distance``: the mesh's :class:`~paramcad.metrics.MeshDistance` when the caller keeps one
    (its tree is built once for all rounds), else one is built here.
    Returns the distances (mm), the largest per face over the face's own UV
    samples (patch order) and the largest per edge over its curve samples.
    """

    total = float(face_areas.sum())
    chunks: list[np.ndarray] = []
    owner: list[np.ndarray] = []
    for p, face in enumerate(built.faces):
        pts = _face_points(face, int(max(16, n_samples * face_areas[p] / total)))
        chunks.append(pts)
        owner.append(np.full(len(pts), p))
    n_faces = len(built.faces)
    for e, edge in enumerate(built.edges):
        pts = _edge_points(edge)
        chunks.append(pts)
        owner.append(np.full(len(pts), n_faces + e))
    pts = np.vstack(chunks)
    own = np.concatenate(owner)
    d = (distance or MeshDistance(topo.vertices, topo.faces))(pts)
    per = np.zeros(n_faces + len(built.edges))
    np.maximum.at(per, own, d)
    return d, per[:n_faces], per[n_faces:]


def face_points_over(
    face: Any, topo: MeshTopology, face_area: float, total_area: float, n_samples: int, tolerance: float,
    distance: MeshDistance | None = None,
) -> np.ndarray:
    """(k, 3) mm: the UV samples of one face, as :func:`brep_to_mesh` takes them (``face_area`` of
    the patch's triangles against ``total_area`` of the mesh, ``n_samples`` in all), that lie
    further than ``tolerance`` from the mesh (``distance`` as in :func:`brep_to_mesh`)."""
    pts = _face_points(face, int(max(16, n_samples * face_area / total_area)))
    if not len(pts):
        return pts
    return pts[(distance or MeshDistance(topo.vertices, topo.faces))(pts) > tolerance]
