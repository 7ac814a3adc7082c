"""Laplacian smoothing of the Poisson mesh (paper: 20 iterations, coefficient 0.3).

Thin wrapper over :mod:`trimesh.smoothing` (umbrella Laplacian, equal weights
over the 1-ring). Two methods, both only move vertices (faces, hence topology
and watertightness, are untouched):

``"taubin"`` (default)
    Taubin's lambda|mu filter (Taubin 1995, "A signal processing approach to
    fair surface design"), ``trimesh.smoothing.filter_taubin``: even iterations
    shrink with ``lamb`` (0.3, the paper's coefficient), odd ones inflate with
    ``nu``. Taubin's pass-band condition ``0 < 1/lamb - 1/nu < 0.1`` with
    lamb = 0.3 needs nu in (0.3, 0.3093); we take ``1/nu = 1/lamb - 0.05``
    (nu = 0.3046). 20 iterations = 10 shrink + 10 inflate steps.
``"laplacian"``
    Plain explicit Laplacian, ``filter_laplacian(lamb=0.3, iterations=20,
    volume_constraint=True)``: after every step trimesh rescales the whole mesh
    about its centre of mass to the initial volume. That restores volume
    globally, not locally: on a thin wall it rounds edges and then inflates the
    whole part (measured in ``docs/reconstruct.md``).

Why Taubin is the default: on our test meshes it changed the volume least and
moved the surface least from the truth (table in ``docs/reconstruct.md``).

Iterations (ours: 100 Taubin steps; the paper's 20 are Laplacian steps, each of
which smooths far more than a Taubin pair). What 20 Taubin steps leave on a
2,048-point Poisson mesh is triangle-scale roughness, and the B-Rep, held to
0.05 mm of the mesh, has to follow it. Measured on 14 parts (2 per family,
seeds 4000-4001, 2,048 points, one Poisson mesh each, smoothed from 0): 20 -> 100
steps changed the mean distance mesh -> truth by -2.8 to 0 %, truth -> mesh by
+0.2 to +3.3 %, the volume by -0.02 to -1.6 %, and lowered the Gauss-map area
(what the segmentation's patch budget and normal-spread test read) by 8-13 %.
On the B-Rep of two kept meshes, 100 more steps cut the faces over 0.05 mm by
31 % (knob) and 14 % (mounting bracket) (``docs/benchmarks.md``, session 12).

Kinks (ours): after the smoothing a few faces still turn sharply against all their
neighbours (a 2,048-point bracket: 145 of 90,716 faces more than 35 deg off the mean
normal of their three edge neighbours, at well-shaped triangles: point-like dents and
bumps of the Poisson surface). They set the B-Rep's Hausdorff distance: each of the five
worst mesh vertices of that bracket's B-Rep (0.30-0.53 mm from their own patch's surface)
is a vertex of such a face, where a B-spline height field cannot bend enough.
:func:`despike` takes umbrella steps on the vertices of those faces (and their 1-ring),
measured again after each step, until none is left or the steps run out; the rest of the
mesh does not move. Opt-in (``SmoothingConfig.despike_deg``, 0 = off): on the same four
2,048-point meshes with and without it (35 deg, 8 steps) the B-Rep's Hausdorff distance
fell on two (knob 0.583 -> 0.296 mm, mounting bracket 0.531 -> 0.263 mm) and rose on two
(flanged bracket 0.455 -> 0.920 mm, radome 0.842 -> 1.338 mm), and the count of faces over
0.05 mm hardly moved (-12 % to +1 %): the kinks it leaves are sharp creases that 8 steps
do not round, and the worst vertex moves with the patch layout (``docs/reconstruct.md``).

Guard (ours): umbrella smoothing can fold a sliver triangle of the Poisson mesh
through its neighbours (seen once in three seeds on the 2 mm shell at 25,000
points: 5 intersecting face pairs after Taubin, none before). :func:`untangle`
puts the vertices of intersecting faces, and a growing ring around them, back
where they were before smoothing until no pair intersects.
"""

from __future__ import annotations

import numpy as np

from paramcad.errors import GeometryError

__all__ = ["smooth_mesh", "taubin_nu", "untangle", "kink_angles", "despike"]


def taubin_nu(lamb: float, pass_band: float = 0.05) -> float:
    """The inflate factor nu with ``1/lamb - 1/nu = pass_band`` (Taubin's k_PB)."""
    if not (0 < lamb < 1) or not (0 < pass_band < 1 / lamb):
        raise GeometryError(f"lamb: need 0 < lamb < 1 and 0 < pass_band < 1/lamb, got {lamb}, {pass_band}")
    return 1.0 / (1.0 / lamb - pass_band)


def smooth_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    iterations: int = 20,
    lamb: float = 0.3,
    method: str = "taubin",
    pass_band: float = 0.05,
) -> np.ndarray:
    """Smoothed copy of ``vertices``; faces are unchanged.

    vertices   : (V, 3) float, mm
    faces      : (F, 3) int
    iterations : passes (paper: 20)
    lamb       : smoothing coefficient (paper: 0.3)
    method     : "taubin" or "laplacian" (volume-constrained), see module docstring
    pass_band  : Taubin's k_PB, only for "taubin"
    Returns (V, 3) float64, mm.
    """
    import trimesh

    if method not in ("taubin", "laplacian"):
        raise GeometryError(f"method: expected 'taubin' or 'laplacian', got {method!r}")
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 0):
        raise GeometryError(f"iterations: must be an integer >= 0, got {iterations!r}")
    if not (0 < lamb < 1):
        raise GeometryError(f"lamb: must be in (0, 1), got {lamb}")
    mesh = trimesh.Trimesh(np.array(vertices, dtype=np.float64), np.asarray(faces), process=False)
    if iterations == 0:
        return np.array(mesh.vertices)
    if method == "taubin":
        trimesh.smoothing.filter_taubin(
            mesh, lamb=lamb, nu=taubin_nu(lamb, pass_band), iterations=int(iterations)
        )
    else:
        trimesh.smoothing.filter_laplacian(
            mesh, lamb=lamb, iterations=int(iterations), volume_constraint=True
        )
    out = np.array(mesh.vertices, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise GeometryError("smoothing: produced non-finite vertices")
    return out


def untangle(
    before: np.ndarray, after: np.ndarray, faces: np.ndarray, rounds: int = 4
) -> tuple[np.ndarray, dict]:
    """Revert smoothing locally where it created self-intersections.

    before, after : (V, 3) float, mm, vertices before / after smoothing
    faces         : (F, 3) int
    rounds        : round r reverts the vertices of intersecting faces plus r
                    rings of neighbours; after the last round everything left
                    is reverted only if intersections remain
    Returns (vertices, info) with info keys ``intersecting_pairs`` (found after
    smoothing), ``reverted_vertices`` and ``rounds``.
    """
    from paramcad.reconstruct.checks import self_intersecting_pairs

    f = np.asarray(faces, dtype=np.int64)
    v = np.array(after, dtype=np.float64)
    b = np.asarray(before, dtype=np.float64)
    nv = v.shape[0]
    adj = _vertex_adjacency(f, nv)
    reverted = np.zeros(nv, dtype=bool)
    info = {"intersecting_pairs": 0, "reverted_vertices": 0, "rounds": 0}
    for r in range(rounds + 1):
        pairs = self_intersecting_pairs(v, f)
        if r == 0:
            info["intersecting_pairs"] = int(pairs.shape[0])
        if pairs.shape[0] == 0:
            break
        info["rounds"] = r + 1
        bad = np.zeros(nv, dtype=bool)
        bad[np.unique(f[pairs.ravel()])] = True
        for _ in range(r + 1):
            bad = bad | ((adj @ bad.astype(np.float64)) > 0)
        if r == rounds:
            bad[:] = True
        reverted |= bad
        v[bad] = b[bad]
    info["reverted_vertices"] = int(reverted.sum())
    return v, info


def _vertex_adjacency(faces: np.ndarray, n_vertices: int):
    """(V, V) CSR 0/1 matrix of the mesh's edges (no diagonal)."""
    from scipy.sparse import coo_matrix

    f = np.asarray(faces, dtype=np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    adj = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vertices, n_vertices)).tocsr()
    adj.data[:] = 1.0
    return adj


def kink_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) degrees: angle between each face's normal and the area-weighted mean normal
    of the faces that share an edge with it (0 on a plane; ~30 at a 90 deg crease,
    larger at an isolated dent or bump).

    vertices : (V, 3) float, mm; faces : (F, 3) int, a closed manifold mesh.
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    fn, area, pairs = mesh.face_normals, mesh.area_faces, mesh.face_adjacency
    nb = np.zeros_like(fn)
    np.add.at(nb, pairs[:, 0], fn[pairs[:, 1]] * area[pairs[:, 1], None])
    np.add.at(nb, pairs[:, 1], fn[pairs[:, 0]] * area[pairs[:, 0], None])
    nb /= np.maximum(np.linalg.norm(nb, axis=1), 1e-300)[:, None]
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", fn, nb), -1.0, 1.0)))


def despike(
    vertices: np.ndarray,
    faces: np.ndarray,
    max_kink_deg: float = 35.0,
    lamb: float = 0.5,
    iterations: int = 8,
) -> tuple[np.ndarray, dict]:
    """Flatten the faces whose :func:`kink_angles` exceed ``max_kink_deg`` (module docstring).

    vertices     : (V, 3) float, mm; faces : (F, 3) int (unchanged: topology and
                   watertightness stay)
    max_kink_deg : faces turned more than this against their neighbours are flattened
    lamb         : umbrella step x += lamb (mean of the 1-ring - x) on the vertices of
                   those faces and their 1-ring
    iterations   : at most this many steps; the kinks are measured again before each
    Returns (vertices (V, 3) float64, info) with info keys ``kinks_before``,
    ``kinks_after`` (faces over ``max_kink_deg``), ``steps``, ``moved_vertices`` and
    ``max_move`` (mm).
    """
    if not (0 < max_kink_deg < 180):
        raise GeometryError(f"max_kink_deg: must be in (0, 180) degrees, got {max_kink_deg}")
    if not (0 < lamb <= 1):
        raise GeometryError(f"lamb: must be in (0, 1], got {lamb}")
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 0):
        raise GeometryError(f"iterations: must be an integer >= 0, got {iterations!r}")
    f = np.asarray(faces, dtype=np.int64)
    v0 = np.array(vertices, dtype=np.float64)
    v = v0.copy()
    adj = _vertex_adjacency(f, len(v))
    degree = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)
    moved = np.zeros(len(v), dtype=bool)
    kinks = kink_angles(v, f) > max_kink_deg
    info = {"kinks_before": int(kinks.sum()), "steps": 0}
    for _ in range(int(iterations)):
        if not kinks.any():
            break
        sel = np.zeros(len(v), dtype=bool)
        sel[np.unique(f[kinks])] = True
        sel |= (adj @ sel.astype(np.float64)) > 0
        mean = (adj @ v) / degree[:, None]
        v[sel] += lamb * (mean[sel] - v[sel])
        moved |= sel
        info["steps"] += 1
        kinks = kink_angles(v, f) > max_kink_deg
    if not np.all(np.isfinite(v)):
        raise GeometryError("despike: produced non-finite vertices")
    info.update(kinks_after=int(kinks.sum()), moved_vertices=int(moved.sum()),
                max_move=float(np.linalg.norm(v - v0, axis=1).max(initial=0.0)))
    return v, info
