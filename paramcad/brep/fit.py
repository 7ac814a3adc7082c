"""Patch and border fitting (numpy): the geometry of the B-Rep solid.

Geometry (numpy, :func:`fit_geometry`):

1. Corners. A corner on analytic patches is projected onto all of their
   surfaces (alternating projections: they converge to the intersection of
   two or three planes and to plane-cylinder curves); a corner of free-form
   patches only is moved along its normal onto the least-squares quadric of
   its 2-ring (denoising without shrinking curved surfaces), by at most
   ``CORNER_MOVE * tolerance``: at creases the quadric lies off the mesh
   (62 of 1,922 corners of a 25,000-point knob more than 0.05 mm, up to
   0.11 mm, each the end of a border curve off the mesh).
2. Borders, each fitted ONCE, as a clamped B-spline of degree <= ``degree_cap``
   from corner to corner: a least-squares cubic of the chain's vertices, then
   twice sampled, moved onto the surface and refitted. "The surface" is the
   analytic surface(s) of the border's sides (alternating projections), else
   the mesh triangles around the chain (closest points). Poles
   are added until the curve is within ``0.6 * accept_fraction * tolerance``
   of a free-form surface or ``0.05 * tolerance`` of an analytic one.
   At every corner the curves must leave in the angular order of their
   chains' first mesh edges: an end tangent that turns more than 40% of the
   way to a neighbouring chain is clamped at that limit. Curves that still
   cross another border of a face (tested on polylines in the face's
   parameter plane) are replaced by their chain (degree 1; on a cylinder
   densified on the surface), which cannot cross.
3. Surfaces. Plane and cylinder patches keep their primitive (exact
   ``Geom_Plane`` / ``Geom_CylindricalSurface``). A free-form patch is a
   B-spline height field over its area-weighted mean plane (O, e1, e2, n):
   ``S(u, v) = O + u e1 + v e2 + h(u, v) n`` with bicubic h whose poles sit
   on the Greville abscissae, so the parameters of a point ARE its plane
   coordinates. h is fitted to the 7 barycentric samples of every triangle
   (area weights) and to samples of the patch's border curves (weight
   ``boundary_weight``), with a small bending penalty and three Lawson
   reweightings towards the minimax fit; the pole grid grows over
   ``surface_grids`` until the two-sided bound (4.) is within
   ``accept_fraction * tolerance``.
4. Two-sided bound per patch: at the 7 barycentric points of every triangle,
   the distance along the surface's projection direction (plane normal,
   cylinder radius, height direction n) between the triangle and the
   surface. It bounds the distance from the triangle point to the surface
   and from the surface point on the same line to the mesh.
5. Consistency: each border between two free-form patches moves to the
   middle of its two surfaces (end tangents kept) and the surfaces are
   refitted to it, which shrinks the curve/surface gaps (edge tolerances).

The OCP assembly of the solid from this geometry is in :mod:`paramcad.brep.assemble`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from paramcad.brep.bspline import (
    CurveFit,
    HeightField,
    _bending,
    chord_parameters,
    fit_curve,
    greville,
    height_field_design,
    solve_height_field,
)
from paramcad.brep.chain_surface import ChainNeighbourhood, chain_neighbourhood, vertex_neighbours
from paramcad.brep.config import BRepConfig
from paramcad.brep.mesh import MeshTopology
from paramcad.brep.segment import Segmentation
from paramcad.primitives import Cylinder, Plane, orthonormal_frame

__all__ = ["FaceGeometry", "EdgeGeometry", "Geometry", "fit_geometry", "wire_crossings", "BARYCENTRIC"]

BARYCENTRIC = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [1 / 3, 1 / 3, 1 / 3]]
)
"""Barycentric sample points of every triangle used by the two-sided bound."""

CORNER_MOVE = 0.2
"""A free-form corner moves at most this times the tolerance onto its 2-ring quadric (it stays near the mesh)."""


# ------------------------------------------------------------------ faces


@dataclass(frozen=True)
class FaceGeometry:
    """The surface of one patch, in a frame (origin, e1, e2, normal).

    plane : S(u, v) = origin + u e1 + v e2 (normal = e1 x e2, outward).
    bspline : S(u, v) = origin + u e1 + v e2 + h(u, v) normal.
    cylinder : S(u, v) = origin + radius (cos u e1 + sin u e2) + v normal,
        normal = axis; ``direct`` if e1 x e2 = axis (surface normal away from
        the axis), else e2 = -(axis x e1) (surface normal towards the axis).
    The face's outward normal always equals dS/du x dS/dv.
    """

    kind: str
    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    normal: np.ndarray
    primitive: int = -1
    radius: float = 0.0
    direct: bool = True
    field: HeightField | None = field(default=None, repr=False)
    bound: float = 0.0  # two-sided bound over the patch's triangles, mm

    def to_uv(self, x: np.ndarray) -> np.ndarray:
        q = np.asarray(x, dtype=np.float64) - self.origin
        if self.kind == "cylinder":
            ang = np.mod(np.arctan2(q @ self.e2, q @ self.e1), 2 * np.pi)
            return np.column_stack([ang, q @ self.normal])
        return np.column_stack([q @ self.e1, q @ self.e2])

    def evaluate(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        u, v = uv[:, 0], uv[:, 1]
        if self.kind == "cylinder":
            return (
                self.origin
                + self.radius * (np.outer(np.cos(u), self.e1) + np.outer(np.sin(u), self.e2))
                + np.outer(v, self.normal)
            )
        p = self.origin + np.outer(u, self.e1) + np.outer(v, self.e2)
        if self.kind == "bspline":
            assert self.field is not None
            p = p + np.outer(self.field(u, v), self.normal)
        return p

    def deviation(self, x: np.ndarray) -> np.ndarray:
        """(n,) mm: distance from x to the surface along its projection direction (>= true distance)."""
        q = np.asarray(x, dtype=np.float64) - self.origin
        if self.kind == "plane":
            return np.abs(q @ self.normal)
        if self.kind == "cylinder":
            t = q @ self.normal
            return np.abs(np.linalg.norm(q - np.outer(t, self.normal), axis=1) - self.radius)
        assert self.field is not None
        return np.abs(q @ self.normal - self.field(q @ self.e1, q @ self.e2))

    def project(self, x: np.ndarray) -> np.ndarray:
        """(n, 3): x moved onto the surface along its projection direction."""
        q = np.asarray(x, dtype=np.float64) - self.origin
        if self.kind == "plane":
            return x - np.outer(q @ self.normal, self.normal)
        if self.kind == "cylinder":
            t = q @ self.normal
            perp = q - np.outer(t, self.normal)
            rho = np.maximum(np.linalg.norm(perp, axis=1), 1e-300)
            return self.origin + np.outer(t, self.normal) + perp * (self.radius / rho)[:, None]
        assert self.field is not None
        z = self.field(q @ self.e1, q @ self.e2)
        return x + np.outer(z - q @ self.normal, self.normal)

    def poles(self) -> np.ndarray:
        """(nu, nv, 3) poles of the B-spline surface (bspline only)."""
        assert self.field is not None
        gu, gv = self.field.grid_uv()
        return (
            self.origin
            + gu[:, None, None] * self.e1
            + gv[None, :, None] * self.e2
            + self.field.heights[:, :, None] * self.normal
        )


@dataclass(frozen=True)
class EdgeGeometry:
    """A border's 3D curve on [0, 1] from corner ``start`` to corner ``end``."""

    curve: CurveFit = field(repr=False)
    start: int
    end: int
    residual: float  # largest residual along the vertex normals, mm


@dataclass(frozen=True)
class Geometry:
    """Fitted geometry of a segmentation: corners (C, 3), edges, faces, per-patch bounds.

    A border between two analytic patches lies on their intersection; where
    the two surfaces are (nearly) tangent or apart along it, the alternating
    projections do not meet and the smaller patch is listed in ``conflicts``
    (it should become free-form).
    """

    corner_points: np.ndarray = field(repr=False)
    corner_index: dict[int, int] = field(repr=False)
    edges: tuple[EdgeGeometry, ...] = field(repr=False)
    faces: tuple[FaceGeometry, ...] = field(repr=False)
    conflicts: tuple[int, ...] = ()  # analytic patches whose border with another analytic patch is ill-defined

    @property
    def bounds(self) -> np.ndarray:
        """Per patch: the two-sided bound, mm; infinite for the ``conflicts``."""
        b = np.array([f.bound for f in self.faces])
        b[list(self.conflicts)] = np.inf
        return b


# ------------------------------------------------------------- projection


def _project(x: np.ndarray, models: list[Plane | Cylinder], iterations: int = 12) -> np.ndarray:
    """Alternating projections of points x (n, 3) onto all models.

    Converges at once for orthogonal planes and linearly for transversal
    surfaces; for tangent ones (a fillet meeting its plane) slowly, but the
    points are then within the iterations' last step of both surfaces.
    """
    if not models:
        return x
    if len(models) == 1:
        return models[0].project(x)
    y = x
    for _ in range(iterations):
        prev = y
        for m in models:
            y = m.project(y)
        if np.abs(y - prev).max() < 1e-9:
            break
    return y


def _vertex_normals(topo: MeshTopology) -> np.ndarray:
    acc = np.zeros_like(topo.vertices)
    w = topo.normals * topo.areas[:, None]
    for k in range(3):
        np.add.at(acc, topo.faces[:, k], w)
    return acc / np.maximum(np.linalg.norm(acc, axis=1), 1e-300)[:, None]


def _quadric_position(x0: np.ndarray, n: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """x0 moved along n onto the least-squares quadric z = q(x, y) of ring points."""
    if len(ring) < 8:
        return x0
    e1, e2 = orthonormal_frame(n)
    q = ring - x0
    x, y, z = q @ e1, q @ e2, q @ n
    a = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(a, z, rcond=None)
    return x0 + coef[5] * n


def _corner_points(
    topo: MeshTopology, seg: Segmentation, vn: np.ndarray, adjacency: tuple[np.ndarray, np.ndarray], max_move: float
) -> np.ndarray:
    off, nb = adjacency
    pts = np.empty((len(seg.corners), 3))
    for i, c in enumerate(seg.corners):
        fs = topo.faces_of_vertex(int(c))
        prims = sorted({int(seg.patch_primitive[l]) for l in seg.labels[fs]} - {-1})
        x0 = topo.vertices[c]
        if prims:
            pts[i] = _project(x0[None], [seg.primitives[k] for k in prims], 60)[0]
        else:
            r1 = nb[off[c] : off[c + 1]]
            ring = np.unique(np.concatenate([nb[off[r] : off[r + 1]] for r in r1] + [r1]))
            ring = ring[ring != c]
            d = _quadric_position(x0, vn[c], topo.vertices[ring]) - x0
            pts[i] = x0 + d * min(1.0, max_move / max(float(np.linalg.norm(d)), 1e-300))
    return pts


# ----------------------------------------------------------------- borders


def _fit_border(
    pts: np.ndarray,
    models: list[Plane | Cylinder],
    local: ChainNeighbourhood | None,
    config: BRepConfig,
    level: int = 0,
    tangents: tuple[np.ndarray | None, np.ndarray | None] | None = None,
) -> tuple[CurveFit, float]:
    """Border curve at escalation ``level``: 0 smooth, 1 tight, 2 the chain itself.

    Level 0: a least-squares B-spline of the chain (ends at the corners),
    then twice: sample it, move the samples onto the surface (the analytic
    surfaces of the border's sides, alternating projections, else their
    closest points on the mesh triangles around the chain,
    :mod:`paramcad.brep.chain_surface`) and refit. A smooth curve across a
    zig-zag chain thus lies ON the surface instead of inside it. Poles are
    added (from a cubic Bezier up) until the curve is within
    ``0.6 * accept_fraction * tolerance`` of a free-form surface, within
    ``0.05 * tolerance`` of analytic ones. Level 1: a quarter of that, up to 8
    more poles. Level 2: the chain's polyline (degree 1: on the mesh, and it
    cannot cross another chain), on a cylinder densified with points on the
    surface until its chords sag by at most 1% of the tolerance. Returns the
    curve and its distance to the surface.
    """
    t = chord_parameters(pts)
    m = len(pts)
    curved = any(isinstance(md, Cylinder) for md in models)
    if (level >= 2 and not curved) or (m == 2 and not models):
        knots = np.concatenate([[0.0, 0.0], t[1:-1], [1.0, 1.0]])
        return CurveFit(pts.copy(), knots, 1), 0.0
    if level >= 2:  # on a cylinder: the chain's polyline, densified on the surface
        r = min(md.radius for md in models if isinstance(md, Cylinder))
        step = np.sqrt(8.0 * r * 0.01 * config.tolerance)  # chord sagitta <= 1% of the tolerance
        dense = [pts[:1]]
        for a, b in zip(pts[:-1], pts[1:]):
            k = int(max(1, np.ceil(np.linalg.norm(b - a) / step)))
            w = np.linspace(0.0, 1.0, k + 1)[1:, None]
            seg_pts = a + w * (b - a)
            if k > 1:
                seg_pts[:-1] = _project(seg_pts[:-1], models)
            dense.append(seg_pts)
        x = np.vstack(dense)
        td = chord_parameters(x)
        knots = np.concatenate([[0.0, 0.0], td[1:-1], [1.0, 1.0]])
        cf = CurveFit(x, knots, 1)
        xd = cf(np.linspace(0.0, 1.0, 4 * len(x)))
        return cf, float(np.linalg.norm(xd - _project(xd, models), axis=1).max())

    def onto(x: np.ndarray) -> np.ndarray:
        if models:
            return _project(x, models)
        assert local is not None
        return local.project(x)

    limit = _curve_limit(models, config, level)
    n = config.degree_cap + 1
    n_max = max(n, m) + (12 if level == 1 else 4)
    best: tuple[float, CurveFit] | None = None
    stale = 0
    while True:
        k = max(16, 4 * n)
        s = np.linspace(0.0, 1.0, k + 1)
        cf = fit_curve(pts, t, min(config.degree_cap + 1, m) if m > 2 else 2, config.degree_cap)
        use = tangents
        for _ in range(2):
            x = onto(cf(s))
            x[0], x[-1] = pts[0], pts[-1]
            cf = fit_curve(x, s, n, config.degree_cap, tangents=use)
            if use is not None and not _tangents_ok(cf, use):
                use = None
                cf = fit_curve(x, s, n, config.degree_cap)
        sd = np.linspace(0.0, 1.0, 2 * k + 1)
        xd = cf(sd)
        dev = float(np.linalg.norm(xd - onto(xd), axis=1).max())
        if best is None or dev < 0.95 * best[0]:
            stale = 0
        else:
            stale += 1
        if best is None or dev < best[0]:
            best = (dev, cf)
        # more poles that do not lower the deviation by 5 % three times in a row
        # follow noise, not shape (wavy Poisson meshes: up to m + 4 refits per border)
        if dev <= limit or n >= n_max or stale >= 3:
            return best[1], best[0]
        n += 1


def _curve_limit(models: list[Plane | Cylinder], config: BRepConfig, level: int) -> float:
    """Largest accepted distance of a border curve from its surface, mm."""
    limit = (0.05 if models else 0.6 * config.accept_fraction) * config.tolerance
    return 0.25 * limit if level == 1 else limit


def _tangents_ok(cf: CurveFit, tan: tuple[np.ndarray | None, np.ndarray | None]) -> bool:
    ok = True
    if tan[0] is not None:
        ok &= bool((cf.poles[1] - cf.poles[0]) @ tan[0] > 0)
    if tan[1] is not None:
        ok &= bool((cf.poles[-1] - cf.poles[-2]) @ tan[1] > 0)
    return ok


def _corner_tangents(
    seg: Segmentation,
    chains: list[np.ndarray],
    curves: list[CurveFit],
    free: np.ndarray,
    corner_normals: np.ndarray,
    cidx: dict[int, int],
    share: float = 0.4,
) -> dict[int, list[np.ndarray | None]]:
    """End tangents that keep the curves at a corner in their chains' angular order.

    In the tangent plane of every corner, the chains leave in a cyclic order
    (their first mesh edges). A curve whose end tangent turns more than
    ``share`` of the angle to a neighbouring chain away from its own chain's
    first edge is given a tangent at that limit; curves then leave each
    corner in disjoint sectors and cannot cross near it. Only borders with
    ``free[b]`` (fewer than two analytic sides) are constrained.
    """
    inc: dict[int, list[tuple[int, int]]] = {}
    for b, bd in enumerate(seg.borders):
        inc.setdefault(cidx[int(bd.vertices[0])], []).append((b, 0))
        inc.setdefault(cidx[int(bd.vertices[-1])], []).append((b, 1))
    out: dict[int, list[np.ndarray | None]] = {}
    for c, items in inc.items():
        if len(items) < 2:
            continue
        e1, e2 = orthonormal_frame(corner_normals[c])
        phc, phk = [], []
        for b, end in items:
            ch, cf = chains[b], curves[b]
            dc = ch[1] - ch[0] if end == 0 else ch[-2] - ch[-1]
            dk = cf.poles[1] - cf.poles[0] if end == 0 else cf.poles[-2] - cf.poles[-1]
            phc.append(np.arctan2(dc @ e2, dc @ e1))
            phk.append(np.arctan2(dk @ e2, dk @ e1))
        phc_a, phk_a = np.array(phc), np.array(phk)
        order = np.argsort(phc_a)
        sc = phc_a[order]
        gap_next = np.mod(np.roll(sc, -1) - sc, 2 * np.pi)
        gap_prev = np.roll(gap_next, 1)
        if len(items) == 2:
            gap_next = gap_prev = np.minimum(gap_next, gap_prev)
        for rank, i in enumerate(order):
            b, end = items[i]
            if not free[b] or len(curves[b].poles) < 4:
                continue
            diff = np.mod(phk_a[i] - phc_a[i] + np.pi, 2 * np.pi) - np.pi
            lim = share * (gap_next[rank] if diff > 0 else gap_prev[rank])
            if abs(diff) <= lim:
                continue
            ph = phc_a[i] + np.sign(diff) * lim
            d = np.cos(ph) * e1 + np.sin(ph) * e2  # leaving the corner
            tan = out.setdefault(b, [None, None])
            tan[end] = d if end == 0 else -d  # tangent along the curve's direction
    return out


_CROSS_T = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 49))  # dense near the ends


def _uv_polyline(fg: FaceGeometry, cf: CurveFit, xyz: np.ndarray | None = None) -> np.ndarray:
    """The curve at ``_CROSS_T`` in the face's parameter plane (``xyz``: those points, if known)."""
    uv = fg.to_uv(cf(_CROSS_T) if xyz is None else xyz)
    if fg.kind == "cylinder":
        uv[:, 0] = np.unwrap(uv[:, 0])
    return uv


def _segments_cross(p: np.ndarray, q: np.ndarray) -> bool:
    """Whether polylines p and q (k, 2) cross properly.

    Touching (e.g. at a shared end point) does not count: an orientation
    below 1e-9 of the product of the segment lengths is taken as zero.
    """
    if (np.maximum(p.min(axis=0), q.min(axis=0)) > np.minimum(p.max(axis=0), q.max(axis=0))).any():
        return False
    a, b = p[:-1, None, :], p[1:, None, :]
    c, d = q[None, :-1, :], q[None, 1:, :]

    def orient(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return (y[..., 0] - x[..., 0]) * (z[..., 1] - x[..., 1]) - (y[..., 1] - x[..., 1]) * (z[..., 0] - x[..., 0])

    la = np.linalg.norm(b - a, axis=-1)
    lc = np.linalg.norm(d - c, axis=-1)
    eps = 1e-9 * la * lc
    o1, o2 = orient(a, b, c), orient(a, b, d)
    o3, o4 = orient(c, d, a), orient(c, d, b)

    def sgn(o: np.ndarray) -> np.ndarray:
        return np.where(o > eps, 1, np.where(o < -eps, -1, 0))

    return bool(((sgn(o1) * sgn(o2) < 0) & (sgn(o3) * sgn(o4) < 0)).any())


def wire_crossings(seg: Segmentation, faces: tuple[FaceGeometry, ...] | list[FaceGeometry], curves: list[CurveFit]) -> set[tuple[int, int]]:
    """Pairs of border ids whose curves cross in the parameter plane of a face they bound."""
    out: set[tuple[int, int]] = set()
    xyz: dict[int, np.ndarray] = {}  # every border bounds two faces: evaluate it once
    for p, loop in enumerate(seg.loops):
        if len(loop) < 2:
            continue
        fg = faces[p]
        ids = [b for b, _ in loop]
        for b in ids:
            if b not in xyz:
                xyz[b] = curves[b](_CROSS_T)
        polys = [_uv_polyline(fg, curves[b], xyz[b]) for b in ids]
        if fg.kind == "cylinder":  # one branch of the angle for the whole loop
            ref = polys[0][0, 0]
            polys = [q + np.array([2 * np.pi * np.round((ref - q[0, 0]) / (2 * np.pi)), 0.0]) for q in polys]
        for i in range(len(ids)):
            for j in range(i + 1, len(ids)):
                if _segments_cross(polys[i], polys[j]):
                    out.add((min(ids[i], ids[j]), max(ids[i], ids[j])))
    return out


# ---------------------------------------------------------------- surfaces


def _face_samples(topo: MeshTopology, faces: np.ndarray) -> np.ndarray:
    """(7 len(faces), 3) barycentric sample points of the triangles."""
    tri = topo.vertices[topo.faces[faces]]  # (k, 3, 3)
    return np.einsum("sj,kjd->ksd", BARYCENTRIC, tri).reshape(-1, 3)


def _outward(topo: MeshTopology, faces: np.ndarray) -> np.ndarray:
    m = (topo.normals[faces] * topo.areas[faces, None]).sum(axis=0)
    return m / np.linalg.norm(m)


def _plane_face(model: Plane, k: int, topo: MeshTopology, faces: np.ndarray) -> FaceGeometry:
    out = _outward(topo, faces)
    n = model.normal if model.normal @ out >= 0 else -model.normal
    c = (topo.centroids[faces] * topo.areas[faces, None]).sum(axis=0) / topo.areas[faces].sum()
    o = c - ((c - model.point) @ n) * n
    e1, e2 = orthonormal_frame(n)
    fg = FaceGeometry("plane", o, e1, e2, n, primitive=k)
    return _with_bound(fg, topo, faces)


def _cylinder_face(model: Cylinder, k: int, topo: MeshTopology, faces: np.ndarray) -> FaceGeometry:
    axis = model.direction
    verts = np.unique(topo.faces[faces].reshape(-1))
    _, _, radial = model.radial(topo.vertices[verts])
    convex = float(np.einsum("ij,ij->", model.radial(topo.centroids[faces])[2] * topo.areas[faces, None], topo.normals[faces])) >= 0
    b1, _ = orthonormal_frame(axis)
    b2 = np.cross(axis, b1)
    ang = np.sort(np.mod(np.arctan2(radial @ b2, radial @ b1), 2 * np.pi))
    gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))
    i = int(np.argmax(gaps))
    seam = ang[i] + 0.5 * gaps[i]  # the middle of the largest gap becomes u = 0
    e1 = np.cos(seam) * b1 + np.sin(seam) * b2
    e2 = np.cross(axis, e1)
    if not convex:
        e2 = -e2
    fg = FaceGeometry("cylinder", model.point.copy(), e1, e2, axis.copy(), primitive=k, radius=model.radius, direct=convex)
    return _with_bound(fg, topo, faces)


def _with_bound(fg: FaceGeometry, topo: MeshTopology, faces: np.ndarray) -> FaceGeometry:
    b = float(fg.deviation(_face_samples(topo, faces)).max())
    return FaceGeometry(fg.kind, fg.origin, fg.e1, fg.e2, fg.normal, fg.primitive, fg.radius, fg.direct, fg.field, b)


def _bspline_face(
    topo: MeshTopology,
    faces: np.ndarray,
    boundary: np.ndarray,
    config: BRepConfig,
    frame: FaceGeometry | None = None,
    lawson: int = 3,
) -> FaceGeometry:
    """Height-field B-spline of a free-form patch.

    Data: the 7 barycentric samples of every triangle (area weights, so the
    fit is to the mesh surface, not only its vertices) and the border-curve
    samples ``boundary`` (weight ``boundary_weight`` each, relative to the mean
    data weight). For each pole grid of ``surface_grids`` (aspect ratio of the
    patch), a least-squares fit, then ``lawson`` Lawson iterations (weights
    times |residual|: towards the minimax fit, i.e. the smallest largest
    deviation). The first grid whose two-sided bound is within
    ``accept_fraction * tolerance`` is kept, else the best one. Grids with
    more poles than half the patch's data (vertices, faces, a quarter of the
    border samples) are not tried: with one pole per datum, small patches
    over rounded creases met their bound (a 25,000-point bracket: 104 instead
    of 252 of 1,983 patches over) but bulged between the samples (a noisy
    filleted box: B-Rep -> mesh 0.045 -> 0.087 mm). The first version also
    stopped when a grid lowered the bound by less than 5 %; on a 25,000-point
    knob that left 86 of 1,058 patches over the tolerance at 4 x 4 or 5 x 5
    poles, where 8 x 8 to 12 x 12 met it (13 left over without the rule, fit
    24 -> 29 s).
    """
    fr = frame if frame is not None else _frame_face(topo, faces)
    c, e1, e2, n = fr.origin, fr.e1, fr.e2, fr.normal
    tri = topo.vertices[topo.faces[faces]]
    samples = np.einsum("sj,kjd->ksd", BARYCENTRIC, tri).reshape(-1, 3) - c
    aw = np.repeat(topo.areas[faces], 7)
    aw = aw / aw.mean()
    qb = boundary - c
    su, sv, sh = samples @ e1, samples @ e2, samples @ n
    bu, bv, bh = qb @ e1, qb @ e2, qb @ n
    u = np.concatenate([su, bu])
    v = np.concatenate([sv, bv])
    h = np.concatenate([sh, bh])
    wb = np.full(len(qb), config.boundary_weight)
    du, dv = u.max() - u.min(), v.max() - v.min()
    mu, mv = 0.05 * du + 0.05, 0.05 * dv + 0.05
    box = (u.min() - mu, u.max() + mu, v.min() - mv, v.max() + mv)
    limit = config.accept_fraction * config.tolerance
    n_info = len(np.unique(topo.faces[faces])) + len(faces) + len(qb) // 4
    best: tuple[float, HeightField] | None = None
    long_u = du >= dv
    ratio = min(du, dv) / max(du, dv, 1e-12)
    p_min = config.degree_cap + 1
    ns = len(su)
    for g in config.surface_grids:
        g_short = max(min(p_min, g), int(round(g * ratio)))
        nu, nv = (g, g_short) if long_u else (g_short, g)
        if nu * nv > max(n_info // 2, p_min * p_min) and best is not None:
            break
        a, ku, kv, pu, pv = height_field_design(u, v, box, nu, nv, config.degree_cap)
        bend = _bending(nu, nv, greville(ku, pu, nu), greville(kv, pv, nv))
        w = np.concatenate([aw, wb])
        sol = solve_height_field(a, h, w, bend, config.surface_smoothing)
        for _ in range(lawson):
            r = np.abs(h[:ns] - a[:ns] @ sol)
            rmax = float(r.max())
            if rmax <= 0:
                break
            wd = w[:ns] * (0.1 + r / rmax)
            w = np.concatenate([wd * (aw.sum() / wd.sum()), wb])
            sol = solve_height_field(a, h, w, bend, config.surface_smoothing)
        bound = float(np.abs(h - a @ sol).max())
        if best is None or bound < best[0]:
            best = (bound, HeightField(sol.reshape(nu, nv), ku, kv, pu, pv))
        if bound <= limit:
            break
    assert best is not None
    return FaceGeometry("bspline", c, e1, e2, n, -1, field=best[1], bound=best[0])


def _curve_samples(cf: CurveFit, length: float, step: float = 0.5) -> np.ndarray:
    m = int(max(8, min(200, np.ceil(length / step))))
    return cf(np.linspace(0.0, 1.0, m + 1))


def _frame_face(topo: MeshTopology, faces: np.ndarray) -> FaceGeometry:
    """A free-form patch's frame (fitted later): area-weighted mean normal, data centroid."""
    n = _outward(topo, faces)
    e1, e2 = orthonormal_frame(n)
    verts = np.unique(topo.faces[faces].reshape(-1))
    c = np.vstack([topo.vertices[verts], topo.centroids[faces]]).mean(axis=0)
    return FaceGeometry("bspline", c, e1, e2, n, -1)


def fit_geometry(
    topo: MeshTopology,
    seg: Segmentation,
    config: BRepConfig,
    max_repairs: int = 4,
    edge_levels: dict[int, int] | None = None,
    cache: dict[bytes, FaceGeometry] | None = None,
) -> Geometry:
    """Corners, border curves and patch surfaces (module docstring, steps 1-4).

    ``cache`` : free-form surface fits by their exact inputs (the patch's faces and its
    border samples), kept by the caller between refinement rounds: a patch that a
    round did not touch is not fitted again (the result is the same to the bit).

    Border curves that cross another border of a face they bound (in that
    face's parameter plane) are replaced by their chain's polyline (degree 1),
    which cannot cross another chain. ``edge_levels`` : border id -> starting
    escalation level of :func:`_fit_border` (1 tight, 2 the chain), for
    borders that missed the tolerance in an earlier round.
    """
    vn = _vertex_normals(topo)
    adjacency = vertex_neighbours(topo)
    cpts = _corner_points(topo, seg, vn, adjacency, CORNER_MOVE * config.tolerance)
    cidx = {int(c): i for i, c in enumerate(seg.corners)}
    faces_of = seg.patch_faces()
    frames: list[FaceGeometry] = []
    for p in range(seg.n_patches):
        k = int(seg.patch_primitive[p])
        if k < 0:
            frames.append(_frame_face(topo, faces_of[p]))
        elif isinstance(seg.primitives[k], Plane):
            frames.append(_plane_face(seg.primitives[k], k, topo, faces_of[p]))  # type: ignore[arg-type]
        else:
            frames.append(_cylinder_face(seg.primitives[k], k, topo, faces_of[p]))  # type: ignore[arg-type]
    chains: list[np.ndarray] = []
    models_of: list[list[Plane | Cylinder]] = []
    tris: list[ChainNeighbourhood | None] = []
    for bd in seg.borders:
        vid = bd.vertices
        models: list[Plane | Cylinder] = []
        for side in sorted({int(seg.patch_primitive[bd.left]), int(seg.patch_primitive[bd.right])} - {-1}):
            models.append(seg.primitives[side])
        pts = topo.vertices[vid].copy()
        if len(pts) > 2:
            pts[1:-1] = _project(pts[1:-1], models)
        pts[0], pts[-1] = cpts[cidx[int(vid[0])]], cpts[cidx[int(vid[-1])]]
        chains.append(pts)
        models_of.append(models)
        tris.append(None if models else chain_neighbourhood(topo, vid, vn, adjacency))
    level = np.zeros(len(seg.borders), dtype=np.int64)
    for b, lv in (edge_levels or {}).items():
        level[b] = lv
    fits = [_fit_border(chains[i], models_of[i], tris[i], config, int(level[i])) for i in range(len(seg.borders))]
    free = np.array([len(mo) < 2 for mo in models_of])
    cnorm = vn[seg.corners]
    tangents = _corner_tangents(seg, chains, [c for c, _ in fits], free, cnorm, cidx)
    for b, tan in tangents.items():
        for end in (0, 1):  # into the tangent plane of the border's own surface
            d = tan[end]
            if d is None:
                continue
            x = chains[b][0 if end == 0 else -1]
            if models_of[b]:
                nrm = models_of[b][0].normal_at(x[None])[0]
            else:
                loc = tris[b]
                assert loc is not None
                nrm = loc.normal_at(x[None])[0]
            d = d - (d @ nrm) * nrm
            tan[end] = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else None
        if level[b] < 2:
            cand = _fit_border(chains[b], models_of[b], tris[b], config, int(level[b]), (tan[0], tan[1]))
            # a tangent that makes the curve leave its surface is not worth it:
            # the crossing check below catches what the free curve gets wrong
            if cand[1] <= max(_curve_limit(models_of[b], config, int(level[b])), 1.5 * fits[b][1]):
                fits[b] = cand
    for _ in range(max_repairs):
        bad = wire_crossings(seg, frames, [c for c, _ in fits])
        if not bad:
            break
        touched = set()
        for a, b in bad:
            for e in (a, b):
                if level[e] < 2:
                    touched.add(e)
        if not touched:
            break
        for e in touched:
            level[e] = 2
            fits[e] = _fit_border(chains[e], models_of[e], tris[e], config, 2)
    lengths = [float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in chains]
    curves = [cf for cf, _ in fits]
    out = _fit_surfaces(topo, seg, frames, faces_of, curves, lengths, config, cache)
    # consistency pass: a border between two free-form patches moves to the
    # middle of its two surfaces (keeping its end tangents), then the
    # surfaces are refitted to it; this halves the curve/surface gaps
    moved = False
    for b, bd in enumerate(seg.borders):
        if models_of[b] or level[b] > 0 or len(curves[b].poles) < 2:
            continue
        cf = curves[b]
        n = len(cf.poles)
        k = max(16, 4 * n)
        s = np.linspace(0.0, 1.0, k + 1)
        x = cf(s)
        mid = 0.5 * (out[bd.left].project(x) + out[bd.right].project(x))
        mid[0], mid[-1] = x[0], x[-1]
        tan = None
        if n >= 4:
            t0, t1 = cf.poles[1] - cf.poles[0], cf.poles[-1] - cf.poles[-2]
            tan = (t0 / np.linalg.norm(t0), t1 / np.linalg.norm(t1))
        new = fit_curve(mid, s, n, cf.degree if n > 2 else 1, tangents=tan)
        if tan is not None and not _tangents_ok(new, tan):
            continue
        curves[b] = new
        moved = True
    if moved and wire_crossings(seg, frames, curves):
        curves = [cf for cf, _ in fits]  # keep the crossing-free set
        moved = False
    if moved:
        out = _fit_surfaces(topo, seg, frames, faces_of, curves, lengths, config, cache)
    edges = [
        EdgeGeometry(cf, cidx[int(bd.vertices[0])], cidx[int(bd.vertices[-1])], res)
        for cf, (_, res), bd in zip(curves, fits, seg.borders)
    ]
    n_faces = np.bincount(seg.labels, minlength=seg.n_patches)
    conflicts = sorted(
        {
            min(bd.left, bd.right, key=lambda q: n_faces[q])
            for b, bd in enumerate(seg.borders)
            if len(models_of[b]) == 2 and fits[b][1] > 0.5 * config.tolerance
        }
    )
    return Geometry(cpts, cidx, tuple(edges), tuple(out), tuple(int(q) for q in conflicts))


def _fit_surfaces(
    topo: MeshTopology,
    seg: Segmentation,
    frames: list[FaceGeometry],
    faces_of: list[np.ndarray],
    curves: list[CurveFit],
    lengths: list[float],
    config: BRepConfig,
    cache: dict[bytes, FaceGeometry] | None = None,
) -> list[FaceGeometry]:
    out: list[FaceGeometry] = []
    for p in range(seg.n_patches):
        if frames[p].kind != "bspline":
            out.append(frames[p])
            continue
        bnd = np.vstack([_curve_samples(curves[b], lengths[b]) for b, _ in seg.loops[p]])
        faces = np.asarray(faces_of[p], dtype=np.int64)
        key = hashlib.sha1(faces.tobytes() + np.ascontiguousarray(bnd).tobytes()).digest()
        if cache is not None and key in cache:
            out.append(cache[key])
            continue
        fg = _bspline_face(topo, faces, bnd, config, frames[p])
        if cache is not None:
            cache[key] = fg
        out.append(fg)
    return out


# ---------------------------------------------------------------- assembly
