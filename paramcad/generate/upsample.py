"""From the 2,048-point base cloud to 1,000-25,000 points that stay on its surface.

The denoiser is trained and sampled at the paper's N = 2048. Denser clouds
(reconstruction wants up to 25,000 points) are made from the base:

* fewer points than the base: farthest-point sampling (``farthest_point_sample``)
* more: ``densify``, local surface interpolation:

  1. For every base point p_i: k_fit nearest neighbours, local PCA frame
     (normal n_i = least-variance direction; Hoppe et al. 1992), and a
     least-squares quadric height field h_i(a, b) = c0 + c1 a + c2 b + c3 a^2
     + c4 ab + c5 b^2 over the neighbours' tangent coordinates (a, b).
  2. A new point is drawn uniformly in a triangle (p_i, p_j, p_k) of p_i and
     two of its k_tri nearest neighbours, chosen among the triangles whose
     plane agrees (within ``max_normal_angle_deg``) with the PCA normals of
     all three corners (from k_normal neighbours), so that triangles do not
     cut across sharp edges. Where none qualifies (corners, thin walls) the
     point goes on the first half of the segment to the nearest neighbour.
  3. It is moved along n_i onto h_i when the quadric fits its neighbourhood
     (RMS residual <= ``smooth_tol`` x local spacing); at edges and corners,
     where it does not, the point stays in the triangle, whose distance to the
     surface is bounded by the neighbour spacing.

  The base points are kept, the new ones follow, each base point seeding
  ``(n_out - N) / N`` of them (so density follows the base).

``sample_dense`` runs ``sample`` for the base and resamples it; with
``refine_t`` it then runs the sampling schedule's final low-noise DDIM steps
(those at timesteps <= ``refine_t``) on the dense cloud, noised to that level,
so a trained model can pull the interpolated points onto its learned surface.
The geometric path is tested against analytic surfaces
(tests/test_generate_upsample.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from paramcad.errors import PointCloudError
from paramcad.generate.conditioning import Condition
from paramcad.generate.sampling import (EpsModel, SampleOutput, SamplingError, _coord_scale, _EvalMode, guided_eps,
                                        sample)
from paramcad.generate.schedulers import DDIMScheduler

__all__ = ["farthest_point_sample", "densify", "resample", "sample_dense", "MIN_POINTS", "MAX_POINTS"]

MIN_POINTS = 1_000
MAX_POINTS = 25_000


def _as_points(points: Any, name: str = "points") -> np.ndarray:
    arr = np.asarray(points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PointCloudError(f"{name} must be (n, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise PointCloudError(f"{name} is empty")
    if not np.isfinite(arr).all():
        raise PointCloudError(f"{name} holds non-finite coordinates")
    return arr


def farthest_point_sample(points: Any, n: int, seed: int = 0) -> np.ndarray:
    """Indices (n,) of a farthest-point subset of ``points`` (m, 3), starting at a seeded random point."""
    P = _as_points(points)
    m = P.shape[0]
    if not 1 <= n <= m:
        raise PointCloudError(f"cannot pick {n} of {m} points")
    rng = np.random.default_rng(seed)
    idx = np.empty(n, dtype=np.int64)
    idx[0] = rng.integers(m)
    d2 = np.sum((P - P[idx[0]]) ** 2, axis=1)
    for i in range(1, n):
        idx[i] = int(np.argmax(d2))
        d2 = np.minimum(d2, np.sum((P - P[idx[i]]) ** 2, axis=1))
    return idx


def _local_frames(P: np.ndarray, nbr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids (N,3), frames (N,3,3) rows [u, v, n] from PCA of each neighbourhood."""
    Q = P[nbr]  # (N, k, 3)
    mu = Q.mean(axis=1)
    X = Q - mu[:, None]
    C = np.einsum("nki,nkj->nij", X, X) / Q.shape[1]
    _, vecs = np.linalg.eigh(C)  # ascending eigenvalues; columns are eigenvectors
    frames = np.stack([vecs[:, :, 2], vecs[:, :, 1], vecs[:, :, 0]], axis=1)  # u (largest), v, n (smallest)
    return mu, frames, X


def densify(
    points_mm: Any,
    n_out: int,
    k_fit: int = 16,
    k_tri: int = 8,
    k_normal: int = 6,
    smooth_tol: float = 0.05,
    max_normal_angle_deg: float = 30.0,
    seed: int = 0,
) -> np.ndarray:
    """(N, 3) mm -> (n_out, 3) mm, n_out >= N: the base points, then interpolated surface points.

    See the module docstring for the method. Deterministic for a given seed.
    """
    from scipy.spatial import cKDTree

    P = _as_points(points_mm, "points_mm")
    N = P.shape[0]
    if isinstance(n_out, bool) or not isinstance(n_out, (int, np.integer)) or n_out < N:
        raise PointCloudError(f"densify needs n_out >= the {N} base points, got {n_out!r}")
    if N < 7:
        raise PointCloudError(f"densify needs at least 7 base points for the local quadric fits, got {N}")
    n_new = int(n_out) - N
    if n_new == 0:
        return P.copy()
    k_fit = min(k_fit, N)
    k_tri = min(k_tri, N - 1)
    k_normal = min(k_normal, N)
    tree = cKDTree(P)
    d_fit, nbr = tree.query(P, k=k_fit)
    # 1. Local frames and quadric fits (batched least squares, small ridge).
    mu, F, X = _local_frames(P, nbr)
    L = np.einsum("nkj,nij->nki", X, F)  # local coords (a, b, h) of the neighbours
    a, b, h = L[..., 0], L[..., 1], L[..., 2]
    spacing = np.maximum(np.median(d_fit[:, 1:], axis=1), 1e-12)  # local neighbour distance, mm
    s = spacing[:, None]
    A = np.stack([np.ones_like(a), a / s, b / s, (a / s) ** 2, (a / s) * (b / s), (b / s) ** 2], axis=-1)
    AtA = np.einsum("nki,nkj->nij", A, A) + 1e-6 * np.eye(6)
    coef = np.linalg.solve(AtA, np.einsum("nki,nk->ni", A, h)[..., None])[..., 0]  # (N, 6)
    resid = np.sqrt(np.mean((np.einsum("nki,ni->nk", A, coef) - h) ** 2, axis=1))
    smooth = resid <= smooth_tol * spacing
    # 2. Triangles (p_i, p_j, p_k) over pairs of p_i's k_tri nearest neighbours whose
    #    plane agrees with the PCA normals (k_normal neighbours) of all three corners.
    _, knn = tree.query(P, k=max(k_normal, 3))
    normals = _local_frames(P, knn)[1][:, 2]
    _, tri_nbr = tree.query(P, k=k_tri + 1)
    tri_nbr = tri_nbr[:, 1:]
    pairs = np.array([(x, y) for x in range(k_tri) for y in range(x + 1, k_tri)], dtype=np.int64)
    pj, pk = P[tri_nbr[:, pairs[:, 0]]], P[tri_nbr[:, pairs[:, 1]]]  # (N, n_pairs, 3)
    tri_n = np.cross(pj - P[:, None], pk - P[:, None])
    area2 = np.linalg.norm(tri_n, axis=-1)
    tri_n = tri_n / np.maximum(area2, 1e-300)[..., None]
    cos_max = np.cos(np.radians(max_normal_angle_deg))
    ok = area2 > 1e-12 * spacing[:, None] ** 2
    for nv in (normals[:, None], normals[tri_nbr[:, pairs[:, 0]]], normals[tri_nbr[:, pairs[:, 1]]]):
        ok &= np.abs(np.einsum("npi,npi->np", tri_n, nv)) >= cos_max
    rng = np.random.default_rng(seed)
    seeds = np.concatenate([np.repeat(np.arange(N), n_new // N), rng.permutation(N)[: n_new % N]])
    w = ok[seeds] + 1e-12
    keys = np.log(w) - np.log(-np.log(rng.random(w.shape)))  # Gumbel-max: a uniform choice among valid pairs
    pick = np.argmax(keys, axis=1)
    j = tri_nbr[seeds, pairs[pick, 0]]
    k = tri_nbr[seeds, pairs[pick, 1]]
    r1, r2 = rng.random(n_new), rng.random(n_new)
    flip = r1 + r2 > 1.0
    r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
    # no valid triangle (a corner, a thin wall): stay on the first half of the segment to the nearest neighbour
    lone = ~ok[seeds].any(axis=1)
    j[lone] = tri_nbr[seeds[lone], 0]
    r1[lone], r2[lone] = 0.5 * rng.random(int(lone.sum())), 0.0
    q = P[seeds] + r1[:, None] * (P[j] - P[seeds]) + r2[:, None] * (P[k] - P[seeds])
    # 3. Onto the seed's quadric where it fits.
    Fi = F[seeds]
    loc = np.einsum("nij,nj->ni", Fi, q - mu[seeds])
    si = spacing[seeds]
    aa, bb = loc[:, 0] / si, loc[:, 1] / si
    basis = np.stack([np.ones_like(aa), aa, bb, aa**2, aa * bb, bb**2], axis=-1)
    h_fit = np.einsum("ni,ni->n", basis, coef[seeds])
    proj = mu[seeds] + loc[:, 0, None] * Fi[:, 0] + loc[:, 1, None] * Fi[:, 1] + h_fit[:, None] * Fi[:, 2]
    new = np.where(smooth[seeds][:, None], proj, q)
    return np.concatenate([P, new], axis=0)


def resample(points_mm: Any, n_out: int, seed: int = 0, **densify_kw: Any) -> np.ndarray:
    """(N, 3) mm -> (n_out, 3) mm: farthest-point subset if n_out <= N, else ``densify``."""
    P = _as_points(points_mm, "points_mm")
    if isinstance(n_out, bool) or not isinstance(n_out, (int, np.integer)) or n_out < 1:
        raise PointCloudError(f"n_out must be a positive int, got {n_out!r}")
    if n_out == P.shape[0]:
        return P.copy()
    if n_out < P.shape[0]:
        return P[farthest_point_sample(P, int(n_out), seed=seed)]
    return densify(P, int(n_out), seed=seed, **densify_kw)


def sample_dense(
    model: EpsModel,
    scheduler: DDIMScheduler,
    cond: Condition | None = None,
    n_points: int = 25_000,
    base_points: int = 2048,
    refine_t: int | None = None,
    seed: int = 0,
    generator: torch.Generator | None = None,
    **sample_kw: Any,
) -> tuple[np.ndarray, SampleOutput]:
    """Sample a ``base_points`` cloud per condition, then resample it to ``n_points``.

    Returns ((B, n_points, 3) float64 mm, the base ``SampleOutput``).
    refine_t : if given (e.g. 20), the dense cloud is noised to the largest
        timestep <= ``refine_t`` of the sampling schedule and denoised with the
        schedule's remaining DDIM steps (no Formula 10 correction there).
    ``sample_kw`` go to ``sample`` (steps, guidance_scale, correction, ...).
    """
    if isinstance(n_points, bool) or not isinstance(n_points, int) or not MIN_POINTS <= n_points <= MAX_POINTS:
        raise SamplingError(f"n_points must be an int in [{MIN_POINTS}, {MAX_POINTS}], got {n_points!r}")
    base = sample(model, scheduler, cond, n_points=base_points, generator=generator, **sample_kw)
    dense = np.stack([resample(p, n_points, seed=seed + i) for i, p in enumerate(base.points_mm.cpu().numpy())])
    if refine_t is None:
        return dense, base
    if isinstance(refine_t, bool) or not isinstance(refine_t, int) or not 0 <= refine_t < scheduler.num_train_timesteps:
        raise SamplingError(f"refine_t must be a timestep in [0, {scheduler.num_train_timesteps - 1}], got {refine_t!r}")
    scheduler.set_timesteps(sample_kw.get("steps", 200))
    tail = [int(t) for t in scheduler.timesteps if int(t) <= refine_t]
    if not tail:
        raise SamplingError(f"no timestep of the {scheduler.num_inference_steps}-step schedule is <= refine_t={refine_t}")
    scale = _coord_scale(model, sample_kw.get("coord_scale_mm"))
    guidance = float(sample_kw.get("guidance_scale", 1.0))
    x = torch.as_tensor(dense / scale, dtype=torch.float32)
    x = scheduler.add_noise(x, torch.randn(x.shape, generator=generator), tail[0])
    with torch.no_grad(), _EvalMode(model):
        for t in tail:
            x = scheduler.step(guided_eps(model, x, t, cond, guidance), t, x)
    return (x * scale).numpy().astype(np.float64), base
