"""Blend (fillet) radii from points: circle fits of the cross-section between two detected primitives.

A constant-radius blend between two faces is, in the right 2D section, a
circular arc tangent to both faces' traces. After ``detect_primitives``:

1. the points no primitive took are split into connected groups (k nearest
   neighbours closer than 3 point spacings); each pair (A, B) of primitives
   gets the groups that touch both;
2. of those, the points "between" A and B are kept: distance to A's inliers
   plus distance to B's at most 1.5 x its 10 % quantile plus two spacings
   (the group's other edges lie farther from one of the two);
3. the section in which both are straight lines (:func:`_lines`): for two
   planes the plane perpendicular to n_A x n_B (a straight fillet: a
   cylinder); for a plane perpendicular to a cylinder's axis (a boss fillet
   or a revolved profile arc: a torus) the meridian coordinates (distance to
   the axis, axial coordinate);
4. the circle tangent to both lines (:func:`_tangent_circle`: radius from
   the points and their normals, consensus over the radius, least squares),
   accepted when its RMS residual is below the inlier distance and 0.1 r
   and the points cover half of its arc from inside (:func:`_arc_share`).

All lengths mm. Blends that are primitives themselves (a detected cylinder
of small radius tangent to two planes) are reported by
:func:`detected_blends`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError
from paramcad.primitives import Cylinder, Detection, Plane, orthonormal_frame

__all__ = ["BlendConfig", "Blend", "fit_blends", "detected_blends"]


@dataclass(frozen=True)
class BlendConfig:
    """Constants of the blend fit (mm unless stated)."""

    neighbours: int = 10  # k of the nearest-neighbour graph
    min_points: int = 6  # least points of one blend
    max_radius: float = 50.0  # largest blend radius
    max_rms: float = 0.1  # largest RMS residual of the fit, share of its radius (and at most the inlier distance)
    parallel_deg: float = 10.0  # largest angle between a plane's normal and a cylinder's axis for a revolved blend
    normal_deg: float = 10.0  # largest angle between a point normal and the arc's radial direction
    min_arc: float = 0.5  # least share of the arc between its two tangent points the points must cover
    min_turn_deg: float = 20.0  # least angle between two planes' normals for a blend between them


@dataclass(frozen=True)
class Blend:
    """One fitted blend.

    radius : mm; sides : indices of the two primitives (into the detections);
    section : "straight" (a cylinder: axis = ``axis``) or "revolved" (a torus
    about ``axis`` through ``point``); inliers : (k,) int point indices;
    rms : residual of the circle fit, mm.
    """

    radius: float
    sides: tuple[int, int]
    section: str
    axis: np.ndarray
    point: np.ndarray
    inliers: np.ndarray = field(repr=False)
    rms: float


def _lines(a_model: Plane | Cylinder, b_model: Plane | Cylinder, cfg: BlendConfig
           ) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The section in which both primitives are straight lines, or None.

    Returns (kind, origin (3,), e1 (3,), e2 (3,), axis (3,), N (2, 2) unit line normals as rows,
    offsets (2,)): in the section's coordinates x the traces are N[i] . x = offsets[i].
    kind "straight": the plane perpendicular to n_A x n_B of two planes; "revolved": the
    meridian coordinates (distance to the axis, axial coordinate) of a cylinder and a
    plane perpendicular to its axis.
    """
    if isinstance(a_model, Cylinder) and isinstance(b_model, Plane):
        a_model, b_model = b_model, a_model
    if isinstance(a_model, Plane) and isinstance(b_model, Plane):
        ax = np.cross(a_model.normal, b_model.normal)
        if np.linalg.norm(ax) < np.sin(np.radians(cfg.min_turn_deg)):
            return None
        ax = ax / np.linalg.norm(ax)
        e1, e2 = orthonormal_frame(ax)
        nn = np.array([[m.normal @ e1, m.normal @ e2] for m in (a_model, b_model)])
        return "straight", np.zeros(3), e1, e2, ax, nn, np.array([a_model.offset, b_model.offset])
    if isinstance(a_model, Plane) and isinstance(b_model, Cylinder):
        ax = b_model.direction
        c = float(a_model.normal @ ax)
        if abs(c) < np.cos(np.radians(cfg.parallel_deg)):
            return None
        o = b_model.point
        # meridian (rho, t): the cylinder is rho = R, the plane t = (offset - n.o) / (n.a)
        return ("revolved", o, np.zeros(3), np.zeros(3), ax, np.array([[0.0, 1.0], [1.0, 0.0]]),
                np.array([(a_model.offset - a_model.normal @ o) / c, b_model.radius]))
    return None


def _coords(p: np.ndarray, n: np.ndarray, kind: str, o: np.ndarray, e1: np.ndarray, e2: np.ndarray,
            a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Section coordinates (k, 2) of points and the in-section part of their normals (k, 2)."""
    q = p - o
    if kind == "straight":
        return np.column_stack([q @ e1, q @ e2]), np.column_stack([n @ e1, n @ e2])
    t = q @ a
    perp = q - np.outer(t, a)
    rho = np.linalg.norm(perp, axis=1)
    radial = perp / np.maximum(rho, 1e-300)[:, None]
    return np.column_stack([rho, t]), np.column_stack([np.einsum("ij,ij->i", n, radial), n @ a])


def _tangent_circle(xy: np.ndarray, nu: np.ndarray, nn: np.ndarray, off: np.ndarray, r_max: float, tol: float
                    ) -> tuple[np.ndarray, float, float, np.ndarray] | None:
    """Circle tangent to the lines nn[i] . x = off[i] through points with section normals nu.

    Returns (centre (2,), radius, rms, mask of the points used) or None. The
    centre at distance r from both lines on the sides (s0, s1) is
    c(r) = c0 + r dc, c0 = N^-1 off, dc = -N^-1 s: linear in r. A point on the
    arc with unit normal nu lies at c + r nu, so x - c0 = r (dc + nu) gives
    each point its own r (least squares; the sign of nu free) and a residual.
    For each of the four sides, the points with residual <= tol are counted;
    the side with the most wins. Among their radii the one that most of them
    fit within tol / 2 (geometric distance to the circle) is kept, and r is
    refined by least squares on sum (|x_i - c(r)| - r)^2 over those points.
    """
    try:
        inv = np.linalg.inv(nn)
    except np.linalg.LinAlgError:
        return None
    length = np.linalg.norm(nu, axis=1)
    ok_n = length > 0.7  # normals (nearly) in the section
    nu = nu / np.maximum(length, 1e-300)[:, None]
    c0 = inv @ off
    q = xy - c0
    best: tuple[int, float, np.ndarray, np.ndarray, np.ndarray] | None = None
    for s in ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)):
        dc = -(inv @ np.array(s))
        r_i, e_i = np.full(len(xy), np.inf), np.full(len(xy), np.inf)
        for sign in (1.0, -1.0):
            v = dc[None, :] + sign * nu
            vv = np.maximum((v * v).sum(axis=1), 1e-12)
            r = (q * v).sum(axis=1) / vv
            e = np.linalg.norm(q - r[:, None] * v, axis=1)
            better = (e < e_i) & (r > 0)
            r_i[better], e_i[better] = r[better], e[better]
        good = ok_n & (e_i <= tol) & (r_i <= r_max)
        if good.sum() >= 3 and (best is None or good.sum() > best[0]):
            best = (int(good.sum()), float(np.median(r_i[good])), dc, good, r_i)
    if best is None:
        return None
    _, r0, dc, good, r_cand = best
    # consensus over r: the two sides of a wall give concentric arcs (r and r - wall)
    # whose points all pass the per-point test; keep the radius most points agree on
    cand = np.unique(np.append(r_cand[good], r0))
    dist = np.abs(np.linalg.norm(xy[None, :, :] - (c0 + cand[:, None, None] * dc), axis=2) - cand[:, None])
    votes = ((dist <= 0.5 * tol) & good[None, :]).sum(axis=1)
    used = good & (dist[int(np.argmax(votes))] <= 0.5 * tol)
    if used.sum() < 3:
        return None

    def resid(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(xy[used] - (c0 + x[0] * dc), axis=1) - x[0]

    sol = least_squares(resid, np.array([float(cand[int(np.argmax(votes))])]), bounds=([0.0], [r_max]))
    r = float(sol.x[0])
    res = resid(sol.x)
    return c0 + r * dc, r, float(np.sqrt(np.mean(res * res))), used


def _arc_share(xy: np.ndarray, nu: np.ndarray, centre: np.ndarray, nn: np.ndarray, off: np.ndarray,
               cfg: BlendConfig) -> float:
    """Share of the blend's arc (between its tangent points on the two lines) that the points cover.

    xy, nu : (k, 2) section coordinates and normals; the lines nn[i] . x = off[i].
    Only points whose normal agrees with the circle's radial direction (within
    ``cfg.normal_deg``, sign free) count, and at least two must lie inside the
    arc (normals away from both faces' normals): a chamfer or a cone between
    the two faces has one normal throughout, a sharp edge has only the faces'
    own normals, and both cover nothing.
    """
    feet = [centre - (float(nn[i] @ centre) - off[i]) * nn[i] for i in range(2)]
    ends = [(f - centre) / max(float(np.linalg.norm(f - centre)), 1e-300) for f in feet]
    arc = float(np.arccos(np.clip(ends[0] @ ends[1], -1.0, 1.0)))
    v = xy - centre
    u = v / np.maximum(np.linalg.norm(v, axis=1), 1e-300)[:, None]
    w = nu / np.maximum(np.linalg.norm(nu, axis=1), 1e-300)[:, None]
    cos_n = np.cos(np.radians(cfg.normal_deg))
    ok = np.abs((u * w).sum(axis=1)) >= cos_n
    # inside the arc: normals away from both faces' normals (points on the two faces
    # next to a sharp edge fit a "circle" through their tangent points, with no inside)
    inside = ok & (np.abs(w @ nn[0]) < cos_n) & (np.abs(w @ nn[1]) < cos_n)
    if inside.sum() < 2 or arc <= 0:
        return 0.0
    mid = ends[0] + ends[1]
    ref = np.arctan2(mid[1], mid[0])
    ang = np.angle(np.exp(1j * (np.arctan2(u[ok, 1], u[ok, 0]) - ref)))
    ang = np.clip(ang, -arc / 2, arc / 2)  # points beyond the tangent points add nothing
    return float((ang.max() - ang.min()) / arc)


def fit_blends(
    points: object,
    normals: object,
    detections: Sequence[Detection],
    distance_threshold: float,
    config: BlendConfig = BlendConfig(),
) -> list[Blend]:
    """Blend radii between pairs of detected primitives (module docstring).

    points, normals : (m, 3) mm / unit, the cloud the detections came from;
    detections : ``detect_primitives`` on it; distance_threshold : mm, its
    inlier distance (bound of the fit's RMS residual).
    Returns at most one Blend per pair of primitives, most points first; fits
    sharing most of their points with a better one (lower RMS / r) are dropped.
    """
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 or not np.isfinite(p).all():
        raise PointCloudError(f"points: expected at least 4 finite (m, 3) points, got shape {p.shape}")
    if nrm.shape != p.shape:
        raise PointCloudError(f"normals: expected shape {p.shape}, got {nrm.shape}")
    label = np.full(len(p), -1)
    for k, d in enumerate(detections):
        label[d.inliers] = k
    free = np.flatnonzero(label < 0)
    if len(free) < config.min_points or len(detections) < 2:
        return []
    k = int(min(config.neighbours + 1, len(p)))
    dist, nb = cKDTree(p).query(p, k=k)
    spacing = float(np.median(dist[:, 1]))
    pos = np.full(len(p), -1)
    pos[free] = np.arange(len(free))
    i = np.repeat(np.arange(len(free)), k - 1)
    j = pos[nb[free, 1:].reshape(-1)]
    ok = (j >= 0) & (dist[free, 1:].reshape(-1) <= 3.0 * spacing)
    g = coo_matrix((np.ones(int(ok.sum())), (i[ok], j[ok])), shape=(len(free), len(free)))
    _, comp = connected_components(g, directed=False)
    # the free groups each pair of primitives touches
    pairs: dict[tuple[int, int], list[np.ndarray]] = {}
    for c in range(int(comp.max()) + 1):
        members = free[comp == c]
        touch = label[nb[members, 1:].reshape(-1)]
        touch = touch[touch >= 0]
        sides = [int(s) for s, cnt in zip(*np.unique(touch, return_counts=True)) if cnt >= 2]
        for x in range(len(sides)):
            for y in range(x + 1, len(sides)):
                pairs.setdefault((sides[x], sides[y]), []).append(members)
    trees: dict[int, cKDTree] = {}
    out: list[Blend] = []
    for (a, b), groups in pairs.items():
        sec = _lines(detections[a].model, detections[b].model, config)
        if sec is None:
            continue
        kind, o, e1, e2, ax, nn, off = sec
        members = np.concatenate(groups)
        if len(members) < config.min_points:
            continue
        for s in (a, b):
            if s not in trees:
                trees[s] = cKDTree(p[detections[s].inliers])
        gap = trees[a].query(p[members])[0] + trees[b].query(p[members])[0]
        sel = members[gap <= 1.5 * np.quantile(gap, 0.1) + 2.0 * spacing]
        if len(sel) < config.min_points:
            continue
        xy, nu = _coords(p[sel], nrm[sel], kind, o, e1, e2, ax)
        fit = _tangent_circle(xy, nu, nn, off, config.max_radius, distance_threshold)
        if fit is None:
            continue
        centre, r, rms, used = fit
        if used.sum() < config.min_points or rms > min(distance_threshold, config.max_rms * r):
            continue
        if _arc_share(xy[used], nu[used], centre, nn, off, config) < config.min_arc:
            continue
        pt = o + centre[0] * e1 + centre[1] * e2 if kind == "straight" else o + centre[1] * ax
        out.append(Blend(r, (a, b), kind, ax, pt, np.sort(sel[used]), rms))
    # one point, one blend: on a shell a group touches the inner and the outer faces,
    # and a pair mixing them fits the same points worse; the best fits (least RMS
    # relative to r) claim their points first, a fit left with under half is dropped
    claimed = np.zeros(len(p), dtype=bool)
    kept: list[Blend] = []
    for bl in sorted(out, key=lambda bl: (bl.rms / max(bl.radius, 1e-12), -len(bl.inliers))):
        if (~claimed[bl.inliers]).sum() >= 0.5 * len(bl.inliers):
            kept.append(bl)
            claimed[bl.inliers] = True
    return sorted(kept, key=lambda bl: -len(bl.inliers))


def detected_blends(detections: Sequence[Detection], max_radius: float, distance_threshold: float) -> list[Blend]:
    """Detected cylinders that are blends: radius <= max_radius (mm) and tangent to two
    detected planes parallel to the axis (plane distance from the axis = radius within
    ``distance_threshold``). Sides are the two planes with the most support."""
    planes = [(k, d) for k, d in enumerate(detections) if isinstance(d.model, Plane)]
    out = []
    for k, d in enumerate(detections):
        m = d.model
        if not isinstance(m, Cylinder) or m.radius > max_radius:
            continue
        tangent = [(pd.support, j) for j, pd in planes if abs(float(pd.model.normal @ m.direction)) < 0.05  # type: ignore[union-attr]
                   and abs(abs(float(pd.model.signed_distance(m.point[None])[0])) - m.radius) <= distance_threshold]
        if len(tangent) >= 2:
            (_, i), (_, j) = sorted(tangent, reverse=True)[:2]
            out.append(Blend(float(m.radius), (i, j), "straight", m.direction, m.point, d.inliers, d.rms))
    return out
