"""Point-cloud and point-to-mesh metrics: Chamfer, Hausdorff, ICP, sampling floor.

Pure functions over numpy arrays. A point cloud is an ``(n, 3) float`` array in
mm; nearest neighbours come from ``scipy.spatial.cKDTree``, point-to-mesh
distances from libigl's AABB tree (:class:`MeshDistance`). The differentiable
torch versions live in :mod:`paramcad.metrics_torch` and are re-exported here
lazily (``from paramcad.metrics import chamfer_torch`` works, but
``import paramcad.metrics`` does not import torch).

Chamfer forms used everywhere in paramcad (``chamfer`` and ``chamfer_torch``):

* default, mean-L2, mm::

      CD(A, B) = 1/2 * ( 1/|A| sum_a min_b |a - b|  +  1/|B| sum_b min_a |b - a| )

  the *average* of the two one-sided mean Euclidean distances, so that a
  dense sample shifted by a small vector d has CD = |d|;
* ``squared=True``, paper Formula 3, mm^2::

      CD2(A, B) = 1/|A| sum_a min_b |a - b|^2  +  1/|B| sum_b min_a |b - a|^2

  the *sum* of the two one-sided mean squared distances (also the form of
  PointFlow / Yang et al. 2019).

Any Chamfer figure between samples has a floor from sampling alone (two
independent samples of one surface differ); report :func:`sampling_floor`
beside it.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError

__all__ = [
    "as_points",
    "one_sided_distance",
    "one_sided_mean",
    "distance_stats",
    "chamfer",
    "hausdorff",
    "one_sided_hausdorff",
    "point_to_surface",
    "MeshDistance",
    "sample_surface",
    "icp",
    "sampling_floor",
    "sampling_floor_mesh",
    "pairwise_chamfer",
    "mmd_cov_1nna",
    # torch, imported lazily from paramcad.metrics_torch
    "chamfer_torch",
    "one_sided_distance_torch",
]

_TORCH_NAMES = ("chamfer_torch", "one_sided_distance_torch")


def __getattr__(name: str) -> Any:
    """Lazy re-export of the torch metrics (PEP 562): torch loads on first use."""
    if name in _TORCH_NAMES:
        from paramcad import metrics_torch

        return getattr(metrics_torch, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


# ---------------------------------------------------------------- validation


def as_points(x: Any, name: str, dim: int = 3) -> np.ndarray:
    """Check and convert a point cloud.

    Parameters
    ----------
    x : (n, dim) array_like of float, mm
    name : str
        Argument name, used in the error message.

    Returns
    -------
    (n, dim) float64 ndarray, C-contiguous (a view of ``x`` where possible).

    Raises
    ------
    PointCloudError
        ``x`` is not numeric, not of shape (n, dim), empty, or not finite.
    """
    try:
        arr = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PointCloudError(f"{name}: expected an (n, {dim}) float array, got {type(x).__name__}") from exc
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise PointCloudError(f"{name}: expected shape (n, {dim}), got {arr.shape}")
    if arr.shape[0] == 0:
        raise PointCloudError(f"{name}: point cloud is empty (shape {arr.shape})")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(axis=1).sum())
        raise PointCloudError(f"{name}: {bad} of {arr.shape[0]} points are not finite (NaN or inf)")
    return arr


def _as_faces(faces: Any, n_vertices: int, name: str = "faces") -> np.ndarray:
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise PointCloudError(f"{name}: expected a non-empty (f, 3) int array, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise PointCloudError(f"{name}: expected integer vertex indices, got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() >= n_vertices:
        raise PointCloudError(
            f"{name}: vertex indices must lie in [0, {n_vertices - 1}], got [{arr.min()}, {arr.max()}]"
        )
    return arr.astype(np.intp, copy=False)


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


# ------------------------------------------------------ nearest-neighbour core


def _tree(points: np.ndarray) -> cKDTree:
    # unbalanced, non-compact trees build ~40% faster and query ~20% faster here
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def _nn(tree: cKDTree, query: np.ndarray, workers: int = 1) -> np.ndarray:
    dist, _ = tree.query(query, k=1, workers=workers)
    return np.asarray(dist, dtype=np.float64)


def one_sided_distance(a: Any, b: Any, *, workers: int = 1) -> np.ndarray:
    """Distance from every point of ``a`` to its nearest neighbour in ``b``.

    Parameters
    ----------
    a : (n, 3) float, mm
    b : (m, 3) float, mm
    workers : int
        Threads for the KD-tree query (``-1``: all cores).

    Returns
    -------
    (n,) float, mm: ``d_i = min_j |a_i - b_j|``.
    """
    a = as_points(a, "a")
    b = as_points(b, "b")
    return _nn(_tree(b), a, workers)


def one_sided_mean(a: Any, b: Any, squared: bool = False) -> float:
    """One-sided mean nearest-neighbour distance ``1/|A| sum_a min_b |a - b|``.

    a, b : (n, 3), (m, 3) float, mm. Returns mm, or mm^2 with ``squared=True``
    (mean of squared distances).
    """
    d = one_sided_distance(a, b)
    return float(np.mean(d * d) if squared else np.mean(d))


def distance_stats(distances: Any) -> dict[str, float]:
    """Summary of a distance array (e.g. from :func:`one_sided_distance`).

    distances : (n,) float, mm (non-negative, finite).
    Returns ``{"mean", "rms", "median", "p90", "p95", "max"}``, mm.
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 1 or d.size == 0 or not np.isfinite(d).all():
        raise PointCloudError(f"distances: expected a non-empty finite (n,) array, got shape {d.shape}")
    p50, p90, p95 = np.percentile(d, [50.0, 90.0, 95.0])
    return {
        "mean": float(d.mean()),
        "rms": float(np.sqrt(np.mean(d * d))),
        "median": float(p50),
        "p90": float(p90),
        "p95": float(p95),
        "max": float(d.max()),
    }


def _chamfer_from_sides(d_ab: np.ndarray, d_ba: np.ndarray, squared: bool) -> float:
    if squared:
        return float(np.mean(d_ab * d_ab) + np.mean(d_ba * d_ba))
    return float(0.5 * (np.mean(d_ab) + np.mean(d_ba)))


def chamfer(a: Any, b: Any, squared: bool = False, *, workers: int = 1) -> float:
    """Symmetric Chamfer distance between two point clouds.

    Parameters
    ----------
    a : (n, 3) float, mm
    b : (m, 3) float, mm
    squared : bool
        ``False`` (default): mean-L2 form, mm, the **average** of the two
        one-sided mean Euclidean distances::

            CD = 1/2 * (mean_a min_b |a - b| + mean_b min_a |b - a|)

        so CD(X, X + d) = |d| for a dense sample X shifted by a small d
        (exactly |d| when d is normal to a planar sample).
        ``True``: paper Formula 3, mm^2, the **sum** of the two one-sided means
        of squared distances::

            CD2 = mean_a min_b |a - b|^2 + mean_b min_a |b - a|^2

    workers : int
        Threads for the KD-tree queries.

    Returns
    -------
    float, mm (or mm^2 when ``squared``). Symmetric, >= 0, 0 iff the clouds hold
    the same set of points.
    """
    a = as_points(a, "a")
    b = as_points(b, "b")
    return _chamfer_from_sides(_nn(_tree(b), a, workers), _nn(_tree(a), b, workers), squared)


def one_sided_hausdorff(a: Any, b: Any) -> float:
    """Directed Hausdorff distance ``max_a min_b |a - b|``, mm (a, b: (n, 3), (m, 3) mm)."""
    return float(one_sided_distance(a, b).max())


def hausdorff(a: Any, b: Any) -> float:
    """Symmetric Hausdorff distance, mm: ``max(h(a, b), h(b, a))``.

    a, b : (n, 3), (m, 3) float, mm; ``h`` is :func:`one_sided_hausdorff`.
    """
    a = as_points(a, "a")
    b = as_points(b, "b")
    return float(max(_nn(_tree(b), a).max(), _nn(_tree(a), b).max()))


# ------------------------------------------------------------ point to mesh


def _sample_triangles(tri: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    from paramcad.errors import GeometryError
    from paramcad.sampling import sample_triangles

    try:
        return sample_triangles(tri, n, rng)[0]
    except GeometryError:
        raise PointCloudError("faces: the mesh has zero surface area") from None


def sample_surface(vertices: Any, faces: Any, n: int, rng: np.random.Generator | int | None = 0) -> np.ndarray:
    """Uniform-by-area random sample of a triangle mesh surface.

    Parameters
    ----------
    vertices : (v, 3) float, mm
    faces : (f, 3) int, indices into ``vertices``
    n : int, number of points
    rng : numpy Generator or seed; the same seed gives the same points.

    Returns
    -------
    (n, 3) float, mm: a face is drawn with probability proportional to its area,
    then a point uniformly inside it (``sqrt`` barycentric trick, Osada 2002).
    """
    v = as_points(vertices, "vertices")
    f = _as_faces(faces, len(v))
    n = _positive_int(n, "n")
    return _sample_triangles(v[f], n, np.random.default_rng(rng))


class MeshDistance:
    """Exact unsigned distances from points to one triangle mesh, its tree built once.

    libigl's axis-aligned bounding-box tree (``igl.AABB``, float64): the
    distance to the nearest triangle, exact to the triangle (not to a sample);
    zero-area triangles count as their edges. Build one per mesh and call it
    for every batch of points (a B-Rep check asks the same mesh each round).

    Parameters
    ----------
    vertices : (v, 3) float, mm
    faces : (f, 3) int, indices into ``vertices``
    """

    def __init__(self, vertices: Any, faces: Any) -> None:
        import igl

        self.vertices = np.ascontiguousarray(as_points(vertices, "vertices"), dtype=np.float64)
        self.faces = np.ascontiguousarray(_as_faces(faces, len(self.vertices)), dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)

    def closest(self, points: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances (n,) mm, nearest triangles (n,) int and nearest points (n, 3) mm."""
        p = np.ascontiguousarray(as_points(points, "points"), dtype=np.float64)
        sq, tri, near = self._tree.squared_distance(self.vertices, self.faces, p)
        return np.sqrt(np.maximum(sq, 0.0)), np.asarray(tri, dtype=np.intp), near

    def __call__(self, points: Any) -> np.ndarray:
        """(n,) mm: ``min_T dist(p, T)`` over the mesh's triangles for (n, 3) mm points."""
        return self.closest(points)[0]


def point_to_surface(points: Any, vertices: Any, faces: Any) -> np.ndarray:
    """Exact unsigned distance from points to a triangle mesh.

    Parameters
    ----------
    points : (n, 3) float, mm
    vertices : (v, 3) float, mm
    faces : (f, 3) int, indices into ``vertices``

    Returns
    -------
    (n,) float, mm: ``min_T dist(p, T)`` over all triangles, exact to the
    triangle (not to a sample), by :class:`MeshDistance` (libigl's AABB tree;
    on a 478,640-face mesh and 252,000 points 1.8 s against 11.2 s for
    paramcad's earlier KD-tree candidate search, equal to 3e-14 mm).
    Several batches against one mesh: build a :class:`MeshDistance` once.
    """
    return MeshDistance(vertices, faces)(points)


# ----------------------------------------------------------------------- ICP


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Proper rigid transform (4, 4) minimising sum |R src + t - dst|^2 (Kabsch 1976)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T)) or 1.0])  # no reflection
    r = vt.T @ s @ u.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, cd - r @ cs
    return out


def _apply(transform: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ transform[:3, :3].T + transform[:3, 3]


def _icp_run(
    src: np.ndarray, tree: cKDTree, target: np.ndarray, init: np.ndarray, max_iter: int, tol: float
) -> tuple[np.ndarray, float]:
    transform, prev = init, np.inf
    for it in range(max_iter + 1):
        # 1. correspondences: nearest target point of each transformed source point
        d, idx = tree.query(_apply(transform, src), k=1)
        rms = float(np.sqrt(np.mean(d * d)))
        # 2. stop when the RMS residual changes by no more than tol (mm)
        if abs(prev - rms) <= tol or it == max_iter:
            break
        prev = rms
        # 3. best proper rigid motion of the *original* source onto them (Kabsch)
        transform = _kabsch(src, target[idx])
    return transform, rms


def _pca_frame(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = x.mean(axis=0)
    _, vec = np.linalg.eigh((x - c).T @ (x - c) / len(x))
    vec = vec[:, ::-1]  # principal axes, largest variance first
    if np.linalg.det(vec) < 0:
        vec[:, 2] = -vec[:, 2]
    return c, vec


def icp(
    source: Any,
    target: Any,
    max_iter: int = 50,
    tol: float = 1e-6,
    init: Any = None,
    *,
    prealign: bool = False,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Rigid point-to-point ICP (Besl & McKay 1992) with Kabsch/SVD steps.

    Parameters
    ----------
    source : (n, 3) float, mm, the cloud that moves
    target : (m, 3) float, mm
    max_iter : int, iterations per start
    tol : float, mm: stop when the RMS residual changes by no more than this
    init : (4, 4) float, optional, initial rigid transform (default identity)
    prealign : bool
        Start from the PCA frames instead: align source principal axes to
        target ones for each of the 4 proper-rotation sign flips
        (diag(1,1,1), (1,-1,-1), (-1,1,-1), (-1,-1,1)), run ICP from each and
        keep the lowest RMS (first one on ties). Not combined with ``init``.

    Returns
    -------
    transform : (4, 4) float, proper rigid (det R = +1), maps source to target
    aligned : (n, 3) float, mm, ``source`` transformed
    rms : float, mm, RMS nearest-neighbour distance of ``aligned`` to ``target``

    Deterministic: no random choices. Converges to a local minimum; use
    ``prealign`` for large initial rotations of clouds with distinct principal
    variances.
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    max_iter = _positive_int(max_iter, "max_iter")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a finite number >= 0, got {tol!r}")
    tree = _tree(tgt)
    if init is not None and prealign:
        raise ValueError("icp: give either init or prealign=True, not both")
    if prealign:
        cs, fs = _pca_frame(src)
        ct, ft = _pca_frame(tgt)
        starts = []
        for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
            r = ft @ np.diag(signs) @ fs.T
            t0 = np.eye(4)
            t0[:3, :3], t0[:3, 3] = r, ct - r @ cs
            starts.append(t0)
    elif init is None:
        starts = [np.eye(4)]
    else:
        t0 = np.asarray(init, dtype=np.float64)
        if t0.shape != (4, 4) or not np.isfinite(t0).all():
            raise ValueError(f"init must be a finite (4, 4) transform, got shape {t0.shape}")
        r = t0[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("init: the 3x3 block must be a proper rotation")
        starts = [t0]
    best_t, best_rms = starts[0], np.inf
    for t0 in starts:
        t, rms = _icp_run(src, tree, tgt, t0, max_iter, float(tol))
        if rms < best_rms:
            best_t, best_rms = t, rms
    return best_t, _apply(best_t, src), float(best_rms)


# ------------------------------------------------------------ sampling floor


def sampling_floor(
    sample_fn: Callable[[int, np.random.Generator], Any],
    n: int,
    trials: int = 5,
    seed: int = 0,
    squared: bool = False,
) -> tuple[float, float]:
    """Chamfer distance between two independent n-point samples of one surface.

    Parameters
    ----------
    sample_fn : callable ``(n, rng) -> (n, 3) float, mm``
        Draws n points of the surface using the given numpy Generator.
    n : int, points per sample
    trials : int, number of independent pairs
    seed : int, seed of the Generator passed to every ``sample_fn`` call
    squared : bool, Chamfer form (see :func:`chamfer`)

    Returns
    -------
    (mean, std) of :func:`chamfer` over the trials, mm (mm^2 if squared); std
    is the sample standard deviation (ddof=1), 0.0 for one trial.
    A Chamfer distance between a result and its ground truth at n points is
    only meaningful relative to this floor.
    """
    n = _positive_int(n, "n")
    trials = _positive_int(trials, "trials")
    rng = np.random.default_rng(seed)
    values = np.empty(trials)
    for i in range(trials):
        a = as_points(sample_fn(n, rng), "sample_fn output")
        b = as_points(sample_fn(n, rng), "sample_fn output")
        if len(a) != n or len(b) != n:
            raise PointCloudError(f"sample_fn output: expected {n} points, got {len(a)} and {len(b)}")
        values[i] = chamfer(a, b, squared=squared)
    std = float(values.std(ddof=1)) if trials > 1 else 0.0
    return float(values.mean()), std


def sampling_floor_mesh(
    vertices: Any, faces: Any, n: int, trials: int = 5, seed: int = 0, squared: bool = False
) -> tuple[float, float]:
    """:func:`sampling_floor` for a triangle mesh sampled uniformly by area.

    vertices : (v, 3) float, mm; faces : (f, 3) int. Other arguments and the
    result as in :func:`sampling_floor`; samples come from :func:`sample_surface`.
    """
    v = as_points(vertices, "vertices")
    f = _as_faces(faces, len(v))
    tri = v[f]
    return sampling_floor(lambda k, rng: _sample_triangles(tri, k, rng), n, trials, seed, squared)


# ---------------------------------------------------- distribution metrics


def pairwise_chamfer(
    clouds_a: Sequence[Any],
    clouds_b: Sequence[Any] | None = None,
    squared: bool = False,
    *,
    workers: int = 1,
) -> np.ndarray:
    """Matrix of Chamfer distances between two lists of clouds.

    Parameters
    ----------
    clouds_a : list of (n_i, 3) float, mm
    clouds_b : list of (m_j, 3) float, mm, optional; ``None`` means
        ``clouds_a`` itself (only the upper triangle is computed, the diagonal
        is 0).
    squared : bool, Chamfer form (see :func:`chamfer`)

    Returns
    -------
    (len(a), len(b)) float, mm (mm^2 if squared). One KD-tree is built per
    cloud and reused for all its pairs.
    """
    a = [as_points(c, f"clouds_a[{i}]") for i, c in enumerate(clouds_a)]
    if not a:
        raise PointCloudError("clouds_a: empty list of clouds")
    ta = [_tree(c) for c in a]
    if clouds_b is None:
        out = np.zeros((len(a), len(a)))
        for i in range(len(a)):
            for j in range(i + 1, len(a)):
                out[i, j] = out[j, i] = _chamfer_from_sides(
                    _nn(ta[j], a[i], workers), _nn(ta[i], a[j], workers), squared
                )
        return out
    b = [as_points(c, f"clouds_b[{j}]") for j, c in enumerate(clouds_b)]
    if not b:
        raise PointCloudError("clouds_b: empty list of clouds")
    tb = [_tree(c) for c in b]
    out = np.empty((len(a), len(b)))
    for i in range(len(a)):
        for j in range(len(b)):
            out[i, j] = _chamfer_from_sides(_nn(tb[j], a[i], workers), _nn(ta[i], b[j], workers), squared)
    return out


def mmd_cov_1nna(
    generated: Sequence[Any],
    reference: Sequence[Any],
    squared: bool = False,
    *,
    workers: int = 1,
    return_matrices: bool = False,
) -> dict[str, Any]:
    """MMD-CD, COV-CD and 1-NNA-CD of a generated set against a reference set.

    Definitions of PointFlow (Yang et al. 2019, sec. 5.1), with D = :func:`chamfer`,
    S_g the generated and S_r the reference clouds:

    * ``mmd_cd`` = 1/|S_r| sum_{Y in S_r} min_{X in S_g} D(X, Y): how close each
      reference shape is to something generated (fidelity), mm (mm^2 if squared).
    * ``cov_cd`` = |{argmin_{Y in S_r} D(X, Y) : X in S_g}| / |S_r|: fraction of
      reference shapes that are the nearest neighbour of some generated shape
      (coverage), in [0, 1].
    * ``1nna_cd``: leave-one-out accuracy of the 1-nearest-neighbour classifier
      over S_g u S_r, (sum_{X in S_g} 1[N_X in S_g] + sum_{Y in S_r} 1[N_Y in S_r])
      / (|S_g| + |S_r|), N_Z the nearest other cloud; 0.5 is ideal, 1.0 means
      the sets are told apart perfectly. Ties go to the lower index in the
      order (generated..., reference...).

    Parameters
    ----------
    generated : list of (n_i, 3) float, mm (at least 1; 1-NNA needs |S_g|+|S_r| >= 3)
    reference : list of (m_j, 3) float, mm
    squared : bool
        Chamfer form. PointFlow's published numbers use ``squared=True`` on
        normalised clouds; the default is the mean-L2 form in mm.
    return_matrices : bool
        Also return ``"d_gr"``, ``"d_gg"``, ``"d_rr"``, the Chamfer matrices.

    Returns
    -------
    dict with float ``"mmd_cd"``, ``"cov_cd"``, ``"1nna_cd"`` (and the matrices).

    Cost: |S_g||S_r| + |S_g|(|S_g|-1)/2 + |S_r|(|S_r|-1)/2 Chamfer pairs, each
    two KD-tree queries (~1 ms at 2,048 points), trees built once per cloud.
    """
    gen = list(generated)
    ref = list(reference)
    if not gen:
        raise PointCloudError("generated: empty list of clouds")
    if not ref:
        raise PointCloudError("reference: empty list of clouds")
    if len(gen) + len(ref) < 3:
        raise PointCloudError("generated, reference: 1-NNA needs at least 3 clouds in total")
    gen = [as_points(c, f"generated[{i}]") for i, c in enumerate(gen)]
    ref = [as_points(c, f"reference[{j}]") for j, c in enumerate(ref)]
    d_gr = pairwise_chamfer(gen, ref, squared, workers=workers)
    d_gg = pairwise_chamfer(gen, None, squared, workers=workers)
    d_rr = pairwise_chamfer(ref, None, squared, workers=workers)

    mmd = float(d_gr.min(axis=0).mean())
    cov = float(len(np.unique(d_gr.argmin(axis=1))) / len(ref))

    ng = len(gen)
    full = np.block([[d_gg, d_gr], [d_gr.T, d_rr]])
    np.fill_diagonal(full, np.inf)  # leave one out
    nearest = full.argmin(axis=1)
    is_gen = np.arange(len(full)) < ng
    nna = float(np.mean(is_gen[nearest] == is_gen))

    out: dict[str, Any] = {"mmd_cd": mmd, "cov_cd": cov, "1nna_cd": nna}
    if return_matrices:
        out.update(d_gr=d_gr, d_gg=d_gg, d_rr=d_rr)
    return out
