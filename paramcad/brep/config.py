"""Settings of the mesh -> B-Rep stage (one frozen dataclass, the paper's defaults)."""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = ["BRepConfig", "DEFAULT_BREP_CONFIG"]


@dataclass(frozen=True)
class BRepConfig:
    """Settings of :func:`paramcad.brep.fit_brep`. Lengths in mm, angles in degrees.

    Paper (sec. II.E.1): Hausdorff distance B-Rep <-> mesh below 0.05 mm, 100
    to 500 patches adjusted to the model's complexity. Degree cap 3: higher
    degrees follow noise (../shared/notes/dependencies.md).

    tolerance : two-sided Hausdorff target, mm.
    size_tolerance : largest relative volume and area error for ``report.met``.
    min_patches, max_patches : patch count range (refinement towards the tolerance
        stops at max_patches; splits that repair invalid faces do not); patch_margin : the first
        segmentation aims at ``min_patches * (1 + patch_margin)`` or what the
        curvature needs, whichever is larger.
    extra_patches : where the first segmentation already has more than
        max_patches (the disc rule gives 1,058 on a 25,000-point knob), the
        refinement may still add this fraction of its count: the knob's benchmark
        mesh stopped at 0.056 mm with no round run, a few patches over 0.05.
        1.0 since session 24 (0.1 before): a 25,000-point flanged bracket (seed 4006)
        had 871 of its 3,081 patches over from the first fit, the 10 % cap stopped
        the splits after one round, and the facet step ended at 0.0785 mm; uncapped,
        the splits went on for 6 rounds (871 -> 413 over, 4,278 patches, +39 %) until
        the stall rule stopped them, and the facets met 0.050 mm. The stall rule, not
        the cap, is what stops splits that noise makes useless.
    degree_cap : highest B-spline degree of curves and surfaces.
    detect_analytic : detect planes and cylinders (exact analytic faces).
    primitive_distance : RANSAC inlier band, mm (None: 0.6 * tolerance).
    primitive_angle_deg : RANSAC normal threshold.
    grow_angle_deg : normal threshold when a primitive region grows over
        neighbouring faces (whose vertices lie within ``primitive_distance``).
    analytic_fraction : every vertex of an analytic region lies within
        ``analytic_fraction * tolerance`` of its primitive.
    min_primitive_fraction : least area of a primitive region, fraction of the mesh area.
    cylinder_min_axial_ratio, cylinder_min_span_deg : a cylinder region must be
        at least this long (times its radius) and span this angle (else it is a
        band of some other surface that happens to fit).
    max_cylinder_radius_ratio : largest cylinder radius, times the bounding-box diagonal.
    max_patch_normal_deg : largest angle between a (scale-averaged) face normal of a
        free-form patch and the patch's mean normal (each patch is a height field
        over its mean plane).
    normal_scale : mm; face normals are averaged over about this radius for the
        patch budget and the test above (:func:`paramcad.brep.cells.scale_normals`;
        0: the raw face normals, the first version).
    patch_budget : "gauss_map" (the Gauss-map area over one normal cone) or
        "curvature" (integral of the squared normal turning rate, the first version);
        see :mod:`paramcad.brep.segmentation`, step 2.
    spread_rounds : rounds of the segmentation's disc loop that enforce
        ``max_patch_normal_deg``; later rounds accept every disc (on noisy
        meshes splits and merges of small patches can cycle without end).
    peel_round : from this round of the disc loop on (or after 3 failed splits of
        the same patch), a patch that is still not a disc is cut into disc pieces
        (:func:`paramcad.brep.discs.peel_discs`) instead of split by 2-means; the
        pieces are not merged again. Without it, the few small patches around a
        mesh's tiny handles split and merge for 40 rounds and the segmentation
        fails (2 of 3,303 patches on a 2,048-point radome).
    unfold_patches : cut free-form patches that fold over their mean plane (a raw
        triangle facing away from the mean normal) into the pieces facing towards
        and away from it, at the end of every segmentation
        (:func:`paramcad.brep.validity.cut_folds`). False: only invalid faces that
        fold are cut (in the repair).
    crease_weight : geodesic k-means edge length factor ``1 + crease_weight (1 - cos)``.
    lloyd_iterations : geodesic Lloyd iterations of the k-means segmentation.
    min_patch_faces : smaller patches are merged into a neighbour (and only patches with
        twice as many faces are split). 4, not 6 (the first version): on a 25,000-point
        knob the last patch over 0.05 mm had 11 faces across a crease and could not be
        split; with 4 the solid meets every check (Hausdorff 0.048 mm, 1,125 patches).
    surface_grids : pole counts per direction tried for a free-form patch, in order.
    surface_smoothing : weight of the second-difference penalty on the pole net.
    boundary_weight : weight of the shared border curves in a patch's surface fit.
    accept_fraction : a fit is accepted when its bound is <= accept_fraction * tolerance.
    curve_pole_spacing : border curves get about one pole per this length.
    max_rounds : split-and-refit rounds for patches that miss the tolerance. 8 since a
        round refits only what it changed (session 16: ~10-25 s a round on 2,048-point
        meshes of 400,000 faces, 60-90 s before); 4 before.
    edge_rounds : rounds that tighten the border curves off the mesh (same patches, the next
        escalation level of ``_fit_border``) after ``max_rounds`` is used up. Before session
        23 none: a 25,000-point knob (seed 4005) ended at 0.0546 mm with no face over the
        tolerance, only border curves, its rounds taken by the splits and the facet step.
        When the curves are all that is over (every face of a valid solid within the
        tolerance) they are refit past this budget too: two rounds at most (levels stop at 2).
    repair_rounds : further rounds that split faces BRepCheck rejects, or merge them
        into a neighbour (a valid solid comes first: on a 2,048-point device shell the
        rounds for the tolerance used up ``max_rounds`` while the repairs had taken 12
        invalid faces down to 2). On a 2,048-point hub cap 4 repairs left 1 invalid
        face and the 5th made the solid valid (the merged region grew 73 -> 176
        triangles and then became valid); on a motor can 6 left 1.
    check_samples : about this many points are sampled on the B-Rep faces for
        the B-Rep -> mesh distance.
    step_check : send the best solid through a STEP file and OCCT's reader
        (:mod:`paramcad.brep.roundtrip`); faces that break there take a repair round.
    facet_rounds : where splits no longer help, faces still over the tolerance with at most
        ``facet_max_faces`` triangles are split to the end: every triangle becomes its own
        plane face (exact on the mesh; ``refine.facet_patches``), at most this many times
        (0: never). Counted in the report (``n_facets``, ``facet_area_share``).
    facet_max_faces : largest patch (triangles) the facet fallback takes whole.
    facet_partial : of a larger patch over the tolerance, the facet fallback takes the triangles
        whose mesh -> B-Rep samples are over it and their vertex neighbours in the patch; what is
        left of the patch is refitted (``refine.facet_faces``).
    facet_max_share : the facets cover at most this share of the mesh area (the faces
        furthest over the tolerance first): a fallback for the few faces that no split
        fits, not a way to return the mesh as the B-Rep (an icosphere of 320 triangles,
        unlimited: 320 facets, Hausdorff 0).
    facet_repairs : once ``repair_rounds`` are used up, or as soon as a repair left the invalid
        faces on the same triangles, faces BRepCheck still rejects (in memory or read back
        from STEP) become their triangles, each an exact plane face (a
        triangle face is always valid), at most this many times and within
        ``facet_max_share`` of the area. A 2,048-point device shell (seed 4001) ended with one
        invalid face after its repairs had merged the region from 11 to 55 triangles.
    seed : RANSAC seed (the result is deterministic for a given seed).
    """

    tolerance: float = 0.05
    size_tolerance: float = 0.005
    min_patches: int = 100
    max_patches: int = 500
    patch_margin: float = 0.1
    extra_patches: float = 1.0
    degree_cap: int = 3
    detect_analytic: bool = True
    primitive_distance: float | None = None
    primitive_angle_deg: float = 4.0
    grow_angle_deg: float = 10.0
    analytic_fraction: float = 0.8
    min_primitive_fraction: float = 0.002
    cylinder_min_axial_ratio: float = 0.25
    cylinder_min_span_deg: float = 15.0
    max_cylinder_radius_ratio: float = 0.5
    max_patch_normal_deg: float = 40.0
    normal_scale: float = 2.0
    patch_budget: str = "gauss_map"
    spread_rounds: int = 12
    peel_round: int = 16
    unfold_patches: bool = True
    crease_weight: float = 10.0
    lloyd_iterations: int = 4
    min_patch_faces: int = 4
    surface_grids: tuple[int, ...] = (4, 5, 6, 8, 10, 12)
    surface_smoothing: float = 1e-6
    boundary_weight: float = 10.0
    accept_fraction: float = 0.8
    curve_pole_spacing: float = 3.0
    max_rounds: int = 8
    edge_rounds: int = 2
    repair_rounds: int = 6
    check_samples: int = 40_000
    step_check: bool = True
    facet_rounds: int = 4
    facet_max_faces: int = 64
    facet_partial: bool = True
    facet_max_share: float = 0.02
    facet_repairs: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        pos = ("tolerance", "size_tolerance", "patch_margin", "extra_patches", "normal_scale", "grow_angle_deg", "analytic_fraction", "max_patch_normal_deg",
               "surface_smoothing", "boundary_weight", "accept_fraction", "curve_pole_spacing",
               "cylinder_min_span_deg", "max_cylinder_radius_ratio", "primitive_angle_deg", "facet_max_share")
        for name in pos:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value == value and 0 <= value < float("inf")):
                raise ValueError(f"BRepConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.patch_budget not in ("gauss_map", "curvature"):
            raise ValueError(f"BRepConfig.patch_budget must be 'gauss_map' or 'curvature', got {self.patch_budget!r}")
        if not self.tolerance > 0:
            raise ValueError(f"BRepConfig.tolerance must be > 0 mm, got {self.tolerance!r}")
        if not (1 <= self.min_patches <= self.max_patches):
            raise ValueError(
                f"BRepConfig: need 1 <= min_patches <= max_patches, got {self.min_patches}, {self.max_patches}"
            )
        if not (1 <= self.degree_cap <= 3):
            raise ValueError(f"BRepConfig.degree_cap must be 1, 2 or 3, got {self.degree_cap!r}")
        if not (0 < self.accept_fraction <= 1 and 0 < self.analytic_fraction <= 1):
            raise ValueError("BRepConfig.accept_fraction and analytic_fraction must lie in (0, 1]")
        if not self.surface_grids or min(self.surface_grids) < 2:
            raise ValueError(f"BRepConfig.surface_grids must be pole counts >= 2, got {self.surface_grids!r}")
        if not (0 < self.primitive_angle_deg < 90 and 0 < self.max_patch_normal_deg < 90):
            raise ValueError("BRepConfig: angles must lie in (0, 90) degrees")
        for name in ("max_rounds", "edge_rounds", "lloyd_iterations", "min_patch_faces", "check_samples", "spread_rounds",
                     "peel_round", "repair_rounds", "facet_rounds", "facet_max_faces", "facet_repairs"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"BRepConfig.{name} must be >= 0")

    @property
    def inlier_distance(self) -> float:
        """RANSAC and region-growing distance band, mm."""
        return 0.6 * self.tolerance if self.primitive_distance is None else float(self.primitive_distance)

    def as_dict(self) -> dict[str, object]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


DEFAULT_BREP_CONFIG = BRepConfig()
