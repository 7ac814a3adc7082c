"""Tangent-disc densification of sparse clouds before screened Poisson (ours, not in the paper).

Why. Screened Poisson keeps the two skins of a thin wall apart only where its
octree cells are finer than about half the wall. With Kazhdan's ~1.5 samples
per cell, a cloud whose spacing is near the wall thickness (2,048 points on the
families' 1.5-2 mm walls: median spacing 1.5-2.3 mm) gets cells as coarse as
its spacing; the skins' opposite normals cancel in them and the wall tears
into tentacles and holes. Measured on seven family parts at 2,048 points,
mean distance from the true surface samples to the mesh (what the mesh
misses), PCA normals: 0.82-4.1 mm without densification, 0.27-0.83 mm with it
(``docs/reconstruct.md``). The exact normals do not cure it (knob 0.62 mm,
device shell 7.2 mm without; 0.13 / 0.60 mm with).

What. Every point ``p`` with unit normal ``n`` gets ``m`` new points on a circle
of radius ``r(p)`` in its tangent plane, with the same normal::

    m    = ceil(target_points / n_points) - 1          (0: the cloud is returned as is)
    r(p) = radius_factor * d_k(p),  capped at max_radius * median spacing

where ``d_k`` is the distance to the ``same_side_rank``-th nearest neighbour on
the SAME side: normal agreement ``n . n_j > 0.5`` and within the tangent slab
``|n . (p_j - p)| < 0.5 |p_j - p|``. Neighbours on the other skin of a thin
wall therefore never shrink the disc, and the discs of one skin cover the gaps
between its own samples. Each circle starts at its own golden-angle phase so
that the new points form no grid.

Error. The new points lie in the tangent plane: off a surface of curvature
``kappa`` by about ``kappa r^2 / 2`` (0.05 mm for r = 1 mm on a 10 mm radius);
the screened Poisson fit averages them with the original points.
Pure numpy/scipy; never moves or removes an input point (they come first).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from paramcad.reconstruct.outliers import validate_normals, validate_points

__all__ = ["same_side_radii", "densify_points"]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))  # golden angle, rad


def _inputs(points: object, normals: object) -> tuple[np.ndarray, np.ndarray]:
    p = validate_points(points, "points", min_points=2)
    return p, validate_normals(normals, p)


def same_side_radii(
    points: object,
    normals: object,
    neighbours: int = 16,
    rank: int = 3,
    radius_factor: float = 0.6,
    max_radius: float = 3.0,
) -> np.ndarray:
    """Disc radius of every point, mm (see the module docstring).

    points : (n, 3) float, mm; normals : (n, 3) float (normalised here).
    neighbours : kNN candidates searched; rank : the same-side neighbour whose
    distance sets the disc (a point with fewer same-side neighbours uses its
    ``rank``-th neighbour of any side); max_radius : cap, x median spacing.
    Returns (n,) float, mm, > 0 for distinct points.
    """
    p, n = _inputs(points, normals)
    if not 1 <= rank <= neighbours:
        raise ValueError(f"rank must be in [1, neighbours={neighbours}], got {rank}")
    k = min(neighbours, len(p) - 1)
    rank = min(rank, k)
    d, idx = cKDTree(p).query(p, k + 1)
    d, idx = d[:, 1:], idx[:, 1:]
    agree = np.einsum("ij,ikj->ik", n, n[idx]) > 0.5
    off = np.abs(np.einsum("ij,ikj->ik", n, p[idx] - p[:, None, :]))
    same = agree & (off < 0.5 * d)
    ds = np.sort(np.where(same, d, np.inf), axis=1)[:, rank - 1]
    ds = np.where(np.isfinite(ds), ds, d[:, rank - 1])
    spacing = float(np.median(d[:, 0]))
    return np.minimum(radius_factor * ds, max_radius * spacing)


def densify_points(
    points: object,
    normals: object,
    target_points: int = 16_384,
    neighbours: int = 16,
    rank: int = 3,
    radius_factor: float = 0.6,
    max_radius: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Add tangent-disc points until the cloud has at least ``target_points``.

    points : (n, 3) float, mm; normals : (n, 3) float, oriented (normalised here).
    Returns ((N, 3) points, (N, 3) unit normals) with the n inputs first and
    N = n * ceil(target_points / n) (N = n when n >= target_points).
    Other arguments: see :func:`same_side_radii`.
    """
    p, n = _inputs(points, normals)
    if target_points < 1:
        raise ValueError(f"target_points must be >= 1, got {target_points}")
    m = math.ceil(target_points / len(p)) - 1
    if m <= 0:
        return p, n
    r = same_side_radii(p, n, neighbours, rank, radius_factor, max_radius)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    phase = _GOLDEN * np.arange(len(p))
    new = [p]
    for j in range(m):
        theta = phase + 2.0 * math.pi * j / m
        new.append(p + r[:, None] * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2))
    return np.vstack(new), np.tile(n, (m + 1, 1))
