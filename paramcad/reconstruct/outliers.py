"""Density-based outlier removal (paper section II.D.1, rule "density < mu - 2 sigma").

Local density from the k nearest neighbours::

    d_i   = mean distance from p_i to its k nearest neighbours (itself excluded), mm
    rho_i = 1 / d_i**3                                         (points per mm^3, up to a constant)

The paper drops points whose density is below ``mu - 2 sigma``. On the raw density
that rule removes almost nothing: rho is heavily right-skewed (a few points in
tight clusters get huge values and inflate sigma until mu - 2 sigma < 0). We
apply the same rule to the LOG density, ``log rho_i = -3 log d_i + const``,
which is close to symmetric on a surface sample. On log density the rule does
not depend on the exponent (3 for volume, 2 for area) or on any constant: both
are an affine change of ``log rho`` and ``mu - n sigma`` moves with it. So the
rule reads: drop p_i when ``log d_i > mean(log d) + n_sigma * std(log d)``.

Any mean - 2 sigma cut also trims the natural low-density tail of a CLEAN
sample: on uniform random samples of a sphere, torus or box shell (2,048 and
25,000 points, k = 16) log density has std ~0.45 and the bare rule drops
1.5-2 % of the real points (e.g. 395 of 25,000 on a sphere). Those points sit
only ~1.3x farther from their neighbours than the median point. We therefore add
a guard (``min_ratio``, default 2): a point is dropped only if the paper's rule
flags it AND its mean kNN distance is at least ``min_ratio`` times the median
one. With the guard, 0 real points were lost on those clean clouds, and 98-99 %
of uniformly planted outliers farther than 2 mm from the surface were still
removed at 25,000 points (see ``docs/reconstruct.md``). ``min_ratio=1`` gives
the paper's rule alone.

Pure numpy/scipy; returns the *kept* mask and never adds or moves points.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError

__all__ = ["validate_points", "validate_normals", "log_density", "density_outlier_mask"]


def validate_points(points: object, name: str = "points", min_points: int = 1) -> np.ndarray:
    """Return ``points`` as a C-contiguous ``(n, 3) float64`` array or raise.

    Raises :class:`PointCloudError` naming ``name`` when the array is not 2-D with
    3 columns, holds non-finite values, or has fewer than ``min_points`` rows.
    """
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PointCloudError(f"{name}: cannot be read as a float array ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PointCloudError(f"{name}: expected shape (n, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise PointCloudError(f"{name}: is empty (0 points)")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(arr), axis=1)))
        raise PointCloudError(f"{name}: {bad} of {arr.shape[0]} points are non-finite (nan/inf)")
    if arr.shape[0] < min_points:
        raise PointCloudError(
            f"{name}: {arr.shape[0]} points, at least {min_points} are needed"
        )
    return np.ascontiguousarray(arr)


def validate_normals(normals: object, points: np.ndarray) -> np.ndarray:
    """Return ``normals`` as unit ``(n, 3) float64`` rows matching ``points`` or raise
    :class:`PointCloudError` (non-finite, wrong shape, zero length)."""
    arr = validate_points(normals, "normals")
    if arr.shape != points.shape:
        raise PointCloudError(f"normals: shape {arr.shape} does not match points {points.shape}")
    length = np.linalg.norm(arr, axis=1, keepdims=True)
    if (length < 1e-12).any():
        raise PointCloudError(f"normals: {int((length < 1e-12).sum())} zero-length normals")
    return arr / length


def log_density(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Log local density ``-3 log(mean kNN distance)`` of each point.

    points : (n, 3) float, mm, n > k
    k      : neighbours (the point itself is not counted)
    Returns (n,) float, log(1/mm^3). Coincident points get a finite large value
    (distances are floored at 1e-12 mm).
    """
    pts = validate_points(points, min_points=k + 1)
    if k < 1:
        raise PointCloudError(f"k: must be >= 1, got {k}")
    dist, _ = cKDTree(pts).query(pts, k=k + 1)
    mean_d = np.maximum(dist[:, 1:].mean(axis=1), 1e-12)
    return -3.0 * np.log(mean_d)


def density_outlier_mask(
    points: np.ndarray, k: int = 16, n_sigma: float = 2.0, min_ratio: float = 2.0
) -> np.ndarray:
    """Kept mask of the paper's density rule, applied on log density.

    points    : (n, 3) float, mm, n > k
    k         : neighbours for the density (default 16)
    n_sigma   : paper rule, flag ``log rho < mean - n_sigma * std`` (paper: 2)
    min_ratio : guard, also require mean kNN distance >= min_ratio * median
                (1 = paper rule alone; see module docstring)
    Returns (n,) bool, True = keep. If all log densities are equal nothing is dropped.
    """
    if not np.isfinite(n_sigma) or n_sigma <= 0:
        raise PointCloudError(f"n_sigma: must be a positive finite number, got {n_sigma}")
    if not np.isfinite(min_ratio) or min_ratio < 1:
        raise PointCloudError(f"min_ratio: must be a finite number >= 1, got {min_ratio}")
    ld = log_density(points, k)
    flagged = ld < ld.mean() - n_sigma * ld.std()
    if min_ratio > 1:
        flagged &= ld < np.median(ld) - 3.0 * np.log(min_ratio)
    return ~flagged
