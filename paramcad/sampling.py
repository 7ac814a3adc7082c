"""Tessellation of B-Rep solids and uniform sampling of triangle surfaces.

Shared by the measurement code (``paramcad.measure``) and the dataset builder.

Accuracy statement. ``tessellate`` meshes the shape with OCCT's
``BRepMesh_IncrementalMesh`` at an *absolute* linear deflection (mm) and an
angular deflection (rad). Mesh vertices lie on the true surface; triangle
interiors deviate from it by the chordal error, which OCCT controls to the
order of ``deflection`` (measured worst case over 20,000 samples: 1.0 x on
cylinders and tori, 2.0 x on spheres). ``sample_surface`` draws points on the
triangles, so sampled points lie within ~2 x ``deflection`` of the true surface
(0.1 mm at the default 0.05 mm); their normals are the triangle normals. For
exact points and normals on the B-Rep itself use :func:`sample_solid_exact`.

Cost (2-core machine, filleted 120 x 60 x 30 shell, 52 faces): meshing at
0.05 mm / 0.2 rad ~ 20 ms; extracting nodes ~ 5 us per node (Python loop over
OCP accessors, there is no bulk accessor in OCP 8).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from paramcad.errors import GeometryError, PointCloudError

__all__ = [
    "DEFAULT_DEFLECTION",
    "DEFAULT_ANGULAR",
    "FaceMesh",
    "tessellate",
    "tessellate_faces",
    "weld",
    "triangle_areas",
    "triangle_normals",
    "sample_surface",
    "sample_triangles",
    "sample_solid",
    "sample_solid_exact",
    "as_topods",
]

DEFAULT_DEFLECTION: float = 0.05
"""Linear deflection of ``tessellate``, mm (absolute; OCCT's chordal error target)."""

DEFAULT_ANGULAR: float = 0.2
"""Angular deflection of ``tessellate``, rad (~11.5 deg between adjacent normals)."""

# Vertices of neighbouring B-Rep faces on a shared edge are computed twice by
# OCCT; they agree to ~1e-12 mm. Welding merges vertices closer than this (mm).
_WELD_TOL: float = 1e-6
#: A face BRepMesh leaves without triangles at the asked deflection is meshed again
#: at these multiples of it (a fitted 2,048-point motor can: one B-spline face of
#: 15 mm^2 got none at 0.02 mm; meshed alone, none up to 0.32 mm and 157 triangles
#: at 1.28 mm, tests/fixtures/untriangulable_bspline_face.brep).
RETRY_DEFLECTION_FACTORS: tuple[float, ...] = (4.0, 16.0, 64.0)


def as_topods(shape: Any) -> Any:
    """The OCP ``TopoDS_Shape`` of a build123d object, or ``shape`` itself.

    Raises GeometryError for ``None`` / null shapes and objects that are neither.
    """
    from OCP.TopoDS import TopoDS_Shape

    if shape is None:
        raise GeometryError("shape is None; expected a build123d Solid/Part or an OCP TopoDS_Shape")
    wrapped = getattr(shape, "wrapped", shape)
    if not isinstance(wrapped, TopoDS_Shape):
        raise GeometryError(
            f"shape must be a build123d Shape or an OCP TopoDS_Shape, got {type(shape).__name__}"
        )
    if wrapped.IsNull():
        raise GeometryError("shape is a null TopoDS_Shape")
    return wrapped


@dataclass(frozen=True)
class FaceMesh:
    """Triangulation of one B-Rep face, in world coordinates.

    face : the OCP ``TopoDS_Face`` (orientation included).
    nodes : (n, 3) float, mm, on the true surface.
    uv : (n, 2) float, surface parameters of the nodes (NaN if OCCT gave none).
    triangles : (m, 3) int, indices into ``nodes``, ordered so that the
        right-hand normal points out of the material.
    reversed : True if the face is REVERSED in the solid (outward normal is
        -dS/du x dS/dv).
    deflection : the linear deflection, mm, the face was meshed at: more than
        asked where OCCT gave no triangles at that (``RETRY_DEFLECTION_FACTORS``).
    """

    face: Any
    nodes: np.ndarray
    uv: np.ndarray
    triangles: np.ndarray
    reversed: bool
    deflection: float = float("nan")


def tessellate_faces(
    shape: Any, deflection: float = DEFAULT_DEFLECTION, angular: float = DEFAULT_ANGULAR
) -> list[FaceMesh]:
    """Per-face triangulation of ``shape`` (see :class:`FaceMesh`).

    deflection : linear deflection, mm (absolute); angular : rad.
    The triangulation is stored on the shape by OCCT (a finer existing one is
    kept). A face OCCT leaves without triangles is meshed again at
    ``RETRY_DEFLECTION_FACTORS`` times the deflection (its ``FaceMesh.deflection``
    says which; its edges may then not match the neighbours' nodes); a face
    that still has none raises GeometryError naming it.
    """
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    if not (np.isfinite(deflection) and deflection > 0):
        raise GeometryError(f"deflection must be a positive number of mm, got {deflection!r}")
    if not (np.isfinite(angular) and angular > 0):
        raise GeometryError(f"angular must be a positive number of radians, got {angular!r}")
    s = as_topods(shape)
    BRepMesh_IncrementalMesh(s, float(deflection), False, float(angular), False)
    out: list[FaceMesh] = []
    exp = TopExp_Explorer(s, TopAbs_FACE)
    while exp.More():
        face = TopoDS.Face(exp.Current())
        exp.Next()
        loc = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(face, loc)
        used = float(deflection)
        for k in RETRY_DEFLECTION_FACTORS:
            if tri is not None and tri.NbTriangles() > 0:
                break
            used = float(deflection) * k
            BRepMesh_IncrementalMesh(face, used, False, float(angular), False)
            tri = BRep_Tool.Triangulation_s(face, loc)
        if tri is None or tri.NbTriangles() == 0:
            kind = BRep_Tool.Surface_s(face).DynamicType().Name()
            raise GeometryError(f"face {len(out)} of the shape ({kind}) could not be triangulated by OCCT "
                                f"at deflections up to {used:g} mm")
        trsf = loc.Transformation()
        nn = tri.NbNodes()
        nodes = np.array(
            [(p.X(), p.Y(), p.Z()) for p in (tri.Node(i) for i in range(1, nn + 1))], dtype=np.float64
        )
        if not loc.IsIdentity():
            rot = np.array([[trsf.Value(i, j) for j in (1, 2, 3)] for i in (1, 2, 3)])
            tr = np.array([trsf.Value(i, 4) for i in (1, 2, 3)])
            nodes = nodes @ rot.T + tr
        if tri.HasUVNodes():
            uv = np.array(
                [(q.X(), q.Y()) for q in (tri.UVNode(i) for i in range(1, nn + 1))], dtype=np.float64
            )
        else:
            uv = np.full((nn, 2), np.nan)
        tris = np.array([tri.Triangle(i).Get() for i in range(1, tri.NbTriangles() + 1)], dtype=np.int64)
        tris -= 1
        rev = face.Orientation() == TopAbs_REVERSED
        if rev:
            tris = tris[:, [0, 2, 1]]
        out.append(FaceMesh(face=face, nodes=nodes, uv=uv, triangles=tris, reversed=rev, deflection=used))
    if not out:
        raise GeometryError("shape has no faces to tessellate")
    return out


def weld(
    vertices: np.ndarray, faces: np.ndarray, tol: float = _WELD_TOL
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (mm) and drop degenerate triangles.

    Returns (vertices (V', 3), faces (F', 3), kept (F',) int: index of each kept
    face in the input).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pairs = cKDTree(v).query_pairs(tol, output_type="ndarray")
    n = len(v)
    if len(pairs):
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, label = connected_components(g, directed=False)
    else:
        label = np.arange(n)
    # representative = first vertex of each class, classes renumbered by first use
    uniq, first = np.unique(label, return_index=True)
    order = np.argsort(first)
    remap_class = np.empty(len(uniq), dtype=np.int64)
    remap_class[order] = np.arange(len(uniq))
    new_index = remap_class[label]
    v_new = v[first[order]]
    f_new = new_index[f]
    ok = (f_new[:, 0] != f_new[:, 1]) & (f_new[:, 1] != f_new[:, 2]) & (f_new[:, 0] != f_new[:, 2])
    kept = np.nonzero(ok)[0]
    return v_new, f_new[ok], kept


def _stack(face_meshes: list[FaceMesh]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate face meshes: (vertices, faces, face id of every triangle)."""
    verts, tris, fid = [], [], []
    off = 0
    for k, fm in enumerate(face_meshes):
        verts.append(fm.nodes)
        tris.append(fm.triangles + off)
        fid.append(np.full(len(fm.triangles), k, dtype=np.int64))
        off += len(fm.nodes)
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(fid)


def tessellate(
    shape: Any, deflection: float = DEFAULT_DEFLECTION, angular: float = DEFAULT_ANGULAR
) -> tuple[np.ndarray, np.ndarray]:
    """Watertight triangle mesh of a B-Rep shape.

    shape : build123d Shape or OCP TopoDS_Shape.
    deflection : linear deflection, mm, absolute (vertices are on the true
        surface, triangle interiors within ~1-2 x deflection of it).
    angular : angular deflection, rad.
    Returns vertices (V, 3) float64 mm, faces (F, 3) int64; faces are oriented
    outward for a valid solid, shared B-Rep edges are welded, degenerate
    triangles dropped.
    """
    v, f, _ = _stack(tessellate_faces(shape, deflection, angular))
    v, f, _ = weld(v, f)
    return v, f


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float, mm^2: area of every triangle."""
    t = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def triangle_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float: right-hand unit normal of every triangle (0 for degenerate)."""
    t = vertices[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def _check_mesh_arrays(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise PointCloudError(f"vertices must be a non-empty (V, 3) array, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise PointCloudError("vertices contain NaN or infinite coordinates")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise PointCloudError(f"faces must be a non-empty (F, 3) integer array, got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise PointCloudError(f"faces must be integers, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise PointCloudError(f"faces index vertices outside [0, {len(v) - 1}]")
    return v, f.astype(np.int64)


def sample_triangles(tri: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform-by-area points on triangles (Osada et al. 2002, sqrt barycentric trick).

    tri : (F, 3, 3) float, mm, the triangles' corners; n : number of points.
    Returns points (n, 3) float and the index (n,) of the triangle of each.
    """
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if not total > 0:
        raise GeometryError("mesh has zero total area")
    cdf = np.cumsum(area)
    cdf /= cdf[-1]
    fi = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(tri) - 1)
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    t = tri[fi]
    pts = (1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1] + (r1 * r2)[:, None] * t[:, 2]
    return pts, fi


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform-by-area random points on a triangle mesh.

    vertices : (V, 3) float, mm; faces : (F, 3) int (outward orientation gives
    outward normals); n : number of points; rng : numpy Generator (the result is
    a deterministic function of its state).
    Returns points (n, 3) float mm on the triangles, normals (n, 3) unit
    triangle normals, face_index (n,) int.
    """
    v, f = _check_mesh_arrays(vertices, faces)
    if not isinstance(n, (int, np.integer)) or n <= 0:
        raise PointCloudError(f"n must be a positive integer, got {n!r}")
    if not isinstance(rng, np.random.Generator):
        raise PointCloudError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    pts, fi = sample_triangles(v[f], n, rng)
    nrm = triangle_normals(v, f)[fi]
    return pts, nrm, fi


def sample_solid(
    shape: Any, n: int, seed: int = 0, deflection: float = DEFAULT_DEFLECTION, angular: float = DEFAULT_ANGULAR
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` uniform surface points of a solid (on its tessellation).

    Points lie on the tessellation, i.e. within ~2 x ``deflection`` (mm) of the
    true surface (see the module docstring); normals are outward triangle
    normals. Deterministic from ``seed``.
    Returns points (n, 3) float mm, normals (n, 3).
    """
    v, f = tessellate(shape, deflection, angular)
    pts, nrm, _ = sample_surface(v, f, n, np.random.default_rng(seed))
    return pts, nrm


# ---------------------------------------------------------------------------
# exact samples on the B-Rep surface
# ---------------------------------------------------------------------------


def _ax3(pos: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    o, x, y, z = pos.Location(), pos.XDirection(), pos.YDirection(), pos.Direction()
    return (
        np.array([o.X(), o.Y(), o.Z()]),
        np.array([x.X(), x.Y(), x.Z()]),
        np.array([y.X(), y.Y(), y.Z()]),
        np.array([z.X(), z.Y(), z.Z()]),
    )


def _unit(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return np.divide(a, n, out=np.zeros_like(a), where=n > 0)


def _eval_face(
    fm: FaceMesh, tri: np.ndarray, bary: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, outward unit normals and |k_max| (mm^-1) at barycentric samples.

    tri : (m,) triangle indices of the face; bary : (m, 3) barycentric weights.
    The sample's (u, v) is the barycentric interpolation of the node UVs, so the
    point lies on the true surface. Plane / cylinder / sphere are evaluated in
    closed form (vectorised); other surface types pointwise with
    ``BRepLProp_SLProps``.
    """
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Cylinder, GeomAbs_Plane, GeomAbs_Sphere

    corners = fm.triangles[tri]  # (m, 3)
    lin = np.einsum("mk,mkd->md", bary, fm.nodes[corners])
    sign = -1.0 if fm.reversed else 1.0
    ad = BRepAdaptor_Surface(fm.face, True)  # True: face restriction + location
    st = ad.GetType()
    m = len(tri)
    if st == GeomAbs_Plane:
        o, x, y, z = _ax3(ad.Plane().Position())
        handed = np.sign(np.dot(np.cross(x, y), z))
        nrm = np.tile(sign * handed * z, (m, 1))
        return lin, nrm, np.zeros(m)
    if np.isnan(fm.uv).any():
        # no UV: fall back to the chordal point and the triangle normal
        t = fm.nodes[corners]
        nrm = _unit(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
        return lin, nrm, np.full(m, np.nan)
    uv = np.einsum("mk,mkd->md", bary, fm.uv[corners])
    u, v = uv[:, 0], uv[:, 1]
    if st == GeomAbs_Cylinder:
        cyl = ad.Cylinder()
        o, x, y, z = _ax3(cyl.Position())
        r = cyl.Radius()
        radial = np.cos(u)[:, None] * x + np.sin(u)[:, None] * y
        pts = o + r * radial + v[:, None] * z
        handed = np.sign(np.dot(np.cross(x, y), z))
        return pts, sign * handed * radial, np.full(m, 1.0 / r)
    if st == GeomAbs_Sphere:
        sph = ad.Sphere()
        o, x, y, z = _ax3(sph.Position())
        r = sph.Radius()
        radial = np.cos(v)[:, None] * (np.cos(u)[:, None] * x + np.sin(u)[:, None] * y) + np.sin(v)[:, None] * z
        pts = o + r * radial
        handed = np.sign(np.dot(np.cross(x, y), z))
        return pts, sign * handed * radial, np.full(m, 1.0 / r)
    from OCP.BRepLProp import BRepLProp_SLProps

    props = BRepLProp_SLProps(ad, 2, 1e-9)
    pts = np.empty((m, 3))
    nrm = np.empty((m, 3))
    kap = np.empty(m)
    for i in range(m):
        props.SetParameters(float(u[i]), float(v[i]))
        p = props.Value()
        pts[i] = (p.X(), p.Y(), p.Z())
        if props.IsNormalDefined():
            d = props.Normal()
            nrm[i] = (d.X(), d.Y(), d.Z())
        else:
            nrm[i] = np.nan
        if props.IsCurvatureDefined():
            kap[i] = max(abs(props.MaxCurvature()), abs(props.MinCurvature()))
        else:
            kap[i] = np.nan
    nrm *= sign
    bad = ~np.isfinite(nrm).all(axis=1)
    if bad.any():  # singular points (apex, pole): use the triangle normal
        t = fm.nodes[corners[bad]]
        nrm[bad] = _unit(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
    return pts, nrm, kap


def sample_solid_exact(
    face_meshes: list[FaceMesh], n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Uniform-by-area samples on the true B-Rep surface with exact normals.

    Triangles of the tessellation are drawn by area and a uniform barycentric
    point is mapped through the face's (u, v) to the surface, so points are on
    the exact surface (density uniform up to the chordal-area error, relative
    O(deflection / radius)).
    Returns points (n, 3) mm, outward unit normals (n, 3), |k_max| (n,) mm^-1
    (largest-magnitude principal curvature; NaN where undefined), and the
    global triangle index (n,) into the stacked face meshes.
    """
    v, f, fid = _stack(face_meshes)
    area = triangle_areas(v, f)
    cdf = np.cumsum(area)
    cdf /= cdf[-1]
    ti = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(f) - 1)
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    pts = np.empty((n, 3))
    nrm = np.empty((n, 3))
    kap = np.empty(n)
    starts = np.concatenate([[0], np.cumsum([len(fm.triangles) for fm in face_meshes])])
    order = np.argsort(fid[ti], kind="stable")
    sorted_f = fid[ti][order]
    bounds = np.searchsorted(sorted_f, np.arange(len(face_meshes) + 1))
    for k, fm in enumerate(face_meshes):
        sel = order[bounds[k] : bounds[k + 1]]
        if not len(sel):
            continue
        p, nn, kk = _eval_face(fm, ti[sel] - starts[k], bary[sel])
        pts[sel], nrm[sel], kap[sel] = p, nn, kk
    return pts, nrm, kap, ti
