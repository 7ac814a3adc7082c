"""Planes, cylinders and circles in point clouds with normals: RANSAC and least squares.

One implementation shared by the B-Rep fitting stage (``paramcad.brep``: exact
analytic faces) and the semantics stage (holes, bosses, flat faces). Pure
numpy/scipy; every length is in mm, every angle argument in degrees.

Models (frozen dataclasses)::

    Plane     normal . x = offset          (normal unit)
    Cylinder  |(x - point) x direction| = radius   (direction unit)
    Circle    centre, axis (unit normal of its plane), radius

Detection (:func:`detect_primitives`, after Schnabel, Wahl & Klein 2007,
"Efficient RANSAC for point-cloud shape detection"):

1. Hypotheses, many at once. A plane from one point and its normal; a
   cylinder from two points with normals, the second drawn within a random
   distance of the first (log-uniform between the neighbour spacing and a
   quarter of the diagonal: local sampling, so both likely lie on one
   surface, at any point density): axis ``a = n1 x n2``, centre where the
   normal lines meet in the plane perpendicular to ``a``.
2. Score, vectorised over hypotheses x points: the weight of the points within
   ``distance_threshold`` of the surface whose normal is within
   ``angle_threshold_deg`` of the surface normal (sign ignored).
3. The best few hypotheses are refined by least squares on their inliers
   (re-classified twice) and reduced to their largest connected part by the
   optional ``component`` callback (e.g. mesh connectivity).
4. Acceptance test of the inlier set (:func:`_consistent`): a band cut
   through a surface that bends away from the model (a plane on a dome, a
   cylinder on a torus, a plane across two parallel faces closer than the
   band) spreads the residuals over the band and turns the normals
   systematically across the inliers; the right model leaves noise. A
   hypothesis that fails is refitted with the band halved (up to ``bands``
   widths: parallel faces and the two sides of a thin wall separate), then
   dropped. The best accepted one is kept if its support reaches ``min_support``.
5. Its points are removed and 1-4 repeat until ``max_failures`` rounds in a
   row find nothing, or ``max_models`` models are found.

Least squares: planes by weighted PCA; circles by the algebraic fit of Kasa
(1976) refined geometrically (Levenberg-Marquardt on the orthogonal distance);
cylinders by the axis from the normals (the axis is perpendicular to every
normal: smallest eigenvector of sum w n n^T), a circle fit in the plane
perpendicular to it, then a geometric refinement of all five parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Literal, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError

__all__ = [
    "Plane",
    "Cylinder",
    "Circle",
    "Detection",
    "fit_plane",
    "fit_circle_2d",
    "fit_circle",
    "fit_cylinder",
    "refine_plane",
    "refine_cylinder",
    "detect_primitives",
    "ransac_planes",
    "ransac_cylinders",
    "orthonormal_frame",
    "estimate_normals",
    "direction_clusters",
]

Kind = Literal["plane", "cylinder"]


# --------------------------------------------------------------------- models


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise the zero or non-finite vector {v!r}")
    return v / n


def orthonormal_frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (e1, e2) with (e1, e2, direction) right-handed orthonormal.

    direction : (3,) float, unit. e1 is the normalised cross product of the
    coordinate axis least aligned with ``direction`` and ``direction``, so the
    frame is a deterministic function of ``direction``.
    """
    # scalar arithmetic: np.cross on two 3-vectors costs ~50 us of axis handling, and a
    # 2,048-point B-Rep fit builds ~110,000 frames (24 of its 430 s in np.cross)
    d = _unit(direction)
    x, y, z = float(d[0]), float(d[1]), float(d[2])
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax <= ay and ax <= az:      # helper e_x (the first least-aligned axis, as np.argmin)
        c = (0.0, -z, y)
    elif ay <= az:                 # helper e_y
        c = (z, 0.0, -x)
    else:                          # helper e_z
        c = (-y, x, 0.0)
    nc = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    e1 = np.array([c[0] / nc, c[1] / nc, c[2] / nc])
    e2 = np.array([y * e1[2] - z * e1[1], z * e1[0] - x * e1[2], x * e1[1] - y * e1[0]])
    return e1, e2


@dataclass(frozen=True)
class Plane:
    """The plane ``normal . x = offset``; normal (3,) unit, offset mm."""

    normal: np.ndarray
    offset: float

    @property
    def point(self) -> np.ndarray:
        """(3,) float, mm: the point of the plane closest to the origin."""
        return self.normal * self.offset

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) float, mm: positive on the side the normal points to."""
        return np.asarray(points, dtype=np.float64) @ self.normal - self.offset

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float, mm: orthogonal projection onto the plane."""
        p = np.asarray(points, dtype=np.float64)
        return p - np.outer(self.signed_distance(p), self.normal)

    def normal_at(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float: the unit normal at (the projection of) each point."""
        return np.broadcast_to(self.normal, np.shape(points)).copy()


@dataclass(frozen=True)
class Cylinder:
    """Points at ``radius`` from the line ``point + t direction``.

    point : (3,) float, mm, on the axis; direction : (3,) unit; radius : mm.
    """

    point: np.ndarray
    direction: np.ndarray
    radius: float

    def radial(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Axial coordinate t (n,), distance to the axis rho (n,), unit radial vectors (n, 3)."""
        v = np.asarray(points, dtype=np.float64) - self.point
        t = v @ self.direction
        perp = v - np.outer(t, self.direction)
        rho = np.linalg.norm(perp, axis=1)
        safe = np.where(rho > 0, rho, 1.0)
        return t, rho, perp / safe[:, None]

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) float, mm: distance to the axis minus the radius (positive outside)."""
        _, rho, _ = self.radial(points)
        return rho - self.radius

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float, mm: orthogonal projection onto the cylinder (points on the axis stay)."""
        t, rho, radial = self.radial(points)
        return self.point + np.outer(t, self.direction) + radial * self.radius

    def normal_at(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) float: unit outward (away from the axis) normal at each point."""
        return self.radial(points)[2]


@dataclass(frozen=True)
class Circle:
    """A circle: centre (3,) mm, axis (3,) unit normal of its plane, radius mm, rms residual mm."""

    centre: np.ndarray
    axis: np.ndarray
    radius: float
    rms: float = 0.0


@dataclass(frozen=True)
class Detection:
    """One detected primitive.

    kind : "plane" or "cylinder"; model : Plane or Cylinder (refined by least
    squares on the inliers); inliers : (k,) int, indices into the input points,
    sorted; support : total weight of the inliers; rms : RMS distance of the
    inliers to the model, mm.
    """

    kind: Kind
    model: Plane | Cylinder
    inliers: np.ndarray = field(repr=False)
    support: float
    rms: float


# ------------------------------------------------------------------ checking


def _check_points(points: object, name: str = "points") -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PointCloudError(f"{name}: expected shape (n, 3), got {arr.shape}")
    if len(arr) == 0:
        raise PointCloudError(f"{name}: empty")
    if not np.isfinite(arr).all():
        raise PointCloudError(f"{name}: {int((~np.isfinite(arr)).any(axis=1).sum())} rows are not finite")
    return arr


def _check_weights(weights: object, n: int) -> np.ndarray:
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (n,):
        raise PointCloudError(f"weights: expected shape ({n},), got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise PointCloudError("weights: must be finite, >= 0 and not all 0")
    return w


def _check_normals(normals: object, n: int) -> np.ndarray:
    nrm = _check_points(normals, "normals")
    if len(nrm) != n:
        raise PointCloudError(f"normals: expected {n} rows (one per point), got {len(nrm)}")
    length = np.linalg.norm(nrm, axis=1)
    if (length < 1e-12).any():
        raise PointCloudError(f"normals: {int((length < 1e-12).sum())} normals have zero length")
    return nrm / length[:, None]


# ------------------------------------------------------------- least squares


def fit_plane(points: object, weights: object = None, normals: object = None) -> Plane:
    """Weighted least-squares plane (PCA).

    points : (n, 3) float, mm, n >= 3; weights : (n,) float >= 0, optional;
    normals : (n, 3) float, optional: the plane normal is oriented to agree
    with their weighted mean (else its sign is arbitrary but deterministic).
    Minimises sum w_i (normal . p_i - offset)^2.
    """
    p = _check_points(points)
    if len(p) < 3:
        raise PointCloudError(f"points: a plane needs at least 3 points, got {len(p)}")
    w = _check_weights(weights, len(p))
    c = (w[:, None] * p).sum(axis=0) / w.sum()
    q = p - c
    cov = (w[:, None] * q).T @ q
    _, vec = np.linalg.eigh(cov)
    n = vec[:, 0]
    if normals is not None:
        ref = (w[:, None] * _check_normals(normals, len(p))).sum(axis=0)
    else:
        ref = np.ones(3)
    if n @ ref < 0:
        n = -n
    n = _unit(n)
    return Plane(normal=n, offset=float(n @ c))


def fit_circle_2d(xy: object, weights: object = None) -> tuple[np.ndarray, float, float]:
    """Geometric least-squares circle in the plane.

    xy : (n, 2) float, mm, n >= 3. Returns centre (2,), radius, rms residual (mm).
    1. Kasa's algebraic fit: x^2 + y^2 + D x + E y + F = 0, linear in D, E, F.
    2. Levenberg-Marquardt on r_i = |xy_i - c| - R (orthogonal distances).
    """
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 3 or not np.isfinite(a).all():
        raise PointCloudError(f"xy: expected at least 3 finite (n, 2) points, got shape {a.shape}")
    w = _check_weights(weights, len(a))
    sw = np.sqrt(w)
    mean = (w[:, None] * a).sum(axis=0) / w.sum()
    b = a - mean
    scale = float(np.sqrt((w * (b * b).sum(axis=1)).sum() / w.sum())) or 1.0
    b = b / scale
    m = np.column_stack([b, np.ones(len(b))]) * sw[:, None]
    rhs = -(b * b).sum(axis=1) * sw
    (d, e, f), *_ = np.linalg.lstsq(m, rhs, rcond=None)
    c0 = np.array([-d / 2, -e / 2])
    r0 = float(np.sqrt(max(c0 @ c0 - f, 1e-12)))

    def resid(x: np.ndarray) -> np.ndarray:
        return sw * (np.linalg.norm(b - x[:2], axis=1) - x[2])

    sol = least_squares(resid, np.array([c0[0], c0[1], r0]), method="lm", xtol=1e-12, ftol=1e-12)
    centre = mean + sol.x[:2] * scale
    radius = abs(float(sol.x[2])) * scale
    res = np.linalg.norm(a - centre, axis=1) - radius
    rms = float(np.sqrt((w * res * res).sum() / w.sum()))
    return centre, radius, rms


def fit_circle(points: object, weights: object = None, axis: object = None) -> Circle:
    """Circle through 3D points, e.g. the rim of a hole.

    points : (n, 3) float, mm, n >= 3; axis : (3,) optional known normal of the
    circle's plane (else the least-squares plane's normal). The points are
    projected onto that plane and fitted by :func:`fit_circle_2d`; the centre
    lies in the plane through the weighted centroid. rms includes the
    out-of-plane residual.
    """
    p = _check_points(points)
    w = _check_weights(weights, len(p))
    n = fit_plane(p, w).normal if axis is None else _unit(np.asarray(axis, dtype=np.float64))
    c = (w[:, None] * p).sum(axis=0) / w.sum()
    e1, e2 = orthonormal_frame(n)
    q = p - c
    xy = np.column_stack([q @ e1, q @ e2])
    centre2, radius, _ = fit_circle_2d(xy, w)
    centre = c + centre2[0] * e1 + centre2[1] * e2
    dz = q @ n
    dr = np.linalg.norm(xy - centre2, axis=1) - radius
    rms = float(np.sqrt((w * (dz * dz + dr * dr)).sum() / w.sum()))
    return Circle(centre=centre, axis=n, radius=radius, rms=rms)


def _axis_from_normals(normals: np.ndarray, w: np.ndarray) -> np.ndarray:
    m = (w[:, None] * normals).T @ normals
    _, vec = np.linalg.eigh(m)
    return _unit(vec[:, 0])


def fit_cylinder(
    points: object,
    normals: object = None,
    weights: object = None,
    initial: Cylinder | None = None,
) -> Cylinder:
    """Geometric least-squares cylinder.

    points : (n, 3) float, mm, n >= 5; normals : (n, 3), optional, used for
    the initial axis (needed unless ``initial`` is given); weights : (n,).
    1. Axis a: ``initial.direction`` or the smallest eigenvector of
       sum w n n^T (every normal of a cylinder is perpendicular to its axis).
    2. Circle fit (:func:`fit_circle_2d`) of the points projected on the plane
       perpendicular to a: axis point and radius.
    3. Levenberg-Marquardt on r_i = |(p_i - c) x a| - R over the axis
       direction (2 angles), the axis point (2 offsets) and R.
    The returned axis point is the one closest to the weighted centroid;
    the direction's sign is that of the initial axis (or its largest
    component positive).
    """
    p = _check_points(points)
    if len(p) < 5:
        raise PointCloudError(f"points: a cylinder needs at least 5 points, got {len(p)}")
    w = _check_weights(weights, len(p))
    if initial is not None:
        a0 = _unit(initial.direction)
    elif normals is not None:
        a0 = _axis_from_normals(_check_normals(normals, len(p)), w)
        if a0[int(np.argmax(np.abs(a0)))] < 0:
            a0 = -a0
    else:
        raise PointCloudError("fit_cylinder: give normals or an initial cylinder (the axis is not found from points alone)")
    centroid = (w[:, None] * p).sum(axis=0) / w.sum()
    e1, e2 = orthonormal_frame(a0)
    q = p - centroid
    c2, r0, _ = fit_circle_2d(np.column_stack([q @ e1, q @ e2]), w)
    sw = np.sqrt(w)
    scale = max(r0, 1e-9)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        a = a0 + x[0] * e1 + x[1] * e2
        a = a / np.linalg.norm(a)
        c = centroid + (x[2] * e1 + x[3] * e2) * scale
        return a, c, x[4] * scale

    def resid(x: np.ndarray) -> np.ndarray:
        a, c, r = unpack(x)
        v = p - c
        perp = v - np.outer(v @ a, a)
        return sw * (np.linalg.norm(perp, axis=1) - r) / scale

    def jac(x: np.ndarray) -> np.ndarray:
        # r_i = |perp_i| - R, perp = v - (v.a) a, u = perp / |perp|:
        # d/dc = -u (u is perpendicular to a), d/da = -(v.a) u, d/dR = -1
        raw = a0 + x[0] * e1 + x[1] * e2
        nr = np.linalg.norm(raw)
        a = raw / nr
        c = centroid + (x[2] * e1 + x[3] * e2) * scale
        v = p - c
        t = v @ a
        perp = v - np.outer(t, a)
        rho = np.maximum(np.linalg.norm(perp, axis=1), 1e-300)
        u = perp / rho[:, None]
        da1 = (e1 - a * (a @ e1)) / nr
        da2 = (e2 - a * (a @ e2)) / nr
        j = np.empty((len(p), 5))
        j[:, 0] = -t * (u @ da1)
        j[:, 1] = -t * (u @ da2)
        j[:, 2] = -(u @ e1) * scale
        j[:, 3] = -(u @ e2) * scale
        j[:, 4] = -scale
        return j * (sw / scale)[:, None]

    x0 = np.array([0.0, 0.0, c2[0] / scale, c2[1] / scale, r0 / scale])
    sol = least_squares(resid, x0, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, max_nfev=400)
    a, c, r = unpack(sol.x)
    if a @ a0 < 0:
        a = -a
    c = c + ((centroid - c) @ a) * a  # axis point nearest the centroid
    return Cylinder(point=c, direction=a, radius=abs(float(r)))


def refine_plane(model: Plane, points: np.ndarray, weights: np.ndarray | None = None) -> Plane:
    """Least-squares plane on ``points`` with the normal's sign of ``model``."""
    pl = fit_plane(points, weights)
    return pl if pl.normal @ model.normal >= 0 else Plane(-pl.normal, -pl.offset)


def refine_cylinder(
    model: Cylinder, points: np.ndarray, weights: np.ndarray | None = None
) -> Cylinder:
    """Least-squares cylinder on ``points`` started from ``model``."""
    return fit_cylinder(points, weights=weights, initial=model)


# -------------------------------------------------------------------- RANSAC


@dataclass(frozen=True)
class _Hyp:
    kind: Kind
    a: np.ndarray  # plane normals (h, 3) or cylinder axes
    b: np.ndarray  # plane offsets (h,) or cylinder axis points (h, 3)
    r: np.ndarray  # cylinder radii (h,), empty for planes


def _plane_hypotheses(p: np.ndarray, n: np.ndarray, seeds: np.ndarray) -> _Hyp:
    a = n[seeds]
    return _Hyp("plane", a, np.einsum("ij,ij->i", a, p[seeds]), np.empty(0))


def _cylinder_hypotheses(
    p: np.ndarray,
    n: np.ndarray,
    seeds: np.ndarray,
    partners: np.ndarray,
    min_sin: float,
    radius_range: tuple[float, float],
) -> _Hyp:
    """Cylinders through pairs (seed, partner) tangent to both normals."""
    n1, n2 = n[seeds], n[partners]
    axis = np.cross(n1, n2)
    s = np.linalg.norm(axis, axis=1)
    ok = s > min_sin
    axis, n1, n2 = axis[ok] / s[ok, None], n1[ok], n2[ok]
    p1, p2 = p[seeds[ok]], p[partners[ok]]
    # project onto the plane perpendicular to the axis: lines p1 + s n1, p2 + t n2
    def perp(v: np.ndarray) -> np.ndarray:
        return v - np.einsum("ij,ij->i", v, axis)[:, None] * axis

    m1, m2 = perp(n1), perp(n2)
    d = perp(p2 - p1)
    # solve s m1 - t m2 = d in least squares (2 unknowns, 3 equations)
    a11 = np.einsum("ij,ij->i", m1, m1)
    a12 = -np.einsum("ij,ij->i", m1, m2)
    a22 = np.einsum("ij,ij->i", m2, m2)
    b1 = np.einsum("ij,ij->i", m1, d)
    b2 = -np.einsum("ij,ij->i", m2, d)
    det = a11 * a22 - a12 * a12
    good = np.abs(det) > 1e-12
    det = np.where(good, det, 1.0)
    sp = (a22 * b1 - a12 * b2) / det
    tp = (a11 * b2 - a12 * b1) / det
    c1 = p1 + sp[:, None] * m1
    c2 = p2 + tp[:, None] * m2
    centre = 0.5 * (c1 + c2)
    r1 = np.linalg.norm(perp(p1 - centre), axis=1)
    r2 = np.linalg.norm(perp(p2 - centre), axis=1)
    r = 0.5 * (r1 + r2)
    keep = good & (r >= radius_range[0]) & (r <= radius_range[1]) & (np.abs(r1 - r2) <= 0.05 * r + 1e-9)
    return _Hyp("cylinder", axis[keep], centre[keep], r[keep])


def _partners(
    tree: cKDTree,
    p: np.ndarray,
    seeds: np.ndarray,
    alive: np.ndarray,
    scale: tuple[float, float],
    rng: np.random.Generator,
) -> np.ndarray:
    """A random alive partner of each seed (global indices, -1: none) within a random distance.

    The distance bound of each seed is log-uniform in ``scale`` (mm): two
    normals of a cylinder of radius r differ by d / r rad at distance d, so
    the pair defines the axis only when d is a sizeable share of r, and the
    pair lies on one surface only when d is below the surface's size. A fixed
    number of nearest neighbours would tie d to the point density (denser
    clouds: closer partners, nearly parallel normals, no hypothesis).
    """
    radii = np.exp(rng.uniform(np.log(scale[0]), np.log(scale[1]), size=len(seeds)))
    out = np.full(len(seeds), -1, dtype=np.intp)
    for i, (s, nb) in enumerate(zip(seeds, tree.query_ball_point(p[seeds], radii))):
        nb = np.asarray(nb, dtype=np.intp)
        nb = nb[alive[nb] & (nb != s)]
        if len(nb):
            out[i] = nb[rng.integers(len(nb))]
    return out


def _classify(
    hyp: _Hyp, p: np.ndarray, n: np.ndarray, dist_thr: float, cos_thr: float
) -> tuple[np.ndarray, np.ndarray]:
    """Inlier mask (h, m) and absolute distances (h, m) of points to every hypothesis.

    Cylinders without (h, m, 3) temporaries: with v = p - c, t = v . a,
    rho^2 = |v|^2 - t^2 and (v - t a) . n = v . n - t (a . n), all from matrix
    products of the points with the hypotheses.
    """
    if hyp.kind == "plane":
        dist = np.abs(hyp.a @ p.T - hyp.b[:, None])
        cos = np.abs(hyp.a @ n.T)
    else:
        c, a = hyp.b, hyp.a
        t = a @ p.T - np.einsum("ij,ij->i", c, a)[:, None]
        vv = np.einsum("ij,ij->i", p, p)[None, :] - 2.0 * (c @ p.T) + np.einsum("ij,ij->i", c, c)[:, None]
        rho = np.sqrt(np.maximum(vv - t * t, 0.0))
        dist = np.abs(rho - hyp.r[:, None])
        vn = np.einsum("ij,ij->i", p, n)[None, :] - c @ n.T
        cos = np.abs(vn - t * (a @ n.T)) / np.maximum(rho, 1e-300)
    return (dist <= dist_thr) & (cos >= cos_thr), dist


def _score(
    hyp: _Hyp, p: np.ndarray, n: np.ndarray, w: np.ndarray, dist_thr: float, cos_thr: float, block: int
) -> np.ndarray:
    """Inlier weight of every hypothesis, (h,), in blocks of hypotheses x points."""
    h = len(hyp.a)
    out = np.zeros(h)
    step = max(1, block // max(len(p), 1))
    for s in range(0, h, step):
        sub = _Hyp(hyp.kind, hyp.a[s : s + step], hyp.b[s : s + step], hyp.r[s : s + step] if len(hyp.r) else hyp.r)
        mask, _ = _classify(sub, p, n, dist_thr, cos_thr)
        out[s : s + step] = mask.astype(np.float64) @ w
    return out


def _model_of(hyp: _Hyp, i: int) -> Plane | Cylinder:
    if hyp.kind == "plane":
        return Plane(normal=hyp.a[i], offset=float(hyp.b[i]))
    return Cylinder(point=hyp.b[i], direction=hyp.a[i], radius=float(hyp.r[i]))


def _distances(model: Plane | Cylinder, p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Absolute distance (m,) and |cos| between point normal and surface normal (m,)."""
    if isinstance(model, Plane):
        return np.abs(model.signed_distance(p)), np.abs(n @ model.normal)
    d = model.signed_distance(p)
    return np.abs(d), np.abs(np.einsum("ij,ij->i", model.normal_at(p), n))


def _bending(model: Plane | Cylinder, p: np.ndarray, n: np.ndarray) -> tuple[float, float]:
    """How the point normals turn away from the model across the inliers.

    p, n : (k, 3) inlier points (mm) and unit normals (any sign). The normal
    deviations delta_i (tangent part of n_i, radians for small angles) are
    regressed on the surface coordinates u_i (plane: in-plane; cylinder: arc
    length and axial coordinate, mm): delta ~ c + J u. On the right model
    delta is noise and J ~ 0; on a region that bends away (a plane on a dome,
    a cylinder on a torus or on the dome beside it) J is the missing
    curvature (1/mm). Returns (B, S): the RMS angle that J explains over the
    inliers, and the RMS angle left unexplained (noise), both radians.
    """
    if isinstance(model, Plane):
        e1, e2 = orthonormal_frame(model.normal)
        m = np.broadcast_to(model.normal, p.shape)
        q = p - p.mean(axis=0)
        u = np.column_stack([q @ e1, q @ e2])
        t1, t2 = np.broadcast_to(e1, p.shape), np.broadcast_to(e2, p.shape)
    else:
        t, _, m = model.radial(p)
        a = model.direction
        e1, e2 = orthonormal_frame(a)
        ang = np.arctan2(m @ e2, m @ e1)
        ref = np.arctan2(np.sin(ang).mean(), np.cos(ang).mean())
        u = np.column_stack([np.angle(np.exp(1j * (ang - ref))) * model.radius, t - t.mean()])
        t1, t2 = np.cross(a, m), np.broadcast_to(a, p.shape)
    s = np.sign(np.einsum("ij,ij->i", n, m))
    s[s == 0] = 1.0
    d = np.column_stack([np.einsum("ij,ij->i", n, t1), np.einsum("ij,ij->i", n, t2)]) * s[:, None]
    if len(p) < 4:
        return 0.0, float(np.sqrt((d * d).sum(axis=1).mean()))
    x = np.column_stack([u - u.mean(axis=0), np.ones(len(u))])
    coef, *_ = np.linalg.lstsq(x, d, rcond=None)
    pred = x[:, :2] @ coef[:2]
    res = d - x @ coef
    return float(np.sqrt((pred * pred).sum(axis=1).mean())), float(np.sqrt((res * res).sum(axis=1).mean()))


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][min(int(np.searchsorted(cw, 0.5 * cw[-1])), len(x) - 1)])


def _fit_band(
    model: Plane | Cylinder,
    pa: np.ndarray,
    na: np.ndarray,
    wa: np.ndarray,
    idx: np.ndarray,
    band: float,
    cos_thr: float,
    component: Callable[[np.ndarray], np.ndarray] | None,
) -> tuple[Plane | Cylinder, np.ndarray]:
    """Refine a hypothesis on its inliers within ``band`` mm (twice), then its final inliers.

    pa, na, wa : the points still unassigned, idx their global indices.
    Returns the model and the inliers' global indices (sorted, after ``component``).
    """
    for _ in range(2):  # refine - reclassify
        d, c = _distances(model, pa, na)
        inl = np.flatnonzero((d <= band) & (c >= cos_thr))
        if len(inl) < 3:
            break
        model = _refit(model, pa[inl], na[inl], wa[inl])
    d, c = _distances(model, pa, na)
    glob = idx[np.flatnonzero((d <= band) & (c >= cos_thr))]
    if component is not None and len(glob):
        glob = np.unique(np.asarray(component(glob), dtype=np.intp))
    return model, glob


def _consistent(
    model: Plane | Cylinder,
    p: np.ndarray,
    n: np.ndarray,
    w: np.ndarray,
    dist: np.ndarray,
    band: float,
    angle: float,
    max_residual: float,
    max_bending: float,
) -> bool:
    """Is the model the surface of its inliers, or a band cut through another surface?

    p, n, w : (k, ...) inlier points (mm), normals, weights; dist (k,) their
    distances to the model (mm); band : the inlier distance (mm); angle : the
    inlier angle (rad).
    1. Residuals: a band through a surface that bends away from the model
       spreads the distances over [0, band] (median about band / 2); on the
       right model they are noise, and with the usual choice band >= 2.7 sigma
       the median |residual| (0.674 sigma) is at most band / 4. Accept only a
       weighted median <= ``max_residual`` x band.
    2. Bending (:func:`_bending`): the normals may not turn across the inliers
       by more than ``max_bending`` x angle (RMS) unless that is below the
       normals' own scatter about the fitted trend.
    """
    if len(dist) == 0 or _weighted_median(dist, w) > max_residual * band:
        return False
    bend, scatter = _bending(model, p, n)
    return bool(bend <= max(max_bending * angle, scatter))


def _refit(model: Plane | Cylinder, p: np.ndarray, n: np.ndarray, w: np.ndarray) -> Plane | Cylinder:
    if isinstance(model, Plane):
        return refine_plane(model, p, w) if len(p) >= 3 else model
    if len(p) < 6:
        return model
    try:
        return refine_cylinder(model, p, w)
    except (PointCloudError, ValueError, np.linalg.LinAlgError):
        return model


def detect_primitives(
    points: object,
    normals: object,
    *,
    weights: object = None,
    kinds: Sequence[Kind] = ("plane", "cylinder"),
    distance_threshold: float,
    angle_threshold_deg: float = 10.0,
    min_support: float,
    max_models: int = 64,
    hypotheses: int = 96,
    neighbours: int = 24,
    radius_range: tuple[float, float] = (0.0, np.inf),
    component: Callable[[np.ndarray], np.ndarray] | None = None,
    accept: Callable[[Plane | Cylinder, np.ndarray], bool] | None = None,
    max_failures: int = 4,
    candidates: int = 2,
    sample_by_weight: bool = False,
    score_sample: int = 4000,
    seed: int = 0,
    block: int = 4_000_000,
    max_median_residual: float = 0.2,
    max_bending: float = 0.25,
    bands: int = 3,
) -> list[Detection]:
    """Greedy RANSAC detection of planes and cylinders (see the module docstring).

    points : (m, 3) float, mm; normals : (m, 3) float (normalised here);
    weights : (m,) float >= 0 (e.g. face areas), default 1 per point.
    distance_threshold : mm, inlier band around the surface.
    angle_threshold_deg : largest angle between a point normal and the surface
        normal (sign ignored) for an inlier.
    min_support : least inlier weight (after ``component``) of a model.
    kinds : which models to look for; when both fit, the one with the larger
        support wins each round.
    hypotheses : hypotheses per kind per round; neighbours : the shortest
        partner distance of a cylinder seed is the median distance to the
        ``neighbours``-th nearest point.
    radius_range : (min, max) cylinder radius, mm.
    component : callable ``(inlier indices) -> kept indices``, optional: keeps
        the connected part of an inlier set (indices into ``points``).
    accept : callable ``(model, inlier indices) -> bool``, optional: a last
        say on a refined model (e.g. reject a cylinder band that is too short);
        a rejected model counts as a failed round.
    score_sample : hypotheses are scored on a random subset of at most this
        many of the remaining points (the few best are then refined and
        scored on all of them).
    sample_by_weight : draw seeds in proportion to ``weights`` (default:
        uniformly over the points still unassigned; on adaptive meshes the
        small curved regions then get more seeds).
    max_median_residual : the inliers' weighted median distance may be at
        most this share of the band (0.2: a band >= 3.4 sigma of the noise
        keeps the right model; a band through a bending surface has ~0.5).
    max_bending : RMS normal turn across the inliers (fitted linear trend)
        allowed, as a share of the angle threshold, unless below the
        normals' scatter about the trend.
    bands : band widths tried per hypothesis (distance_threshold, /2, /4 ...).
    Returns the detections in the order found; their inlier sets are
    disjoint. Deterministic for a given ``seed``.
    """
    p = _check_points(points)
    n = _check_normals(normals, len(p))
    w = _check_weights(weights, len(p))
    if not (np.isfinite(distance_threshold) and distance_threshold > 0):
        raise ValueError(f"distance_threshold must be a positive number of mm, got {distance_threshold!r}")
    if not (0 < angle_threshold_deg < 90):
        raise ValueError(f"angle_threshold_deg must lie in (0, 90), got {angle_threshold_deg!r}")
    if bands < 1 or not (max_median_residual > 0 and max_bending > 0):
        raise ValueError(f"bands must be >= 1 and the test shares > 0, got {bands!r}, "
                         f"{max_median_residual!r}, {max_bending!r}")
    bad = set(kinds) - {"plane", "cylinder"}
    if bad or not kinds:
        raise ValueError(f"kinds must be a non-empty subset of ('plane', 'cylinder'), got {tuple(kinds)!r}")
    angle = float(np.radians(angle_threshold_deg))
    cos_thr = float(np.cos(angle))
    min_sin = float(np.sin(np.radians(max(angle_threshold_deg, 2.0))))
    rng = np.random.default_rng(seed)
    alive = np.ones(len(p), dtype=bool)
    tree = cKDTree(p) if "cylinder" in kinds and len(p) > 1 else None
    if tree is not None:
        # partner distances: log-uniform between the `neighbours`-th neighbour
        # spacing and a quarter of the diagonal, whatever the point density
        k_nn = int(min(neighbours + 1, len(p)))
        probe = p[rng.choice(len(p), size=min(len(p), 512), replace=False)]
        near = float(np.median(tree.query(probe, k=k_nn)[0][:, -1]))
        far = 0.25 * float(np.linalg.norm(np.ptp(p, axis=0)))
        scale = (max(near, 1e-9), max(far, near, 1e-9))
    found: list[Detection] = []
    failures = 0
    while len(found) < max_models and failures < max_failures:
        idx = np.flatnonzero(alive)
        if len(idx) < 3 or w[idx].sum() < min_support:
            break
        pa, na, wa = p[idx], n[idx], w[idx]
        prob = wa / wa.sum() if sample_by_weight else None
        proposals: list[tuple[float, Plane | Cylinder]] = []
        for kind in kinds:
            seeds = rng.choice(len(idx), size=hypotheses, p=prob)
            if kind == "plane":
                hyp = _plane_hypotheses(pa, na, seeds)
            else:
                if tree is None:
                    continue
                part = _partners(tree, p, idx[seeds], alive, scale, rng)
                okp = part >= 0
                local = np.full(len(p), -1)
                local[idx] = np.arange(len(idx))
                hyp = _cylinder_hypotheses(pa, na, seeds[okp], local[part[okp]], min_sin, radius_range)
            if len(hyp.a) == 0:
                continue
            sub = rng.choice(len(idx), size=score_sample, replace=False) if len(idx) > score_sample else slice(None)
            sc = _score(hyp, pa[sub], na[sub], wa[sub], distance_threshold, cos_thr, block)
            for i in np.argsort(-sc)[:candidates]:
                proposals.append((float(sc[i]), _model_of(hyp, int(i))))
        best: tuple[float, Detection] | None = None
        for _, hyp0 in sorted(proposals, key=lambda t: -t[0]):
            for shrink in range(bands):  # the band halves while the inliers fail the residual test
                band = distance_threshold * 0.5**shrink
                model, glob = _fit_band(hyp0, pa, na, wa, idx, band, cos_thr, component)
                if isinstance(model, Cylinder) and not (radius_range[0] <= model.radius <= radius_range[1]):
                    break
                support = float(w[glob].sum())
                if support < min_support:
                    break
                dg = _distances(model, p[glob], n[glob])[0]
                if _consistent(model, p[glob], n[glob], w[glob], dg, band, angle, max_median_residual,
                               max_bending):
                    break
            else:
                continue
            if support < min_support or (best is not None and support <= best[0]):
                continue
            if isinstance(model, Cylinder) and not (radius_range[0] <= model.radius <= radius_range[1]):
                continue
            if accept is not None and not accept(model, glob):
                continue
            rms = float(np.sqrt((w[glob] * dg * dg).sum() / max(w[glob].sum(), 1e-300)))
            kind_s: Kind = "plane" if isinstance(model, Plane) else "cylinder"
            best = (support, Detection(kind_s, model, np.sort(glob), support, rms))
        if best is None:
            failures += 1
            continue
        failures = 0
        found.append(best[1])
        alive[best[1].inliers] = False
    return found


def ransac_planes(points: object, normals: object, **kwargs: object) -> list[Detection]:
    """:func:`detect_primitives` with ``kinds=("plane",)``."""
    return detect_primitives(points, normals, kinds=("plane",), **kwargs)  # type: ignore[arg-type]


def ransac_cylinders(points: object, normals: object, **kwargs: object) -> list[Detection]:
    """:func:`detect_primitives` with ``kinds=("cylinder",)``."""
    return detect_primitives(points, normals, kinds=("cylinder",), **kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------- local shape, clusters


def estimate_normals(points: object, k: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Unoriented unit normals and surface variation from k-nearest-neighbour PCA.

    points : (n, 3) float, mm. Returns normals (n, 3) (the smallest principal
    direction of each neighbourhood, sign arbitrary) and the surface variation
    lambda_0 / (lambda_0 + lambda_1 + lambda_2) (n,) of Pauly, Gross & Kobbelt
    (2002): 0 on a plane, up to 1/3 where the neighbourhood is isotropic.
    It peaks on creases, where the principal curvature changes sign across
    the edge, and is the sharp-edge indicator of the semantics stage.
    """
    p = _check_points(points)
    k = int(min(max(k, 3), len(p)))
    _, nbr = cKDTree(p).query(p, k=k)
    nb = p[nbr] - p[nbr].mean(axis=1, keepdims=True)
    val, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vec[:, :, 0], val[:, 0] / np.maximum(val.sum(axis=1), 1e-300)


def direction_clusters(directions: object, weights: object = None, angle_deg: float = 20.0) -> np.ndarray:
    """Greedy clustering of unit directions (sign ignored), heaviest first.

    directions : (m, 3) float, unit (e.g. plane normals); weights : (m,).
    Each direction joins the first cluster centre within ``angle_deg`` or
    starts a new one. Returns the (c, 3) centres: directions of consistent
    normals, i.e. the candidate interface orientations of a part.
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if len(d) == 0:
        return np.zeros((0, 3))
    w = _check_weights(weights, len(d))
    cos = float(np.cos(np.radians(angle_deg)))
    centres: list[np.ndarray] = []
    for i in np.argsort(-w):
        if not any(abs(float(d[i] @ c)) >= cos for c in centres):
            centres.append(d[i] / np.linalg.norm(d[i]))
    return np.array(centres)
