"""Corners and border curves of the B-Rep (numpy): steps 1 and 2 of :mod:`paramcad.brep.fit`.

Corners go onto their analytic surfaces, or at most ``CORNER_MOVE * tolerance``
onto their 2-ring quadric; every border is fitted once (:func:`_fit_border`)
and shared by its two patches; :func:`wire_crossings` finds curves that cross
in a face's parameter plane.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from paramcad.brep.bspline import CurveFit, chord_parameters, fit_curve
from paramcad.brep.chain_surface import ChainNeighbourhood
from paramcad.brep.config import BRepConfig
from paramcad.brep.geometry import FaceGeometry
from paramcad.brep.mesh import MeshTopology
from paramcad.brep.segmentation import Segmentation
from paramcad.primitives import Cylinder, Plane, orthonormal_frame

__all__ = ["CORNER_MOVE", "wire_crossings", "face_crossings"]

CORNER_MOVE = 0.2
"""A free-form corner moves at most this times the tolerance onto its 2-ring quadric (it stays near the mesh)."""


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
    topo: MeshTopology, seg: Segmentation, vn: np.ndarray, adjacency: tuple[np.ndarray, np.ndarray], max_move: float,
    cache: dict[Any, Any] | None = None,
) -> np.ndarray:
    """(C, 3) mm: every corner of ``seg`` projected onto its analytic surfaces, or moved
    onto the quadric of its 2-ring by at most ``max_move``. ``cache``: the free-form
    corners' positions by vertex (they depend on the mesh only, not on the patches)."""
    off, nb = adjacency
    pts = np.empty((len(seg.corners), 3))
    for i, c in enumerate(seg.corners):
        fs = topo.faces_of_vertex(int(c))
        prims = sorted({int(seg.patch_primitive[l]) for l in seg.labels[fs]} - {-1})
        x0 = topo.vertices[c]
        key = ("corner", int(c), max_move)
        if prims:
            pts[i] = _project(x0[None], [seg.primitives[k] for k in prims], 60)[0]
        elif cache is not None and key in cache:
            pts[i] = cache[key]
        else:
            r1 = nb[off[c] : off[c + 1]]
            ring = np.unique(np.concatenate([nb[off[r] : off[r + 1]] for r in r1] + [r1]))
            ring = ring[ring != c]
            d = _quadric_position(x0, vn[c], topo.vertices[ring]) - x0
            pts[i] = x0 + d * min(1.0, max_move / max(float(np.linalg.norm(d)), 1e-300))
            if cache is not None:
                cache[key] = pts[i].copy()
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


def _border_key(vid: np.ndarray, pts: np.ndarray, models: list[Plane | Cylinder], level: int,
                tangents: tuple[np.ndarray | None, np.ndarray | None] | None) -> bytes:
    """The exact inputs of one :func:`_fit_border` call, hashed (its result is a function of them)."""
    h = hashlib.sha1(b"border")
    h.update(np.ascontiguousarray(vid, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(pts, dtype=np.float64).tobytes())
    h.update(bytes([level]))
    for md in models:
        h.update(type(md).__name__.encode())
        for v in vars(md).values():
            h.update(np.ascontiguousarray(v, dtype=np.float64).tobytes())
    for t in tangents or ():
        h.update(b"-" if t is None else np.ascontiguousarray(t, dtype=np.float64).tobytes())
    return h.digest()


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


def _crossing_matrix(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(len(p) - 1, len(q) - 1) bool: segment i of polyline p crosses segment j of q properly.

    Touching (e.g. at a shared end point) does not count: an orientation
    below 1e-9 of the product of the segment lengths is taken as zero.
    """
    return _pair_crossings(p[:-1], p[1:], q[:-1], q[1:])


def _pair_crossings(a0: np.ndarray, b0: np.ndarray, c0: np.ndarray, d0: np.ndarray) -> np.ndarray:
    """(m, k) bool: segment a0[i]-b0[i] (m, 2) crosses c0[j]-d0[j] (k, 2) properly (as
    :func:`_crossing_matrix`)."""
    a, b = a0[:, None, :], b0[:, None, :]
    c, d = c0[None, :, :], d0[None, :, :]

    def orient(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return (y[..., 0] - x[..., 0]) * (z[..., 1] - x[..., 1]) - (y[..., 1] - x[..., 1]) * (z[..., 0] - x[..., 0])

    la = np.linalg.norm(b - a, axis=-1)
    lc = np.linalg.norm(d - c, axis=-1)
    eps = 1e-9 * la * lc
    o1, o2 = orient(a, b, c), orient(a, b, d)
    o3, o4 = orient(c, d, a), orient(c, d, b)

    def sgn(o: np.ndarray) -> np.ndarray:
        return np.where(o > eps, 1, np.where(o < -eps, -1, 0))

    return (sgn(o1) * sgn(o2) < 0) & (sgn(o3) * sgn(o4) < 0)


def _segments_cross(p: np.ndarray, q: np.ndarray) -> bool:
    """Whether polylines p and q (k, 2) cross properly (:func:`_crossing_matrix`)."""
    lo, hi = np.maximum(p.min(axis=0), q.min(axis=0)), np.minimum(p.max(axis=0), q.max(axis=0))
    if (lo > hi).any():
        return False
    # a proper crossing lies in both bounding boxes: only segments that reach their overlap
    # can cross (exact; the loops' borders meet at corners, so most segments are far apart)
    sp = _segments_in_box(p, lo, hi)
    sq = _segments_in_box(q, lo, hi)
    if not (len(sp) and len(sq)):
        return False
    return bool(_pair_crossings(p[sp], p[sp + 1], q[sq], q[sq + 1]).any())


def _segments_in_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the segments p[i]-p[i + 1] of polyline p (k, 2) whose bounding box meets [lo, hi]."""
    a, b = p[:-1], p[1:]
    return np.flatnonzero((np.minimum(a, b) <= hi).all(axis=1) & (np.maximum(a, b) >= lo).all(axis=1))


def _self_crosses(p: np.ndarray) -> bool:
    """Whether polyline p (k, 2) crosses itself (two segments that are not neighbours)."""
    if len(p) < 4:
        return False
    return bool(np.triu(_crossing_matrix(p, p), k=2).any())


def face_crossings(fg: FaceGeometry, ids: list[int], curves: list[CurveFit],
                   xyz: dict[int, np.ndarray] | None = None) -> set[tuple[int, int]]:
    """Pairs of the border ids ``ids`` (one face's loop) whose curves cross in the face's
    parameter plane; ``(b, b)`` for a curve that crosses itself. ``xyz``: the curves at
    ``_CROSS_T``, by id, where known."""
    pts = {b: (xyz[b] if xyz is not None and b in xyz else curves[b](_CROSS_T)) for b in ids}
    polys = [_uv_polyline(fg, curves[b], pts[b]) for b in ids]
    if fg.kind == "cylinder":  # one branch of the angle for the whole loop
        ref = polys[0][0, 0]
        polys = [q + np.array([2 * np.pi * np.round((ref - q[0, 0]) / (2 * np.pi)), 0.0]) for q in polys]
    pairs: set[tuple[int, int]] = set()
    for i in range(len(ids)):
        if _self_crosses(polys[i]):
            pairs.add((ids[i], ids[i]))
        for j in range(i + 1, len(ids)):
            if _segments_cross(polys[i], polys[j]):
                pairs.add((min(ids[i], ids[j]), max(ids[i], ids[j])))
    return pairs


def wire_crossings(
    seg: Segmentation,
    faces: tuple[FaceGeometry, ...] | list[FaceGeometry],
    curves: list[CurveFit],
    cache: dict[bytes, Any] | None = None,
) -> set[tuple[int, int]]:
    """Pairs of border ids whose curves cross in the parameter plane of a face they bound
    (``(b, b)``: a curve that crosses itself there; :func:`face_crossings`).

    ``cache`` : each face's pairs by its frame and its curves (poles and knots, in loop
    order; not the border ids, which a refinement renumbers), across calls.
    """
    out: set[tuple[int, int]] = set()
    xyz: dict[int, np.ndarray] = {}  # every border bounds two faces: evaluate it once
    for p, loop in enumerate(seg.loops):
        if not loop:
            continue
        fg = faces[p]
        ids = [b for b, _ in loop]
        key = b""
        if cache is not None:
            h = hashlib.sha1(b"cross" + fg.kind.encode() + bytes([fg.direct]))
            for a in (fg.origin, fg.e1, fg.e2, fg.normal, fg.radius):
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
            for b in ids:
                h.update(np.int64(ids.index(b)).tobytes() + curves[b].poles.tobytes() + curves[b].knots.tobytes())
            key = h.digest()
            if key in cache:  # pairs by loop position
                out |= {(min(ids[i], ids[j]), max(ids[i], ids[j])) for i, j in cache[key]}
                continue
        for b in ids:
            if b not in xyz:
                xyz[b] = curves[b](_CROSS_T)
        pairs = face_crossings(fg, ids, curves, xyz)
        if cache is not None:
            cache[key] = frozenset((ids.index(a), ids.index(b)) for a, b in pairs)
        out |= pairs
    return out
