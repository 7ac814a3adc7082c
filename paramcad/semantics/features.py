"""The structured geometric vector the label classifier takes beside PointNet++.

Paper section II.B.1: "PointNet++ features with a rule-based geometric
primitive detection module ... encoded as structured feature vectors and
jointly trained with semantic labels". Computed once per cloud (numpy,
deterministic), from the points alone so training and inference agree:

- size and shape: log principal extents (mm), aspect and flatness ratios;
- the six parameters estimated on the cloud (``paramcad.measure.measure_points``,
  scaled by NORMALISATION; curvature as log1p) and local/median thickness;
- primitives (``paramcad.primitives.detect_primitives`` on PCA normals): counts
  of planes and cylinders, share of points on each and unassigned, the largest
  cylinder radius over length, small cylinders (holes, bosses), cylinders
  coaxial with the largest, clusters of plane normals (interface directions),
  the largest plane's share;
- edges: mean surface variation and the share of points above 0.05 (sharp
  edges and small features: the variation peaks where the principal
  curvature changes sign across a crease).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from paramcad.errors import PointCloudError
from paramcad.spec.params import PARAMETER_NAMES, normalisation_vector

__all__ = ["FeatureConfig", "FEATURE_NAMES", "primitive_features", "principal_extents"]


@dataclass(frozen=True)
class FeatureConfig:
    """Constants of the structured vector (lengths relative to the bounding diagonal)."""

    points: int = 2048  # clouds are subsampled (deterministically) to this many points
    neighbours: int = 16  # PCA normals and surface variation
    distance: float = 0.006  # RANSAC inlier distance / diagonal
    min_support: float = 0.015  # RANSAC least share of points per primitive
    max_models: int = 24
    small_cylinder: float = 0.08  # radius / length below which a cylinder is a hole or boss
    normal_cluster_deg: float = 20.0
    edge_variation: float = 0.05
    seed: int = 0


FEATURE_NAMES: tuple[str, ...] = (
    "log_extent_0", "log_extent_1", "log_extent_2", "aspect", "flatness",
    *(f"measured_{p}" for p in PARAMETER_NAMES), "local_over_median_thickness",
    "log_n_planes", "log_n_cylinders", "plane_share", "cylinder_share", "unassigned_share",
    "largest_cylinder_radius", "log_small_cylinders", "log_coaxial_cylinders", "log_normal_clusters",
    "largest_plane_share", "mean_variation", "edge_share",
)


def principal_extents(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) extents (mm, descending) along the principal axes, and the (3, 3) axes (rows)."""
    q = points - points.mean(axis=0)
    _, vec = np.linalg.eigh(q.T @ q)
    axes = vec[:, ::-1].T
    proj = q @ axes.T
    return proj.max(axis=0) - proj.min(axis=0), axes


def primitive_features(points: np.ndarray, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """(len(FEATURE_NAMES),) float32 structured vector of one cloud (mm)."""
    from paramcad.measure import measure_points
    from paramcad.primitives import detect_primitives, direction_clusters, estimate_normals

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 64 or not np.isfinite(p).all():
        raise PointCloudError(f"points: expected at least 64 finite (n, 3) points, got shape {p.shape}")
    if len(p) > config.points:
        p = p[np.random.default_rng(config.seed).choice(len(p), config.points, replace=False)]
    ext, _ = principal_extents(p)
    length = max(float(ext[0]), 1e-6)
    diag = float(np.linalg.norm(np.ptp(p, axis=0)))
    normals, var = estimate_normals(p, config.neighbours)
    m = measure_points(p)
    c = np.array([float(getattr(m, n)) for n in PARAMETER_NAMES]) * normalisation_vector()
    c[1] = np.log1p(max(c[1], 0.0))
    local_ratio = float(m.local_thickness) / max(float(m.thickness), 1e-6)
    dets = detect_primitives(p, normals, distance_threshold=config.distance * diag,
                             min_support=config.min_support * len(p), max_models=config.max_models,
                             seed=config.seed)
    planes = [d for d in dets if d.kind == "plane"]
    cyls = [d for d in dets if d.kind == "cylinder"]
    n = float(len(p))
    plane_share = sum(len(d.inliers) for d in planes) / n
    cyl_share = sum(len(d.inliers) for d in cyls) / n
    radii = np.array([d.model.radius for d in cyls])  # type: ignore[union-attr]
    small = int((radii < config.small_cylinder * length).sum()) if len(cyls) else 0
    coaxial = 0
    if cyls:
        big = max(cyls, key=lambda d: d.model.radius)  # type: ignore[union-attr]
        a, x0 = big.model.direction, big.model.point  # type: ignore[union-attr]
        for d in cyls:
            v = d.model.point - x0  # type: ignore[union-attr]
            off = np.linalg.norm(v - (v @ a) * a)
            if abs(d.model.direction @ a) > 0.97 and off < 0.05 * length:  # type: ignore[union-attr]
                coaxial += 1
    clusters = len(direction_clusters(np.array([d.model.normal for d in planes]),
                                      np.array([d.support for d in planes]), config.normal_cluster_deg)) if planes else 0
    vec = [
        *np.log(np.maximum(ext, 1e-3)), ext[0] / max(ext[1], 1e-6), ext[2] / length,
        *c, local_ratio,
        np.log1p(len(planes)), np.log1p(len(cyls)), plane_share, cyl_share, 1.0 - plane_share - cyl_share,
        (float(radii.max()) / length) if len(cyls) else 0.0, np.log1p(small), np.log1p(coaxial),
        np.log1p(clusters), max((len(d.inliers) for d in planes), default=0) / n,
        float(var.mean()), float((var > config.edge_variation).mean()),
    ]
    out = np.asarray(vec, dtype=np.float32)
    if out.shape != (len(FEATURE_NAMES),):
        raise AssertionError(f"feature vector has {out.shape}, names {len(FEATURE_NAMES)}")
    return out
