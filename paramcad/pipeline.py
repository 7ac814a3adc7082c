"""One call from a point cloud to a checked CAD part: ``paramcad.reconstruct(points)``.

Chains the stages, each with its own frozen config::

    points (n, 3) mm ─► reconstruct_mesh ─► fit_brep ─► measure_solid ─► ReconstructedPart
                        (ReconstructConfig) (BRepConfig) (MeasureConfig)

The part keeps every stage's result (mesh, B-Rep, fit report, deviation per
mesh vertex, measured parameters, seconds per stage) and writes STEP AP242
(with its parameters, labels, category and name as named data), STL, PLY and
3MF. ``report()`` is a JSON-able summary.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from paramcad.brep.config import DEFAULT_BREP_CONFIG, BRepConfig
from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig
from paramcad.reconstruct.config import ReconstructConfig
from paramcad.spec.params import PARAMETER_NAMES

__all__ = ["PipelineConfig", "ReconstructedPart", "reconstruct_part", "STAGES"]

log = logging.getLogger("paramcad.pipeline")

STAGES = ("mesh", "B-Rep", "parameters")
"""The stages :func:`reconstruct_part` reports to its ``progress`` callback, in order."""


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of every stage of :func:`reconstruct_part` (paper defaults)."""

    reconstruct: ReconstructConfig = field(default_factory=ReconstructConfig)
    brep: BRepConfig = DEFAULT_BREP_CONFIG
    measure: MeasureConfig = DEFAULT_MEASURE_CONFIG
    measure_parameters: bool = True  # False skips the six parameters (saves ~1 s a part)


@dataclass(frozen=True)
class ReconstructedPart:
    """A part reconstructed from points.

    mesh : :class:`paramcad.reconstruct.MeshResult` (watertight, outward).
    brep : :class:`paramcad.brep.BRepResult` (``brep.solid`` the OCP solid).
    parameters : the six parameters measured on the solid (PARAMETER_NAMES
        order; mm, mm^-1, mm, 0..1, cm^3, mm), empty when not measured.
    seconds : wall time per stage (``mesh``, ``brep``, ``measure``, ``total``), s.
    name, category, labels : carried into the STEP metadata.
    """

    mesh: Any
    brep: Any
    parameters: Mapping[str, float]
    seconds: Mapping[str, float]
    name: str = "part"
    category: str | None = None
    labels: tuple[str, ...] = ()

    @property
    def solid(self) -> Any:
        """The OCP ``TopoDS_Solid``."""
        return self.brep.solid

    @property
    def fit_report(self) -> Any:
        """The :class:`paramcad.brep.BRepReport` (patch count, deviations, checks)."""
        return self.brep.report

    @property
    def deviation(self) -> np.ndarray:
        """(V,) float, mm: B-Rep-to-mesh deviation at every mesh vertex."""
        return self.brep.vertex_deviation

    def with_metadata(self, name: str | None = None, category: str | None = None,
                      labels: Sequence[str] | None = None) -> "ReconstructedPart":
        """A copy with another name, category or labels."""
        return dataclasses.replace(
            self, name=self.name if name is None else name,
            category=self.category if category is None else category,
            labels=self.labels if labels is None else tuple(labels))

    def metadata(self, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Flat metadata for the STEP named data: name-independent fields, the six
        parameters, labels, category, fit figures; ``extra`` overrides."""
        rep = self.fit_report
        meta: dict[str, Any] = {
            "source": "paramcad.reconstruct",
            **{k: float(v) for k, v in self.parameters.items()},
            "labels": list(self.labels),
            "hausdorff_mm": float(rep.hausdorff),
            "n_patches": int(rep.n_patches),
        }
        if self.category is not None:
            meta["category"] = self.category
        meta.update(dict(extra or {}))
        return meta

    def export_step(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Write STEP AP242 (atomic) with :meth:`metadata` as named data; returns the path.

        Where the fit already sent this solid through STEP and it read back valid
        (``fit_report.step_valid``), the file is written once at that uncertainty;
        otherwise :func:`paramcad.io.step.write_step` reads it back and tries the others.
        """
        from paramcad.io.step import write_step

        rep = self.fit_report
        known = rep.step_valid is True and not rep.step_healed  # the round trip was of this very solid
        return write_step(self.solid, path, name=self.name, metadata=self.metadata(metadata),
                          uncertainty=rep.step_uncertainty if known else None, verify=not known)

    def _export_mesh(self, path: str | Path, suffix: str) -> Path:
        from paramcad.errors import FileFormatError
        from paramcad.io.meshes import write_mesh

        if Path(path).suffix.lower() != suffix:
            raise FileFormatError(f"{path}: expected a {suffix} file name")
        return write_mesh(path, self.mesh.vertices, self.mesh.faces, require_closed=True)

    def export_stl(self, path: str | Path) -> Path:
        """Binary STL of the reconstructed mesh (atomic)."""
        return self._export_mesh(path, ".stl")

    def export_ply(self, path: str | Path) -> Path:
        """Binary PLY of the reconstructed mesh (atomic)."""
        return self._export_mesh(path, ".ply")

    def export_3mf(self, path: str | Path) -> Path:
        """3MF of the reconstructed mesh (atomic)."""
        return self._export_mesh(path, ".3mf")

    def report(self) -> dict[str, Any]:
        """JSON-able summary: mesh checks and counts, fit report (with the deviation
        histogram), the six parameters, seconds per stage and sub-stage."""
        return {
            "name": self.name,
            "category": self.category,
            "labels": list(self.labels),
            "parameters": {k: float(v) for k, v in self.parameters.items()},
            "mesh": _jsonable(self.mesh.report),
            "brep": {**_jsonable(dataclasses.asdict(self.fit_report)), "met": bool(self.fit_report.met)},
            "seconds": {k: float(v) for k, v in self.seconds.items()},
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else str(v)
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x


def reconstruct_part(
    points: Any,
    normals: Any | None = None,
    config: PipelineConfig = PipelineConfig(),
    targets: Any | None = None,
    name: str = "part",
    category: str | None = None,
    labels: Sequence[str] = (),
    progress: Callable[[str], None] | None = None,
) -> ReconstructedPart:
    """Point cloud -> watertight mesh -> B-Rep solid -> measured part.

    points : (n, 3) float, mm. normals : (n, 3) float outward normals or None
    (estimated by PCA). config : :class:`PipelineConfig`. targets :
    :class:`paramcad.reconstruct.OptimiseTargets` for Formulas 12-15 or None.
    Raises PointCloudError for a bad cloud, GeometryError when the mesh fails
    its checks. The B-Rep is returned even where it misses the 0.05 mm
    tolerance: read ``part.fit_report.met``.
    progress : called with each name of :data:`STAGES` as that stage starts (the
    stages also log what they did on the ``paramcad`` loggers, at INFO: the B-Rep
    stage one line per refinement round).
    """
    from paramcad.brep import fit_brep
    from paramcad.reconstruct import reconstruct_mesh

    tell = progress or (lambda stage: None)
    t0 = time.perf_counter()
    tell("mesh")
    mesh = reconstruct_mesh(points, config.reconstruct, targets, normals=normals)
    t1 = time.perf_counter()
    log.info("mesh: %d points -> %d faces in %.1f s", len(np.asarray(points)), len(mesh.faces), t1 - t0)
    tell("B-Rep")
    brep = fit_brep(mesh.vertices, mesh.faces, config.brep)
    t2 = time.perf_counter()
    log.info("B-Rep: %d patches, valid=%s, Hausdorff %.3f mm in %.1f s", brep.report.n_patches,
             brep.report.valid, brep.report.hausdorff, t2 - t1)
    tell("parameters")
    params: dict[str, float] = {}
    if config.measure_parameters:
        from paramcad.measure import measure_solid

        m = measure_solid(brep.solid, config.measure)
        params = {k: float(getattr(m, k)) for k in PARAMETER_NAMES}
    t3 = time.perf_counter()
    seconds = {"mesh": t1 - t0, "brep": t2 - t1, "measure": t3 - t2, "total": t3 - t0}
    return ReconstructedPart(mesh, brep, params, seconds, name, category, tuple(labels))
