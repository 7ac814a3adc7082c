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

Where. With ``quadric=True`` (the default) each disc follows the local
height field h(u, v) = a u^2 + b u v + c v^2 of the same-side neighbours
(least squares in the point's tangent frame, ``local_quadrics``): the new
point is p + u e1 + v e2 + h(u, v) n, with the normal of that height field.
In the tangent plane (``quadric=False``) a disc point sits off a surface of
curvature ``kappa`` by about ``kappa r^2 / 2`` (0.05 mm for r = 1 mm on a
10 mm radius), always on the convex side, and Poisson's surface moves out
with it: +0.4 % volume on a 2,048-point sphere, +1.3 % on a torus
(``docs/reconstruct.md``). The quadric leaves the error of a second-order
fit. A fit whose curvature would bend the disc by more than ``max_bend``
rad is scaled back to it (a sharp rim, too few neighbours, noise): with 0.5
rad the discs at the rims of thin walls curved towards the other skin and
Poisson opened more tunnels (genus +7 % on 65 family parts at 2,048 points);
with 0.15 rad it is that of flat discs (21 parts, 3 per family: mean 16.3
against 16.7 flat and 17.6 at 0.5 rad), and a disc of radius r bends by at
most 0.075 r.
Pure numpy/scipy; never moves or removes an input point (they come first).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from paramcad.reconstruct.outliers import validate_normals, validate_points

__all__ = ["same_side_radii", "local_quadrics", "densify_points"]

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))  # golden angle, rad


def _inputs(points: object, normals: object) -> tuple[np.ndarray, np.ndarray]:
    p = validate_points(points, "points", min_points=2)
    return p, validate_normals(normals, p)


def _same_side(p: np.ndarray, n: np.ndarray, neighbours: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """kNN distances (n, k), indices (n, k) and the same-side mask (n, k), self excluded."""
    k = min(neighbours, len(p) - 1)
    d, idx = cKDTree(p).query(p, k + 1)
    d, idx = d[:, 1:], idx[:, 1:]
    agree = np.einsum("ij,ikj->ik", n, n[idx]) > 0.5
    off = np.abs(np.einsum("ij,ikj->ik", n, p[idx] - p[:, None, :]))
    return d, idx, agree & (off < 0.5 * d)


def _tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit e1, e2 (n, 3) with (e1, e2, n) right-handed."""
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def local_quadrics(points: object, normals: object, neighbours: int = 16) -> np.ndarray:
    """Height-field coefficients (n, 3) = (a, b, c) of h(u, v) = a u^2 + b u v + c v^2, mm^-1.

    (u, v, h) are the same-side neighbours' coordinates in each point's frame
    (e1, e2, n) of :func:`_tangent_frame`; the fit is least squares through the
    point itself (h(0, 0) = 0, the normal fixed), with a ridge of 1e-9 of the
    normal matrix's trace. Points with fewer than 3 same-side neighbours get
    (0, 0, 0), the tangent plane. A sphere of radius R with outward normals
    gives a = c = -1 / (2R), b = 0.
    """
    p, n = _inputs(points, normals)
    _, idx, same = _same_side(p, n, neighbours)
    return _quadrics(p, n, idx, same)


def _quadrics(p: np.ndarray, n: np.ndarray, idx: np.ndarray, same: np.ndarray) -> np.ndarray:
    """:func:`local_quadrics` from a :func:`_same_side` result."""
    e1, e2 = _tangent_frame(n)
    rel = p[idx] - p[:, None, :]                       # (n, k, 3)
    u = np.einsum("ikj,ij->ik", rel, e1)
    v = np.einsum("ikj,ij->ik", rel, e2)
    h = np.einsum("ikj,ij->ik", rel, n)
    A = np.stack([u * u, u * v, v * v], axis=-1) * same[..., None]   # (n, k, 3), other-side rows zeroed
    M = np.einsum("ikp,ikq->ipq", A, A)
    rhs = np.einsum("ikp,ik->ip", A, h)
    ridge = 1e-9 * np.trace(M, axis1=1, axis2=2) + 1e-300
    coef = np.linalg.solve(M + ridge[:, None, None] * np.eye(3), rhs[..., None])[..., 0]
    coef[same.sum(axis=1) < 3] = 0.0
    return coef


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
    d, _, same = _same_side(p, n, neighbours)
    return _radii(d, same, rank, radius_factor, max_radius)


def _radii(d: np.ndarray, same: np.ndarray, rank: int, radius_factor: float, max_radius: float) -> np.ndarray:
    """:func:`same_side_radii` from a :func:`_same_side` result."""
    rank = min(rank, d.shape[1])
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
    quadric: bool = True,
    max_bend: float = 0.15,
) -> tuple[np.ndarray, np.ndarray]:
    """Add disc points until the cloud has at least ``target_points``.

    points : (n, 3) float, mm; normals : (n, 3) float, oriented (normalised here).
    Returns ((N, 3) points, (N, 3) unit normals) with the n inputs first and
    N = n * ceil(target_points / n) (N = n when n >= target_points).
    quadric : bend each disc onto the point's local quadric (:func:`local_quadrics`)
        and give its points that surface's normals; False keeps them in the tangent plane.
    max_bend : largest principal curvature x disc radius allowed (rad); steeper fits
        are scaled back to it.
    Other arguments: see :func:`same_side_radii`.
    """
    p, n = _inputs(points, normals)
    if target_points < 1:
        raise ValueError(f"target_points must be >= 1, got {target_points}")
    m = math.ceil(target_points / len(p)) - 1
    if m <= 0:
        return p, n
    if not max_bend > 0:
        raise ValueError(f"max_bend must be > 0 rad, got {max_bend}")
    if not 1 <= rank <= neighbours:
        raise ValueError(f"rank must be in [1, neighbours={neighbours}], got {rank}")
    d, idx, same = _same_side(p, n, neighbours)  # one kNN search for the radii and the quadrics
    r = _radii(d, same, rank, radius_factor, max_radius)
    e1, e2 = _tangent_frame(n)
    a = b = c = np.zeros(len(p))
    if quadric:
        coef = _quadrics(p, n, idx, same)
        # principal curvatures are the eigenvalues of [[2a, b], [b, 2c]]
        k_max = np.abs(coef[:, 0] + coef[:, 2]) + np.hypot(coef[:, 0] - coef[:, 2], coef[:, 1])
        coef *= np.minimum(1.0, max_bend / np.maximum(k_max * r, 1e-300))[:, None]
        a, b, c = coef.T
    phase = _GOLDEN * np.arange(len(p))
    new_p, new_n = [p], [n]
    for j in range(m):
        theta = phase + 2.0 * math.pi * j / m
        u, v = r * np.cos(theta), r * np.sin(theta)
        h = a * u * u + b * u * v + c * v * v
        new_p.append(p + u[:, None] * e1 + v[:, None] * e2 + h[:, None] * n)
        q = n - (2 * a * u + b * v)[:, None] * e1 - (b * u + 2 * c * v)[:, None] * e2
        new_n.append(q / np.linalg.norm(q, axis=1, keepdims=True))
    return np.vstack(new_p), np.vstack(new_n)
