"""The six parameters of a closed triangle mesh, and the numpy kernels shared
with the B-Rep path (``paramcad.measure.brep``).

Definitions: docs/parameters.md. Everything is vectorised numpy + scipy
``cKDTree``; no Python loop runs over points or triangles.

Kernels (all lengths mm):
- ``surface_moments``: area, area centroid and area second moment of triangles;
- ``principal_frame``: principal axes from a second-moment matrix;
- ``shrinking_ball``: rolling-ball wall-thickness field on oriented samples;
- ``closest_point_on_triangles`` / ``mesh_distance``: exact point-to-mesh distance;
- ``mirror_plane_normals`` / ``mirror_scores``: candidate mirror planes and their scores;
- ``face_curvature``: per-triangle principal curvatures (Rusinkiewicz 2004).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from paramcad.errors import GeometryError
from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig, Measurement
from paramcad.sampling import _check_mesh_arrays, sample_surface, triangle_areas, triangle_normals, weld

__all__ = [
    "measure_mesh",
    "check_closed_outward",
    "surface_moments",
    "principal_frame",
    "resolve_degenerate_axes",
    "mirror_plane_normals",
    "shrinking_ball",
    "closest_point_on_triangles",
    "mesh_closest",
    "mesh_distance",
    "refine_mirror_plane",
    "mirror_scores",
    "corner_normals",
    "face_curvature",
    "weighted_percentile",
]


# ---------------------------------------------------------------------------
# moments and frames
# ---------------------------------------------------------------------------


def surface_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, area centroid and second moment of a triangle surface.

    vertices : (V, 3) float, mm; faces : (F, 3) int.
    Returns area (mm^2), centroid (3,) mm, and M (3, 3) mm^4 =
    integral of (x - c)(x - c)^T dA (exact for triangles:
    integral_T x x^T dA = A / 12 * (a a^T + b b^T + c c^T + s s^T), s = a + b + c).
    """
    t = vertices[faces]
    area = triangle_areas(vertices, faces)
    total = float(area.sum())
    if not total > 0:
        raise GeometryError("mesh has zero total area")
    s = t.sum(axis=1)
    centroid = (area[:, None] * s).sum(axis=0) / (3.0 * total)
    second = np.einsum("f,fki,fkj->ij", area, t, t) + np.einsum("f,fi,fj->ij", area, s, s)
    second /= 12.0
    m = second - total * np.outer(centroid, centroid)
    return total, centroid, 0.5 * (m + m.T)


def principal_frame(second_moment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigen-decomposition of a (3, 3) second-moment matrix.

    Returns eigenvalues (3,) in decreasing order and axes (3, 3), rows the unit
    eigenvectors (row 0 = direction of largest spread). Sign convention: the
    largest-magnitude component of rows 0 and 1 is positive; row 2 = row 0 x row 1
    (right-handed).
    """
    w, v = np.linalg.eigh(second_moment)
    order = np.argsort(w)[::-1]
    w, axes = w[order], v[:, order].T.copy()
    for i in range(2):
        j = int(np.argmax(np.abs(axes[i])))
        if axes[i, j] < 0:
            axes[i] = -axes[i]
    axes[2] = np.cross(axes[0], axes[1])
    return w, axes


def _hull_points(points: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull (widths depend on them only); all points if few."""
    if len(points) <= 64:
        return points
    from scipy.spatial import ConvexHull

    try:
        return points[ConvexHull(points).vertices]
    except Exception:  # degenerate (flat) input
        return points


def _min_width_in_plane(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, w): unit w in span(a, b) of least width (extent) of ``pts``, u its
    in-plane complement. Coarse 0.5 deg grid, then a 0.005 deg grid around it."""
    xa, xb = pts @ a, pts @ b

    def width(th: np.ndarray) -> np.ndarray:
        proj = np.cos(th)[:, None] * xa[None] + np.sin(th)[:, None] * xb[None]
        return proj.max(axis=1) - proj.min(axis=1)

    grid = np.linspace(0.0, np.pi, 361)[:-1]
    t0 = grid[int(np.argmin(width(grid)))]
    fine = t0 + np.linspace(-np.radians(0.5), np.radians(0.5), 201)
    th = fine[int(np.argmin(width(fine)))]
    w = np.cos(th) * a + np.sin(th) * b
    u = -np.sin(th) * a + np.cos(th) * b
    return u, w


def resolve_degenerate_axes(
    evals: np.ndarray, axes: np.ndarray, points: np.ndarray, tol: float
) -> np.ndarray:
    """Make axes of (nearly) equal eigenvalues well defined.

    Where two eigenvalues differ by less than ``tol`` x the largest, their
    eigenvectors are arbitrary (a square plate: the "length" could be anywhere
    from the side to the diagonal). Inside that plane the axis of the smaller
    eigenvalue is re-chosen as the direction of least width of ``points``
    ((n, 3), mm: vertices or surface samples) and the other one orthogonal to
    it: a square plate gets its sides, a near-square rectangle keeps its long
    side first. If all three are degenerate (a cube), axis 2 is the direction of
    least width over the sphere of directions (2,000-direction Fibonacci grid,
    then a local grid), then axes 0 and 1 as above. Returns new axes (3, 3).
    """
    axes = axes.copy()
    scale = max(float(evals[0]), 1e-300)
    d01 = (evals[0] - evals[1]) < tol * scale
    d12 = (evals[1] - evals[2]) < tol * scale
    if not (d01 or d12):
        return axes
    pts = _hull_points(np.asarray(points, dtype=np.float64))
    if d01 and d12:
        m = 2000
        k = np.arange(m) + 0.5
        z = 1 - 2 * k / m
        phi = np.pi * (1 + 5**0.5) * k
        dirs = np.c_[np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z]

        def widths(u: np.ndarray) -> np.ndarray:
            proj = pts @ u.T
            return proj.max(axis=0) - proj.min(axis=0)

        best = dirs[int(np.argmin(widths(dirs)))]
        step = 0.06  # rad, ~ grid spacing
        for _ in range(12):  # local 5 x 5 grids of shrinking size
            ref = np.eye(3)[int(np.argmin(np.abs(best)))]
            t1 = ref - (ref @ best) * best
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(best, t1)
            g = np.linspace(-step, step, 5)
            cand = best[None] + g[:, None, None] * t1 + g[None, :, None] * t2
            cand = cand.reshape(-1, 3)
            cand /= np.linalg.norm(cand, axis=1, keepdims=True)
            best = cand[int(np.argmin(widths(cand)))]
            step *= 0.5
        ref = np.eye(3)[int(np.argmin(np.abs(best)))]
        b1 = ref - (ref @ best) * best
        b1 /= np.linalg.norm(b1)
        axes[2] = best
        axes[0], axes[1] = _min_width_in_plane(pts, b1, np.cross(best, b1))
    else:
        i, j = (0, 1) if d01 else (1, 2)
        axes[i], axes[j] = _min_width_in_plane(pts, axes[i].copy(), axes[j].copy())
    for k in range(2):
        m_ = int(np.argmax(np.abs(axes[k])))
        if axes[k, m_] < 0:
            axes[k] = -axes[k]
    axes[2] = np.cross(axes[0], axes[1])
    return axes


def mirror_plane_normals(evals: np.ndarray, axes: np.ndarray, points: np.ndarray, tol: float) -> np.ndarray:
    """Normals (M, 3), 3 <= M <= 7, of the candidate mirror planes of the symmetry score.

    The three principal axes (rows of ``axes``), plus, for each pair of
    adjacent axes whose eigenvalues (``evals``, decreasing) differ by less than
    ``tol`` x the largest, the two directions of least width and its complement
    in their plane (see ``resolve_degenerate_axes``) unless they coincide with
    an axis within 1 deg. Why: a feature off the mirror plane (two bosses on a
    diagonal, ports at one end) tilts the principal axes of a near-square part
    by 10-15 deg, too far for the mirror-plane refinement to recover, while
    the least-width directions follow the outline; and which of the two a
    representation gets must not decide its score (the B-Rep scored 0.47 on a
    device shell whose cloud, resolved by width, scored 0.93). ``points`` (n, 3), mm.
    """
    out = [axes[i].copy() for i in range(3)]
    scale = max(float(evals[0]), 1e-300)
    pts = None
    for i, j in ((0, 1), (1, 2)):
        if (evals[i] - evals[j]) >= tol * scale:
            continue
        if pts is None:
            pts = _hull_points(np.asarray(points, dtype=np.float64))
        for cand in _min_width_in_plane(pts, axes[i].copy(), axes[j].copy()):
            if max(abs(float(cand @ o)) for o in out) < np.cos(np.radians(1.0)):
                out.append(cand)
    return np.array(out)


def weighted_percentile(values: np.ndarray, weights: np.ndarray | None, q: float) -> float:
    """Weighted q-th percentile (q in [0, 100]); inverse of the weighted CDF.

    With ``weights`` None this is the sample percentile with midpoint
    interpolation of the weighted CDF (equal weights).
    """
    x = np.asarray(values, dtype=np.float64)
    w = np.ones_like(x) if weights is None else np.asarray(weights, dtype=np.float64)
    ok = np.isfinite(x) & (w > 0)
    x, w = x[ok], w[ok]
    if not len(x):
        return float("nan")
    order = np.argsort(x)
    x, w = x[order], w[order]
    cdf = (np.cumsum(w) - 0.5 * w) / w.sum()
    return float(np.interp(q / 100.0, cdf, x))


# ---------------------------------------------------------------------------
# wall thickness: shrinking ball
# ---------------------------------------------------------------------------


def shrinking_ball(
    points: np.ndarray,
    normals: np.ndarray,
    r_init: float,
    tree: object | None = None,
    max_iter: int = 40,
    min_separation_deg: float = 30.0,
    plane_reach: float | None = None,
) -> np.ndarray:
    """Radius of the largest empty ball touching each sample from the inside.

    points : (n, 3) float, mm, dense uniform samples of a closed surface.
    normals : (n, 3) float, outward unit normals.
    r_init : mm, start radius (an upper bound of the answer, e.g. half the
        smallest extent of the part).
    tree : a ``scipy.spatial.cKDTree`` of ``points`` (built if None).
    plane_reach : mm, how far from its sample a tangent plane may stand in for
        the surface (default: 2 x the mean sample spacing, from the tree).
    Returns radii (n,) float, mm; the wall-thickness field is 2 x radius.

    Algorithm (Ma, Bae & Bao 2012, "3D medial axis point approximation using
    nearest neighbors and the normal field"): start with the ball of radius
    ``r_init`` centred at p - r n; while a sample q lies strictly inside it,
    shrink to the ball through p and q with its centre on the normal line,
    r = |p - q|^2 / (2 (q - p) . (-n)). A contact q seen from the new centre
    under an angle < ``min_separation_deg`` is a neighbour on the same skin
    (faceting, sampling noise), not the opposite wall: the ball stops there.
    Finally the ball is tested against the tangent plane of its contact q
    (r = n_q . (q - p) / (1 + n_q . (-n)), kept if smaller and the ball touches
    the plane within ``plane_reach`` of q), which removes the O(spacing^2 / t)
    bias of touching a sample instead of the surface.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    d = -np.asarray(normals, dtype=np.float64)
    n = len(p)
    if tree is None:
        tree = cKDTree(p)
    if plane_reach is None:
        sub = p[:: max(1, n // 2000)]
        nn_d, _ = tree.query(sub, k=2)
        plane_reach = 2.0 * float(np.mean(nn_d[:, 1])) * 2.0  # mean NN distance ~ spacing / 2
    r = np.full(n, float(r_init))
    contact = np.full(n, -1, dtype=np.int64)
    sin_half_min = np.sin(np.radians(min_separation_deg) / 2.0)
    # Start radii on a ladder r_init / 64, / 16, / 4, / 1: a point whose ball is
    # already empty at one rung has r* >= that rung and moves to the next. Balls
    # nested at p make this exact, and it keeps every kd-tree query local (a
    # ball of radius r_init centred on a tube axis or a sphere centre is
    # equidistant from thousands of samples and costs a brute-force search).
    todo = np.arange(n)
    for rung in (r_init / 64.0, r_init / 16.0, r_init / 4.0, r_init):
        if not len(todo):
            break
        r[todo] = rung
        active = todo
        for _ in range(max_iter):
            if not len(active):
                break
            pa, da, ra = p[active], d[active], r[active]
            c = pa + ra[:, None] * da
            dist, idx = tree.query(c, k=2)
            self_first = idx[:, 0] == active
            j = np.where(self_first, idx[:, 1], idx[:, 0])
            dj = np.where(self_first, dist[:, 1], dist[:, 0])
            inside = dj < ra * (1.0 - 1e-9) - 1e-9
            pq = p[j] - pa
            denom = 2.0 * np.einsum("ij,ij->i", pq, da)
            lpq2 = np.einsum("ij,ij->i", pq, pq)
            with np.errstate(divide="ignore", invalid="ignore"):
                r_new = np.where(denom > 0, lpq2 / denom, ra)
            sin_half = np.sqrt(lpq2) / np.maximum(2.0 * r_new, 1e-300)
            noise = sin_half < sin_half_min
            shrink = inside & ~noise & (r_new < ra)
            upd = active[shrink]
            r[upd] = r_new[shrink]
            contact[upd] = j[shrink]
            active = upd
        todo = todo[contact[todo] < 0]
    r[todo] = float(r_init)
    # tangent-plane refinement at the contact
    has = contact >= 0
    if has.any():
        i = np.nonzero(has)[0]
        q = p[contact[i]]
        nq = np.asarray(normals, dtype=np.float64)[contact[i]]
        den = 1.0 + np.einsum("ij,ij->i", nq, d[i])
        num = np.einsum("ij,ij->i", nq, q - p[i])
        with np.errstate(divide="ignore", invalid="ignore"):
            rp = np.where(den > 0.05, num / den, np.inf)
        # the plane stands in for the surface near q only: its touching point
        # must lie within `plane_reach` of q
        rpf = np.where(np.isfinite(rp), rp, 0.0)
        foot = p[i] + rpf[:, None] * d[i] + rpf[:, None] * nq
        tangent = np.linalg.norm(foot - q, axis=1) <= plane_reach
        ok = tangent & (rp > 0) & (rp < r[i])
        r[i[ok]] = rp[ok]
    return r


# ---------------------------------------------------------------------------
# point-to-mesh distance
# ---------------------------------------------------------------------------


def closest_point_on_triangles(tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Closest point of each triangle to each point (Ericson, RTCD 5.1.5).

    tri : (n, 3, 3) float, mm; p : (n, 3) float, mm. Returns (n, 3).
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v = np.where(den != 0, vb / den, 0.0)
        w = np.where(den != 0, vc / den, 0.0)
        out = a + ab * v[:, None] + ac * w[:, None]
        # edge BC
        e = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        wbc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out = np.where(e[:, None], b + (c - b) * np.nan_to_num(wbc)[:, None], out)
        # edge AC
        e = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        wac = d2 / (d2 - d6)
        out = np.where(e[:, None], a + ac * np.nan_to_num(wac)[:, None], out)
        # vertex C
        out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
        # edge AB
        e = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        vab = d1 / (d1 - d3)
        out = np.where(e[:, None], a + ab * np.nan_to_num(vab)[:, None], out)
        # vertex B
        out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
        # vertex A
        out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    return out


def mesh_closest(
    query: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    sample_tree: object,
    sample_face: np.ndarray,
    k: int = 8,
    max_dist: float = np.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of a triangle mesh to query points.

    query : (m, 3) mm. ``sample_tree`` is a cKDTree of dense surface samples and
    ``sample_face`` (n,) the triangle each sample lies on. Candidates are the
    triangles of the ``k`` samples nearest to the query, with the exact
    point-triangle distance to each (the true closest triangle is among them, or
    a neighbour within one sample spacing of it). Samples farther than
    ``max_dist`` are not searched (kd-tree queries far from the surface are the
    slow ones): a query with none gets distance inf, itself as closest point and
    triangle -1.
    Returns distance (m,) mm, closest point (m, 3), triangle index (m,).
    """
    q = np.asarray(query, dtype=np.float64)
    _, idx = sample_tree.query(q, k=k, distance_upper_bound=max_dist)  # type: ignore[attr-defined]
    idx = np.asarray(idx).reshape(len(q), -1)
    n = len(sample_face)
    miss = idx >= n
    cand = np.where(miss, -1, sample_face[np.minimum(idx, n - 1)])  # (m, kk)
    cand = np.sort(cand, axis=1)  # several samples often share a (large planar) triangle
    m, kc = cand.shape
    dist = np.full((m, kc), np.inf)
    cp = np.repeat(q[:, None, :], kc, axis=1)
    ok = cand >= 0
    ok[:, 1:] &= cand[:, 1:] != cand[:, :-1]
    if ok.any():
        rows = np.nonzero(ok)
        tri = vertices[faces[cand[rows]]]
        qq = q[rows[0]]
        c = closest_point_on_triangles(tri, qq)
        dist[rows] = np.linalg.norm(c - qq, axis=1)
        cp[rows] = c
    j = np.argmin(dist, axis=1)
    r = np.arange(m)
    return dist[r, j], cp[r, j], cand[r, j]


def mesh_distance(
    query: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    sample_tree: object,
    sample_face: np.ndarray,
    k: int = 8,
) -> np.ndarray:
    """Distance (m,) mm from each query point to a triangle mesh (see ``mesh_closest``)."""
    return mesh_closest(query, vertices, faces, sample_tree, sample_face, k)[0]


def refine_mirror_plane(
    points: np.ndarray,
    normal: np.ndarray,
    offset: float,
    closest: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    bandwidth: float,
    iters: int,
) -> tuple[np.ndarray, float]:
    """Gauss-Newton refinement of the mirror plane {y : normal . y = offset}.

    points : (m, 3) surface samples, mm. ``closest(q)`` returns, for query points
    q (m, 3), the distance (m,), the closest surface point y (m, 3) and the
    unit surface normal there (m, 3). Minimises
    sum_i w_i (m_i . (R(x_i) - y_i))^2 over the plane (two rotation angles and
    the offset) with robust weights w_i = exp(-d_i^2 / b^2), b shrinking from
    4 h to h, and at most 0.1 rad of rotation per step. A principal plane is a
    symmetry plane only up to the error of the axes (exact for a B-Rep, ~0.02
    to 0.1 rad from a 2,048-point covariance); this makes every representation
    find the same nearby plane.
    """
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    d = float(offset)
    for it in range(iters):
        b = bandwidth * (4.0 ** (1.0 - it / max(iters - 1, 1)))
        sx = points @ n - d
        xm = points - 2.0 * sx[:, None] * n[None, :]
        dist, y, m = closest(xm)
        r = np.einsum("ij,ij->i", m, xm - y)
        w = np.exp(-((dist / b) ** 2))  # 0 where nothing was found (dist = inf)
        t1 = np.cross(n, [1.0, 0.0, 0.0])
        if np.linalg.norm(t1) < 0.5:
            t1 = np.cross(n, [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        mn = m @ n
        jac = np.stack(
            [
                -2.0 * ((points @ t1) * mn + sx * (m @ t1)),
                -2.0 * ((points @ t2) * mn + sx * (m @ t2)),
                2.0 * mn,
            ],
            axis=1,
        )
        ata = (jac * w[:, None]).T @ jac + 1e-9 * np.eye(3)
        step = -np.linalg.solve(ata, (jac * w[:, None]).T @ r)
        step[:2] = np.clip(step[:2], -0.1, 0.1)
        n = n + step[0] * t1 + step[1] * t2
        n /= np.linalg.norm(n)
        d += float(step[2])
    return n, d


def mirror_scores(
    points: np.ndarray,
    planes: list[tuple[np.ndarray, float]],
    distance: Callable[[np.ndarray], np.ndarray],
    bandwidth: float,
) -> np.ndarray:
    """Mirror score of each plane (normal, offset), (P,) in [0, 1].

    points : (m, 3) uniform surface samples, mm. Every sample is reflected in
    the plane and ``distance`` (a function (m, 3) -> (m,) mm to the surface) is
    scored as exp(-(d / bandwidth)^2); the score is the mean (= the
    area-weighted mean).
    """
    out = np.empty(len(planes))
    for i, (nrm, off) in enumerate(planes):
        s = points @ nrm - off
        mirrored = points - 2.0 * s[:, None] * nrm[None, :]
        d = distance(mirrored)
        out[i] = float(np.mean(np.exp(-((d / bandwidth) ** 2))))
    return out


# ---------------------------------------------------------------------------
# curvature on a mesh
# ---------------------------------------------------------------------------


def _corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    t = vertices[faces]
    ang = np.empty(faces.shape)
    for k in range(3):
        u = t[:, (k + 1) % 3] - t[:, k]
        w = t[:, (k + 2) % 3] - t[:, k]
        nu = np.linalg.norm(u, axis=1)
        nw = np.linalg.norm(w, axis=1)
        cosv = np.einsum("ij,ij->i", u, w) / np.maximum(nu * nw, 1e-300)
        ang[:, k] = np.arccos(np.clip(cosv, -1.0, 1.0))
    return ang


def corner_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float) -> np.ndarray:
    """Unit normal at every triangle corner, (F, 3, 3).

    The angle-weighted mean of the normals of the triangles around the corner's
    vertex whose normal is within ``crease_deg`` of this triangle's normal (so a
    sharp edge keeps one normal per side and smooth regions share one).
    """
    fn = triangle_normals(vertices, faces)
    ang = _corner_angles(vertices, faces)
    nf = len(faces)
    cv = faces.reshape(-1)  # vertex of corner c = 3 f + k
    cf = np.repeat(np.arange(nf), 3)
    cw = ang.reshape(-1)
    order = np.argsort(cv, kind="stable")
    counts = np.bincount(cv, minlength=len(vertices))
    start = np.concatenate([[0], np.cumsum(counts)])
    # pairs (corner, other corner at the same vertex)
    deg = counts[cv]
    total = int(deg.sum())
    if total > 50_000_000:
        raise GeometryError(f"mesh has vertices of very high valence ({total} corner pairs)")
    rep = np.repeat(np.arange(len(cv)), deg)
    offs = np.arange(total) - np.repeat(np.cumsum(deg) - deg, deg)
    partner = order[start[cv[rep]] + offs]
    cosc = np.cos(np.radians(crease_deg))
    same = np.einsum("ij,ij->i", fn[cf[rep]], fn[cf[partner]]) >= cosc
    contrib = fn[cf[partner]] * (cw[partner] * same)[:, None]
    acc = np.zeros((len(cv), 3))
    for k in range(3):
        acc[:, k] = np.bincount(rep, weights=contrib[:, k], minlength=len(cv))
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    acc = np.where(norm > 0, acc / np.maximum(norm, 1e-300), fn[cf])
    return acc.reshape(nf, 3, 3)


def face_curvature(vertices: np.ndarray, faces: np.ndarray, cnormals: np.ndarray) -> np.ndarray:
    """|k_max| per triangle, mm^-1 (Rusinkiewicz 2004, per-face shape operator).

    cnormals : (F, 3, 3) corner normals. For each edge e with normal change dn,
    the symmetric 2x2 second fundamental form II in the face frame is fitted by
    least squares to II (e.u, e.w) = (dn.u, dn.w); |k_max| = |H| + sqrt(H^2 - K).
    Degenerate triangles get 0.
    """
    t = vertices[faces]
    e = np.stack([t[:, 2] - t[:, 1], t[:, 0] - t[:, 2], t[:, 1] - t[:, 0]], axis=1)  # (F, 3, 3)
    dn = np.stack(
        [cnormals[:, 2] - cnormals[:, 1], cnormals[:, 0] - cnormals[:, 2], cnormals[:, 1] - cnormals[:, 0]],
        axis=1,
    )
    fn = triangle_normals(vertices, faces)
    u = e[:, 0] / np.maximum(np.linalg.norm(e[:, 0], axis=1, keepdims=True), 1e-300)
    w = np.cross(fn, u)
    eu = np.einsum("fkd,fd->fk", e, u)
    ew = np.einsum("fkd,fd->fk", e, w)
    nu = np.einsum("fkd,fd->fk", dn, u)
    nw = np.einsum("fkd,fd->fk", dn, w)
    # unknowns (a, b, c): a eu + b ew = nu ; b eu + c ew = nw
    z = np.zeros_like(eu)
    A = np.concatenate([np.stack([eu, ew, z], -1), np.stack([z, eu, ew], -1)], axis=1)  # (F, 6, 3)
    rhs = np.concatenate([nu, nw], axis=1)  # (F, 6)
    ata = np.einsum("fki,fkj->fij", A, A)
    atb = np.einsum("fki,fk->fi", A, rhs)
    scale = np.trace(ata, axis1=1, axis2=2)[:, None, None]
    ata = ata + 1e-12 * np.maximum(scale, 1e-300) * np.eye(3)
    sol = np.linalg.solve(ata, atb[..., None])[..., 0]
    a, b, c = sol[:, 0], sol[:, 1], sol[:, 2]
    h = 0.5 * (a + c)
    disc = np.sqrt(0.25 * (a - c) ** 2 + b**2)
    k = np.abs(h) + disc
    good = (np.linalg.norm(fn, axis=1) > 0) & np.isfinite(k)
    return np.where(good, k, 0.0)


# ---------------------------------------------------------------------------
# mesh validity
# ---------------------------------------------------------------------------


def check_closed_outward(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Raise GeometryError unless the mesh is closed, consistently and outward
    oriented; returns its signed volume, mm^3.

    Closed: every undirected edge is used by exactly two triangles, once in each
    direction. Outward: the signed volume (divergence theorem) is positive.
    """
    f = faces
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = np.int64(len(vertices))
    key = directed[:, 0] * n + directed[:, 1]
    uniq, cnt = np.unique(key, return_counts=True)
    if (cnt > 1).any():
        raise GeometryError(
            f"faces: {int((cnt > 1).sum())} directed edges are used twice (inconsistent orientation "
            "or non-manifold mesh)"
        )
    rev = directed[:, 1] * n + directed[:, 0]
    missing = ~np.isin(rev, uniq)
    if missing.any():
        raise GeometryError(f"faces: mesh is open ({int(missing.sum())} boundary edges); a closed mesh is needed")
    t = vertices[f]
    vol = float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)
    if not vol > 0:
        raise GeometryError(
            f"faces: signed volume is {vol:g} mm^3; the mesh must be oriented outward (flip the faces)"
        )
    return vol


# ---------------------------------------------------------------------------
# the measurement
# ---------------------------------------------------------------------------


def _dense_fields(
    pts: np.ndarray,
    nrm: np.ndarray,
    sample_face: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    centroid: np.ndarray,
    axes: np.ndarray,
    extents: np.ndarray,
    area: float,
    config: MeasureConfig,
    plane_normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall-thickness field (n,) mm on the samples, the mirror scores (M,) and
    the refined mirror-plane normals (M, 3) of the candidate planes through the
    centroid (``plane_normals`` (M, 3), default the three axes)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    r0 = 0.51 * float(np.min(extents))
    spacing = float(np.sqrt(area / len(pts)))
    rad = shrinking_ball(
        pts,
        nrm,
        r0,
        tree,
        max_iter=config.ball_max_iter,
        min_separation_deg=config.ball_min_separation_deg,
        plane_reach=2.0 * spacing,
    )
    tau = 2.0 * rad
    tri_n = triangle_normals(vertices, faces)
    kc = config.symmetry_candidates

    # beyond these distances a mirrored point scores exp(-9) ~ 0 (refinement: at
    # its widest bandwidth 4 h), so farther samples need not be searched
    h = config.symmetry_bandwidth
    reach_refine, reach_score = 12.0 * h + 2.0 * spacing, 3.0 * h + 2.0 * spacing

    def closest(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, y, fi = mesh_closest(q, vertices, faces, tree, sample_face, k=kc, max_dist=reach_refine)
        return d, y, np.where(fi[:, None] >= 0, tri_n[np.maximum(fi, 0)], 0.0)

    def dist(q: np.ndarray) -> np.ndarray:
        return mesh_closest(q, vertices, faces, tree, sample_face, k=kc, max_dist=reach_score)[0]

    planes = []
    sub = pts[: min(config.symmetry_refine_samples, len(pts))]
    cands = axes if plane_normals is None else plane_normals
    for i in range(len(cands)):
        n0, d0 = cands[i], float(cands[i] @ centroid)
        if config.symmetry_refine_iters:
            n0, d0 = refine_mirror_plane(sub, n0, d0, closest, config.symmetry_bandwidth, config.symmetry_refine_iters)
        planes.append((n0, d0))
    m = min(config.symmetry_samples, len(pts))
    scores = mirror_scores(pts[:m], planes, dist, config.symmetry_bandwidth)
    return tau, scores, np.array([p[0] for p in planes])


def _finish(
    *,
    curvature: float,
    tau: np.ndarray,
    scores: np.ndarray,
    plane_normals: np.ndarray,
    volume_mm3: float,
    area: float,
    extents: np.ndarray,
    centroid: np.ndarray,
    axes: np.ndarray,
    config: MeasureConfig,
) -> Measurement:
    best = int(np.argmax(scores))
    return Measurement(
        length=float(extents[0]),
        curvature=curvature,
        thickness=weighted_percentile(tau, None, config.thickness_percentile),
        symmetry=float(scores[best]),
        volume=volume_mm3 / 1000.0,
        local_thickness=weighted_percentile(tau, None, config.local_thickness_percentile),
        area=area,
        extents=extents,
        centroid=centroid,
        axes=axes,
        symmetry_normal=plane_normals[best],
    )


def measure_mesh(
    vertices: np.ndarray, faces: np.ndarray, config: MeasureConfig = DEFAULT_MEASURE_CONFIG
) -> Measurement:
    """The six parameters of a closed, outward-oriented triangle mesh.

    vertices : (V, 3) float, mm; faces : (F, 3) int. Coincident vertices (within
    1e-9 x the bounding-box diagonal, e.g. an STL's) are merged first.
    - length / extents: vertex projections on the principal axes of the
      area-weighted second moment of the triangles (exact);
    - curvature: area-weighted mean over triangles of min(|k_max|, clip) from
      per-face shape operators with crease-split corner normals;
    - thickness / local_thickness: shrinking-ball field on ``dense_samples``
      uniform samples with triangle normals;
    - symmetry: mirrored samples scored by their exact distance to the mesh;
    - volume: signed volume / 1000 (cm^3).
    Raises PointCloudError for malformed arrays, GeometryError for open,
    non-manifold or inward meshes.
    """
    v, f = _check_mesh_arrays(vertices, faces)
    # coincident vertices are merged first (an STL stores every triangle's
    # corners separately); degenerate triangles are dropped
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    v, f, _ = weld(v, f, tol=1e-9 * max(diag, 1e-9))
    if len(f) < 4:
        raise GeometryError(f"faces: a closed mesh needs at least 4 triangles, got {len(f)}")
    vol = check_closed_outward(v, f)
    area, centroid, mom = surface_moments(v, f)
    evals, axes = principal_frame(mom)
    rng = np.random.default_rng(config.seed)
    pts, nrm, fi = sample_surface(v, f, config.dense_samples, rng)
    axes = resolve_degenerate_axes(evals, axes, v, config.degenerate_axis_tol)
    proj = (v - centroid) @ axes.T
    extents = proj.max(axis=0) - proj.min(axis=0)
    # curvature: per-face estimate, area weighted
    cn = corner_normals(v, f, config.mesh_crease_angle_deg)
    kf = np.minimum(face_curvature(v, f, cn), config.curvature_clip)
    ta = triangle_areas(v, f)
    curvature = float((kf * ta).sum() / ta.sum())
    normals = mirror_plane_normals(evals, axes, v, config.symmetry_axis_tol)
    tau, scores, planes = _dense_fields(pts, nrm, fi, v, f, centroid, axes, extents, area, config, normals)
    return _finish(
        curvature=curvature,
        tau=tau,
        scores=scores,
        plane_normals=planes,
        volume_mm3=vol,
        area=area,
        extents=extents,
        centroid=centroid,
        axes=axes,
        config=config,
    )
