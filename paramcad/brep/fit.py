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
   cross another border of a face, or themselves (tested on polylines in the
   face's parameter plane), are replaced by their chain (degree 1; on a
   cylinder densified on the surface). Chains do not cross on the mesh, but
   can in a free-form face's mean plane (steep or near-tangent boundaries);
   such a face gets another projection direction, the least tilted one in
   which its loop does not cross (:func:`_reframe_crossed`).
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

Steps 1 and 2 are in :mod:`paramcad.brep.borders`, the data classes in
:mod:`paramcad.brep.geometry`, the OCP assembly of the solid from this
geometry in :mod:`paramcad.brep.assemble`.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from paramcad.brep.borders import (
    CORNER_MOVE,
    _corner_points,
    _corner_tangents,
    _curve_limit,
    _border_key,
    _fit_border,
    _project,
    _tangents_ok,
    _vertex_normals,
    face_crossings,
    wire_crossings,
)
from paramcad.brep.bspline import (
    CurveFit,
    HeightField,
    _bending,
    fit_curve,
    greville,
    height_field_design,
    solve_height_field,
)
from paramcad.brep.chain_surface import ChainNeighbourhood, chain_neighbourhood, vertex_neighbours
from paramcad.brep.config import BRepConfig
from paramcad.brep.geometry import BARYCENTRIC, EdgeGeometry, FaceGeometry, Geometry
from paramcad.brep.mesh import MeshTopology
from paramcad.brep.segmentation import Segmentation
from paramcad.primitives import Cylinder, Plane, orthonormal_frame

__all__ = ["FaceGeometry", "EdgeGeometry", "Geometry", "fit_geometry", "wire_crossings", "BARYCENTRIC", "CORNER_MOVE"]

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


def _curve_samples(cf: CurveFit, length: float, step: float = 0.5, cache: dict[Any, Any] | None = None) -> np.ndarray:
    """About one point per ``step`` mm of the curve (9 to 201), (m + 1, 3).

    ``cache``: by the curve object (which the entry keeps alive, so its id is not reused).
    """
    m = int(max(8, min(200, np.ceil(length / step))))
    key = ("samples", id(cf), m)
    if cache is not None and key in cache:
        return cache[key][1]
    x = cf(np.linspace(0.0, 1.0, m + 1))
    if cache is not None:
        cache[key] = (cf, x)
    return x


def _frame_face(topo: MeshTopology, faces: np.ndarray) -> FaceGeometry:
    """A free-form patch's frame (fitted later): area-weighted mean normal, data centroid."""
    n = _outward(topo, faces)
    e1, e2 = orthonormal_frame(n)
    verts = np.unique(topo.faces[faces].reshape(-1))
    c = np.vstack([topo.vertices[verts], topo.centroids[faces]]).mean(axis=0)
    return FaceGeometry("bspline", c, e1, e2, n, -1)


TILTS_DEG = (10.0, 20.0, 30.0, 40.0, 50.0)
"""Tilts from the mean normal of the projection directions tried last for a face whose
chains cross: on a 2,048-point hub cap the last invalid face (min cos 0.81 to its mean
normal, two chains crossing where they leave a shared corner) lost its crossing at 35 deg,
not along the analytic candidates."""


def _loop_points(topo: MeshTopology, seg: Segmentation, p: int) -> np.ndarray:
    """(k, 3) mesh vertices of patch p's boundary loop, in loop order."""
    parts = [seg.borders[b].vertices[:-1] if fw else seg.borders[b].vertices[::-1][:-1] for b, fw in seg.loops[p]]
    return topo.vertices[np.concatenate(parts)]


def _frame_candidates(loop: np.ndarray, normals: np.ndarray, areas: np.ndarray, mean: np.ndarray,
                      iterations: int = 30) -> list[np.ndarray]:
    """Unit projection directions to try for a free-form patch whose chains cross over its
    mean plane, the least tilted from the mean normal first: the boundary loop's Newell
    normal (the direction of its largest projected area), the direction that maximises
    the smallest cosine to the triangle normals (soft-min reweighting), the mean of each
    with the mean normal (those on the mean's side), and 12 directions at each tilt of
    ``TILTS_DEG`` from the mean normal.

    loop : (k, 3) boundary loop vertices, mm; normals : (m, 3) unit triangle normals;
    areas : (m,) mm^2; mean : (3,) unit mean normal.
    """
    newell = 0.5 * np.cross(loop, np.roll(loop, -1, axis=0)).sum(axis=0)
    w = np.asarray(areas, dtype=np.float64).copy()
    d = mean.copy()
    for _ in range(iterations):
        c = normals @ d
        w = w * np.exp(-4.0 * (c - c.min()))
        m = (normals * (w / w.sum())[:, None]).sum(axis=0)
        if np.linalg.norm(m) < 1e-9:
            break
        d = m / np.linalg.norm(m)
    out = []
    for x in (newell, d):
        for y in (x, x / max(np.linalg.norm(x), 1e-300) + mean):
            n = np.linalg.norm(y)
            if n > 1e-9 and (y / n) @ mean > 0.1:
                out.append(y / n)
    e1, e2 = orthonormal_frame(mean)  # then rings of tilts around the mean, smallest first
    for tilt in np.radians(TILTS_DEG):
        for az in np.radians(np.arange(0.0, 360.0, 30.0)):
            out.append(np.cos(tilt) * mean + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * e2))
    return sorted(out, key=lambda n: -float(n @ mean))  # the least tilted first (stable)


def _reframe_crossed(
    topo: MeshTopology,
    seg: Segmentation,
    frames: list[FaceGeometry],
    faces_of: list[np.ndarray],
    bad: set[tuple[int, int]],
    curves: list[CurveFit],
    done: set[int],
) -> bool:
    """Give free-form faces where border curves still cross (all of them chains) another
    projection direction (:func:`_frame_candidates`), the first in which their loop does
    not cross; each face once (``done``). Returns whether a frame changed.

    The mean-plane projection of a patch with steep triangles can fold its boundary at a
    corner although no triangle faces away (a 2,048-point hub cap: the last invalid face,
    90 triangles, a 3-vertex and a 2-vertex chain crossing in its mean plane)."""
    crossed: set[int] = set()
    for a, b in bad:
        sides = {seg.borders[a].left, seg.borders[a].right} & {seg.borders[b].left, seg.borders[b].right}
        crossed |= {int(q) for q in sides if frames[q].kind == "bspline" and q not in done}
    changed = False
    for q in sorted(crossed):
        done.add(q)
        ids = [b for b, _ in seg.loops[q]]
        fr = frames[q]
        if not face_crossings(fr, ids, curves):
            continue
        f = faces_of[q]
        for n in _frame_candidates(_loop_points(topo, seg, q), topo.normals[f], topo.areas[f], fr.normal):
            e1, e2 = orthonormal_frame(n)
            cand = FaceGeometry("bspline", fr.origin, e1, e2, n, -1)
            if not face_crossings(cand, ids, curves):
                frames[q] = cand
                changed = True
                break
    return changed


def fit_geometry(
    topo: MeshTopology,
    seg: Segmentation,
    config: BRepConfig,
    max_repairs: int = 6,
    edge_levels: dict[int, int] | None = None,
    cache: dict[Any, Any] | None = None,
) -> Geometry:
    """Corners, border curves and patch surfaces (module docstring, steps 1-4).

    ``cache`` : border curves, chain neighbourhoods and free-form surface fits by their
    exact inputs (a border's chain, corners, models, level and end tangents; a patch's
    faces and border samples), kept by the caller between refinement rounds: a border
    or patch that a round did not touch is not fitted again (the result is the same to
    the bit). On a 2,048-point bracket the borders were 40 % of the B-Rep time, refitted
    every round.

    Border curves that cross another border of a face they bound (in that
    face's parameter plane) are replaced by their chain's polyline (degree 1),
    which cannot cross another chain. ``edge_levels`` : border id -> starting
    escalation level of :func:`_fit_border` (1 tight, 2 the chain), for
    borders that missed the tolerance in an earlier round.
    """
    vn = _vertex_normals(topo)
    adjacency = vertex_neighbours(topo)
    cpts = _corner_points(topo, seg, vn, adjacency, CORNER_MOVE * config.tolerance, cache)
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
        if models:
            tris.append(None)
        else:
            ck = b"chain" + np.ascontiguousarray(vid, dtype=np.int64).tobytes()
            nb = cache.get(ck) if cache is not None else None
            if nb is None:
                nb = chain_neighbourhood(topo, vid, vn, adjacency)
                if cache is not None:
                    cache[ck] = nb
            tris.append(nb)
    level = np.zeros(len(seg.borders), dtype=np.int64)
    for b, lv in (edge_levels or {}).items():
        level[b] = lv

    def border(i: int, lv: int, tan: tuple[np.ndarray | None, np.ndarray | None] | None = None) -> tuple[CurveFit, float]:
        if cache is None:
            return _fit_border(chains[i], models_of[i], tris[i], config, lv, tan)
        key = _border_key(seg.borders[i].vertices, chains[i], models_of[i], lv, tan)
        if key not in cache:
            cache[key] = _fit_border(chains[i], models_of[i], tris[i], config, lv, tan)
        return cache[key]

    fits = [border(i, int(level[i])) for i in range(len(seg.borders))]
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
            cand = border(b, int(level[b]), (tan[0], tan[1]))
            # a tangent that makes the curve leave its surface is not worth it:
            # the crossing check below catches what the free curve gets wrong
            if cand[1] <= max(_curve_limit(models_of[b], config, int(level[b])), 1.5 * fits[b][1]):
                fits[b] = cand
    reframed: set[int] = set()
    for _ in range(max_repairs):
        bad = wire_crossings(seg, frames, [c for c, _ in fits], cache)
        if not bad:
            break
        touched = set()
        for a, b in bad:
            for e in (a, b):
                if level[e] < 2:
                    touched.add(e)
        if not touched:  # chains that cross: the face's mean plane folds their projection
            if not _reframe_crossed(topo, seg, frames, faces_of, bad, [c for c, _ in fits], reframed):
                break
            continue
        for e in touched:
            level[e] = 2
            fits[e] = border(e, 2)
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
        # the same curve between the same two surfaces moves the same way: by the objects,
        # which come from ``cache`` and stay alive in the entry (a round refits a few patches)
        mkey = ("middle", id(cf), id(out[bd.left]), id(out[bd.right]))
        if cache is not None and mkey in cache:
            if cache[mkey][3] is not None:
                curves[b] = cache[mkey][3]
                moved = True
            continue
        memo = (cf, out[bd.left], out[bd.right])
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
            if cache is not None:
                cache[mkey] = memo + (None,)
            continue
        if cache is not None:
            cache[mkey] = memo + (new,)
        curves[b] = new
        moved = True
    if moved and wire_crossings(seg, frames, curves, cache):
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
    cache: dict[Any, Any] | None = None,
) -> list[FaceGeometry]:
    out: list[FaceGeometry] = []
    for p in range(seg.n_patches):
        if frames[p].kind != "bspline":
            out.append(frames[p])
            continue
        bnd = np.vstack([_curve_samples(curves[b], lengths[b], cache=cache) for b, _ in seg.loops[p]])
        faces = np.asarray(faces_of[p], dtype=np.int64)
        key = hashlib.sha1(faces.tobytes() + np.ascontiguousarray(bnd).tobytes()
                           + np.ascontiguousarray(frames[p].normal, dtype=np.float64).tobytes()).digest()
        if cache is not None and key in cache:
            out.append(cache[key])
            continue
        fg = _bspline_face(topo, faces, bnd, config, frames[p])
        if fg.bound > config.tolerance and len(faces) < 2 * config.min_patch_faces:
            fg = _reframe_small(topo, seg, p, faces, bnd, config, fg)
        if cache is not None:
            cache[key] = fg
        out.append(fg)
    return out


REFRAME_TRIES = 8
"""Projection directions :func:`_reframe_small` tries (the first of ``_frame_candidates``)."""


def _reframe_small(topo: MeshTopology, seg: Segmentation, p: int, faces: np.ndarray, boundary: np.ndarray,
                   config: BRepConfig, fitted: FaceGeometry) -> FaceGeometry:
    """The fit of free-form patch ``p`` (over the tolerance, too small to split) with the smallest
    bound over its mean-normal fit ``fitted`` and the first ``REFRAME_TRIES`` other projection
    directions of :func:`_frame_candidates` (the direction that maximises the smallest cosine to
    its triangles, the loop's Newell normal, tilts): a patch of a few triangles holding a fold of
    the mesh may be a height field over another plane. Kept meshes at 2,048 points (seed 4002):
    flanged bracket 0.114 -> 0.097 mm, faces over 75 -> 69; knob 0.056 mm both, 2 -> 1 over."""
    best = fitted
    for n in _frame_candidates(_loop_points(topo, seg, p), topo.normals[faces], topo.areas[faces],
                               fitted.normal)[:REFRAME_TRIES]:
        e1, e2 = orthonormal_frame(n)
        alt = _bspline_face(topo, faces, boundary, config, FaceGeometry("bspline", fitted.origin, e1, e2, n, -1))
        if alt.bound < best.bound:
            best = alt
    return best
