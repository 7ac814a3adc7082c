"""Frozen settings of the reconstruct stage, one dataclass per sub-stage.

Every paper default (section II.D) lives here and nowhere else:

=================  ===========================  =========================
sub-stage          setting                      paper value
=================  ===========================  =========================
outliers           density < mu - 2 sigma       ``n_sigma = 2`` (on LOG density)
poisson            octree depth                 ``depth = 12``
poisson            weight balance               ``point_weight = 0.001``
smoothing          Laplacian iterations, coef.  ``lamb = 0.3`` (iterations: 20 Laplacian, ours 100 Taubin)
optimise           alpha, beta (Formula 12)     0.6, 0.4
optimise           lambda1, lambda2 (Formula 15) 0.5, 0.3
optimise           step, iterations             1e-4, 500
=================  ===========================  =========================

Settings that are ours (not in the paper) say so in their comment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = [
    "OutlierConfig",
    "NormalConfig",
    "DensifyConfig",
    "PoissonConfig",
    "HandleConfig",
    "SmoothingConfig",
    "SnapConfig",
    "OptimiseConfig",
    "SubdivisionConfig",
    "CheckConfig",
    "ReconstructConfig",
]


@dataclass(frozen=True)
class OutlierConfig:
    """Density outlier removal, :mod:`paramcad.reconstruct.outliers`."""

    enabled: bool = True
    k: int = 16                 # ours: neighbours of the kNN density
    n_sigma: float = 2.0        # paper: drop density < mu - 2 sigma (we apply it to log density)
    min_ratio: float = 2.0      # ours: also need mean kNN distance >= 2 x median (1 = paper only)


@dataclass(frozen=True)
class NormalConfig:
    """PCA normals and orientation, :mod:`paramcad.reconstruct.normals`."""

    k: tuple[int, ...] = (8, 12, 16, 24)  # ours: PCA sizes, least surface variation wins
    orient_k: int = 8                      # ours: kNN graph of the MST propagation
    gamma: float = 1.0                     # ours: edge-tilt term of the MST weight (0 = Hoppe)
    orientation: str = "signed"            # ours: "signed" (wall-side priors, signed_orientation.py) or "mst"
    mst_margin: float = 0.04               # ours: "signed" must violate this share less edge weight than MST

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        if self.orientation not in ("signed", "mst"):
            raise SpecError(f"NormalConfig.orientation must be 'signed' or 'mst', got {self.orientation!r}")
        if not 0.0 <= self.mst_margin < 1.0:
            raise SpecError(f"NormalConfig.mst_margin must be in [0, 1), got {self.mst_margin!r}")


@dataclass(frozen=True)
class DensifyConfig:
    """Tangent-disc densification of sparse clouds before Poisson, :mod:`paramcad.reconstruct.densify` (ours)."""

    enabled: bool = True
    target_points: int = 16_384   # ours: densify clouds below this many points up to it (2,048 -> x8)
    neighbours: int = 16          # ours: kNN candidates for the same-side disc radius
    rank: int = 3                 # ours: the disc reaches 0.6 x the 3rd same-side neighbour
    radius_factor: float = 0.6    # ours
    max_radius: float = 3.0       # ours: cap, x median spacing
    quadric: bool = True          # ours: discs on the local quadric, not the tangent plane
    max_bend: float = 0.15        # ours: rad; steeper quadric fits are scaled back (0.5 added tunnels)

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        if self.target_points < 1 or not 1 <= self.rank <= self.neighbours:
            raise SpecError(f"DensifyConfig: need target_points >= 1 and 1 <= rank <= neighbours, got "
                            f"{self.target_points}, {self.rank}, {self.neighbours}")
        if not (self.radius_factor > 0 and self.max_radius > 0 and self.max_bend > 0):
            raise SpecError(f"DensifyConfig: radius_factor, max_radius and max_bend must be > 0, got "
                            f"{self.radius_factor}, {self.max_radius}, {self.max_bend}")


@dataclass(frozen=True)
class PoissonConfig:
    """Screened Poisson (adobe-lagrange), :mod:`paramcad.reconstruct.poisson`."""

    depth: int = 12               # paper
    point_weight: float = 0.001   # paper ("weight balance parameter")
    samples_per_node: float = 1.5  # Kazhdan's default
    keep_largest: bool = True     # keep the largest connected component
    close_holes_max: int = 64     # ours: fill holes of <= 64 boundary vertices (0 = off)
    retry_point_weight: float | None = None  # ours, opt-in (1.0 tried): where the final mesh misses part of
    # the cloud (the coverage check; Poisson tore a thin wall), the whole stage runs again on the same points
    # (its steps before Poisson are deterministic and cheap, so they repeat) with this screening weight
    # and keeps the retry if it passes every check. Off: the retries measured passed the checks with
    # spurious surface or handles (docs/reconstruct.md, "Checks")
    retry_samples_per_node: float | None = 1.0  # ours: the same retry at this samples-per-node (with the
    # weight above where that is set too): a finer octree. On since the support check (session 29): a retry
    # with sheets the part lacks, which passed every check before, now fails it and the first mesh's error
    # stands (docs/reconstruct.md, "Checks"); None: off


@dataclass(frozen=True)
class HandleConfig:
    """Removal of small handles (Poisson's tunnels through thin walls), :mod:`paramcad.reconstruct.handles` (ours)."""

    enabled: bool = True
    loop_factor: float = 8.0      # ours: cut loops (through a seed) up to 8 x the points' median spacing
    rounds: int = 3               # ours: search-and-cut rounds
    max_area_lost: float = 0.01   # ours: a round may drop at most 1 % of the area (cut-off capsules)

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        if not (self.loop_factor > 0 and self.rounds >= 0 and 0 <= self.max_area_lost < 1):
            raise SpecError(f"HandleConfig: need loop_factor > 0, rounds >= 0, 0 <= max_area_lost < 1, got "
                            f"{self.loop_factor}, {self.rounds}, {self.max_area_lost}")


@dataclass(frozen=True)
class SmoothingConfig:
    """Laplacian-type smoothing, :mod:`paramcad.reconstruct.smoothing`."""

    iterations: int = 100         # ours (paper: 20 Laplacian steps); Taubin needs more, see smoothing.py
    lamb: float = 0.3             # paper ("smoothing coefficient")
    method: str = "taubin"        # ours: "taubin" (no shrinkage) or "laplacian" (volume-rescaled)
    pass_band: float = 0.05       # ours: Taubin k_PB = 1/lamb - 1/nu
    guard: bool = True            # ours: revert smoothing locally where it made faces intersect
    despike_deg: float = 0.0      # ours, opt-in (35 tried): flatten faces turned more than this against their
                                  # neighbours (0: off); on 4 kept meshes it lowered the B-Rep's Hausdorff
                                  # distance on 2 and raised it on 2 (docs/reconstruct.md, "Kinks")
    despike_steps: int = 8        # ours: at most this many umbrella steps on them (smoothing.despike)
    despike_lamb: float = 0.5     # ours: their step factor

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        if not (0 <= self.despike_deg < 180 and self.despike_steps >= 0 and 0 < self.despike_lamb <= 1):
            raise SpecError(f"SmoothingConfig: need 0 <= despike_deg < 180 (0: off), despike_steps >= 0 and "
                            f"0 < despike_lamb <= 1, got {self.despike_deg}, {self.despike_steps}, "
                            f"{self.despike_lamb}")


@dataclass(frozen=True)
class SnapConfig:
    """Snapping planar and cylindrical regions onto their primitives, :mod:`paramcad.reconstruct.snap` (ours)."""

    enabled: bool = False
    distance: float = 0.2         # ours: mm, RANSAC band and largest move (0.1 found no plane on Poisson meshes)
    angle_deg: float = 10.0       # ours: normal threshold
    min_area: float = 0.01        # ours: least region area, share of the mesh's
    normal_radius: float = 2.0    # ours: mm, vertex normals averaged over this before detection

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        if not (self.distance > 0 and 0 < self.angle_deg < 90 and 0 < self.min_area < 1 and self.normal_radius >= 0):
            raise SpecError(f"SnapConfig: need distance > 0 mm, 0 < angle_deg < 90, 0 < min_area < 1 and "
                            f"normal_radius >= 0, got {self.distance}, {self.angle_deg}, {self.min_area}, "
                            f"{self.normal_radius}")


@dataclass(frozen=True)
class OptimiseConfig:
    """Constrained optimisation (Formulas 12-15), :mod:`paramcad.reconstruct.optimise`.

    Runs only when :func:`paramcad.reconstruct.reconstruct_mesh` is given
    targets with at least one active term.
    """

    enabled: bool = True
    alpha: float = 0.6            # paper
    beta: float = 0.4             # paper
    lambda_sym: float = 0.5       # paper lambda1
    lambda_int: float = 0.3       # paper lambda2
    step: float = 1e-4            # paper
    iterations: int = 500         # paper
    rtol: float = 1e-7            # ours: convergence, relative decrease per step
    patience: int = 20            # ours: ... for this many steps in a row
    refresh_every: int = 10       # ours: recompute NN correspondences every n steps
    max_move: float = 0.1         # ours: per-step move cap, x mean edge length
    max_turn_step: float = 5.0    # ours: trust region, deg a face may turn per step
    max_turn_total: float = 60.0  # ours: ... and in total from the start
    check_every: int = 50         # ours: self-intersection checkpoint / backtrack period (0 = off)
    max_backtracks: int = 4       # ours: step halvings before giving up
    threads: int = 1              # ours: torch threads during the loop


@dataclass(frozen=True)
class CheckConfig:
    """Final mesh checks, :mod:`paramcad.reconstruct.checks`."""

    self_intersection: bool = True
    max_faces_self_intersection: int = 400_000  # ours: skip the pair test above this
    fidelity_ratio: float = 6.0                 # ours: a vertex this many point spacings away is "far"
    fidelity_share: float = 0.01                # ours: fail when more vertices than this are far
    coverage_share: float | None = 0.05         # ours: fail when more input points than this are far from
                                                # the mesh (None: report only)
    support_ratio: float = 3.0                  # ours: mesh area this many point spacings from every point
    support_share: float | None = 0.04          # ours: fail when more of the area than this is that far
                                                # (None: report only); docs/reconstruct.md, "Checks"
    raise_on_failure: bool = True               # False: record failures in the report only

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        shares = {"fidelity_share": self.fidelity_share, "coverage_share": self.coverage_share,
                  "support_share": self.support_share}
        bad = [f"{k} = {x!r}" for k, x in shares.items() if x is not None and not 0 <= x <= 1]
        bad += [f"{k} = {x!r}" for k, x in (("fidelity_ratio", self.fidelity_ratio),
                                             ("support_ratio", self.support_ratio)) if not x > 0]
        if bad:
            raise SpecError(f"CheckConfig: shares must lie in [0, 1] and ratios be > 0 (point spacings), "
                            f"got {', '.join(bad)}")


@dataclass(frozen=True)
class SubdivisionConfig:
    """Loop subdivision of a mesh too coarse for the B-Rep tolerance, :mod:`paramcad.reconstruct.subdivide` (ours)."""

    enabled: bool = True
    max_sagitta: float = 0.025    # ours: mm, half the B-Rep's 0.05 mm: the bend between two faces allowed
    max_share: float = 0.01       # ours: subdivide while more than this share of the edges bend more
    max_faces: int = 600_000      # ours: no subdivision past this many faces (each one quadruples them)
    max_iterations: int = 1       # ours

    def __post_init__(self) -> None:
        from paramcad.errors import SpecError

        if not (self.max_sagitta > 0 and 0 <= self.max_share < 1 and self.max_faces > 0 and self.max_iterations >= 0):
            raise SpecError(f"SubdivisionConfig: need max_sagitta > 0 mm, 0 <= max_share < 1, max_faces > 0 and "
                            f"max_iterations >= 0, got {self.max_sagitta}, {self.max_share}, {self.max_faces}, "
                            f"{self.max_iterations}")


@dataclass(frozen=True)
class ReconstructConfig:
    """All sub-stages of points -> watertight mesh."""

    min_points: int = 100         # ours: fewer input points raise PointCloudError
    outliers: OutlierConfig = field(default_factory=OutlierConfig)
    normals: NormalConfig = field(default_factory=NormalConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    poisson: PoissonConfig = field(default_factory=PoissonConfig)
    handles: HandleConfig = field(default_factory=HandleConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    snap: SnapConfig = field(default_factory=SnapConfig)
    optimise: OptimiseConfig = field(default_factory=OptimiseConfig)
    subdivision: SubdivisionConfig = field(default_factory=SubdivisionConfig)
    checks: CheckConfig = field(default_factory=CheckConfig)
