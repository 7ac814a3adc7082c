"""Configuration and result types of the measurement g(.) of the six parameters.

The definitions themselves are documented in docs/parameters.md; every constant
they use lives in :class:`MeasureConfig` so that a dataset records exactly how
its labels were measured (``dataclasses.asdict(config)``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from paramcad.spec.params import PARAMETER_NAMES

__all__ = ["MeasureConfig", "DEFAULT_MEASURE_CONFIG", "Measurement"]


@dataclass(frozen=True)
class MeasureConfig:
    """Every constant of the three measurement paths (B-Rep, mesh, cloud).

    Units: mm, mm^-1, degrees where named ``*_deg``. Defaults were chosen by
    measurement on the oracle shapes (docs/parameters.md, "Constants").
    """

    # --- definitions shared by all representations -----------------------
    curvature_clip: float = 1.0  # mm^-1; |k_max| is clipped here (a fillet r < 1 mm counts |k| = 1)
    thickness_percentile: float = 50.0  # thickness = area-weighted median of the ball-diameter field
    local_thickness_percentile: float = 90.0  # local_thickness = area-weighted 90th percentile of it
    symmetry_bandwidth: float = 1.0  # mm; h in exp(-(d / h)^2) of the mirror score
    degenerate_axis_tol: float = 0.20  # relative eigenvalue gap below which two principal axes are
    # re-chosen inside their plane by width (a square plate -> its sides; see resolve_degenerate_axes);
    # 20 %: a 2,048-point covariance scatters the gaps by ~5 % and tilts axes by ~0.05 / gap rad

    # --- dense ground truth (B-Rep and mesh) -------------------------------
    tessellation_deflection: float = 0.05  # mm, absolute chordal deflection of the fine tessellation
    tessellation_angular: float = 0.2  # rad, angular deflection of the fine tessellation
    dense_samples: int = 60_000  # uniform surface samples: thickness field, B-Rep curvature, mirror scores
    symmetry_samples: int = 10_000  # of those, how many are mirrored (a prefix: still uniform; MC error < 0.005)
    symmetry_candidates: int = 8  # nearest samples whose triangles get an exact point-triangle distance
    # (8, not 4: on a thin wall the 4 nearest samples can all lie on the far skin)
    seed: int = 0  # numpy seed of the dense sampling (measurements are deterministic)
    ball_max_iter: int = 40  # shrinking-ball iterations (typically converges in < 10)
    ball_min_separation_deg: float = 30.0  # a contact seen under a smaller angle from the ball centre is
    # a same-skin neighbour (facet noise), not the opposite wall: the ball stops shrinking there
    mesh_crease_angle_deg: float = 30.0  # mesh: corner normals average only faces within this angle

    symmetry_axis_tol: float = 0.0  # relative eigenvalue gap below which the least-width directions of
    # the pair are mirror-plane candidates too (mirror_plane_normals); 0: off (the dataset labels were
    # measured so; 0.5 fixes the tilted-axes cases, docs/parameters.md, and needs the labels re-measured)
    symmetry_refine_iters: int = 5  # Gauss-Newton steps refining each principal mirror plane (0: none)
    symmetry_prune: float = 0.4  # cloud: planes scoring this far below the best are not refined
    symmetry_prune_refined: float = 0.25  # cloud: refined planes this far below the best (subsample,
    # point-to-plane score) are not rescored on the full cloud
    symmetry_refine_samples: int = 3_000  # B-Rep/mesh: samples used by the refinement steps

    # --- point cloud (differentiable) ---------------------------------------
    cloud_min_points: int = 64  # fewer points are rejected (the neighbourhoods would be meaningless)
    cloud_k_fit: int = 32  # neighbours of the two-sheet quadric fit (must span both skins of a wall)
    cloud_gate_wall: float = 8.0  # mm; a candidate farther along the normal than this + slope x its
    cloud_gate_slope: float = 0.2  # lateral distance is another wall (across a cavity); wall <= 0: off
    cloud_sheet_iters: int = 2  # relabel-and-refit passes of the two-sheet fit
    cloud_crease_residual: float = 0.03  # a fit with RMS residual > this x its neighbourhood scale
    # sqrt(lambda_max) straddles a crease or a plate edge (clean walls: < 0.01): dropped
    cloud_crease_bias: float = 2.0  # a crease fit's tau is scaled by exp(-bias x (rr - crease_residual))
    cloud_crease_weight: float = 0.06  # ... and weighs exp(-((rr - crease_residual) / this)^2) in the
    # thickness quantiles (0: crease fits excluded); see _crease_corrected
    cloud_crease_cap: float = 2.5  # x local_thickness: cap of any point's tau in the volume
    cloud_k_smooth: int = 8  # thickness field averaged over this many nearest kept fits (1: off)
    cloud_quantile_band: float = 5.0  # percentiles as the mean over +/- this many percentage points
    cloud_refine_points: int = 512  # subsample used by the mirror-plane refinement steps
    cloud_k_symmetry: int = 8  # neighbours of a mirrored point whose local surfaces are tried
    cloud_lateral_cutoff: float = 1.5  # x the neighbour's spacing: lateral offsets beyond are penalised
    cloud_k_moment: int = 8  # centroid and second moment weight a point by rho_k^2 (its area; 0: equal)
    cloud_k_density: int = 16  # the k-th neighbour distance gives the sample spacing (symmetry cutoff)
    cloud_edge_power: float = 2.0  # area weight (|offset from the mid-surface| / h)^p of edge points ...
    cloud_edge_gate: tuple[float, float] = (0.45, 0.65)  # ... gated in as the point's offset from its
    # neighbourhood centroid grows from b0 to b1 x scale (edge points ~ 0.7, skins ~ 0.2)
    cloud_area_factor: float = 0.92  # E[footprint 4 pi sqrt(det C2)] / k of the k = cloud_k_fit nearest
    # of uniform samples (simulated; 0.86 at k = 16, 0.91 at k = 24): recalibrate if cloud_k_fit changes
    cloud_straight_through: bool = True  # frames, mirror planes, neighbours' fitted surfaces and edge
    # weights carry no gradient (stable near degenerate eigenvalues; gradcheck needs False)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


DEFAULT_MEASURE_CONFIG = MeasureConfig()


@dataclass(frozen=True, eq=False)
class Measurement:
    """The six design parameters of one part, plus the frame they were measured in.

    length : mm, extent along the first principal axis.
    curvature : mm^-1, area-weighted mean of min(|k_max|, clip).
    thickness : mm, area-weighted median of the wall-thickness field.
    symmetry : in [0, 1], best mirror score over the three principal planes.
    volume : cm^3, material volume.
    local_thickness : mm, area-weighted 90th percentile of the wall-thickness field.
    area : mm^2, surface area (both skins).
    extents : (3,) float, mm, extents along the three principal axes.
    centroid : (3,) float, mm, area centroid of the surface.
    axes : (3, 3) float, rows are the principal axes (first = length direction).
    symmetry_normal : (3,) float, normal of the best mirror plane.
    """

    length: float
    curvature: float
    thickness: float
    symmetry: float
    volume: float
    local_thickness: float
    area: float
    extents: np.ndarray
    centroid: np.ndarray
    axes: np.ndarray
    symmetry_normal: np.ndarray

    def __post_init__(self) -> None:
        for name in PARAMETER_NAMES + ("area",):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name, shape in (("extents", (3,)), ("centroid", (3,)), ("axes", (3, 3)), ("symmetry_normal", (3,))):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"Measurement.{name} must have shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def as_dict(self) -> dict[str, float]:
        """The six parameters by name (PARAMETER_NAMES order)."""
        return {n: getattr(self, n) for n in PARAMETER_NAMES}

    def to_array(self) -> np.ndarray:
        """(6,) float64 in PARAMETER_NAMES order."""
        return np.array([getattr(self, n) for n in PARAMETER_NAMES], dtype=np.float64)
