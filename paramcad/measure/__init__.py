"""Measurement g(.) of the six design parameters (docs/parameters.md).

Three representations, one definition each:
- ``measure_solid``: B-Rep solid (build123d / OCP), exact kernel quantities;
- ``measure_mesh``: closed triangle mesh (numpy);
- ``measure_cloud``: bare point cloud, differentiable torch (used as a loss);
  ``measure_points`` is its numpy wrapper returning a Measurement, ``TrackedMeasure``
  the same g over the successive clouds of one sampling run (mirror plane tracked).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig, Measurement

if TYPE_CHECKING:  # the real imports are lazy (below)
    from paramcad.measure.brep import measure_solid
    from paramcad.measure.cloud import TrackedMeasure, measure_cloud, measure_points
    from paramcad.measure.mesh import measure_mesh

__all__ = [
    "MeasureConfig",
    "DEFAULT_MEASURE_CONFIG",
    "Measurement",
    "measure_solid",
    "measure_mesh",
    "measure_cloud",
    "measure_points",
    "TrackedMeasure",
]


def __getattr__(name: str) -> Any:
    # lazy: OCP (~1.5 s, 390 MB) and torch are imported only by the path that needs them
    if name == "measure_solid":
        from paramcad.measure.brep import measure_solid

        return measure_solid
    if name == "measure_mesh":
        from paramcad.measure.mesh import measure_mesh

        return measure_mesh
    if name in ("measure_cloud", "measure_points", "TrackedMeasure"):
        from paramcad.measure import cloud

        return getattr(cloud, name)
    raise AttributeError(f"module 'paramcad.measure' has no attribute {name!r}")
