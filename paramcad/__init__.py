"""paramcad: design intent -> editable CAD on the OpenCascade kernel.

Data flow: ``spec`` (parameters, labels, request) -> ``generate`` (diffusion)
-> ``reconstruct`` (points -> mesh) -> ``brep`` (mesh -> solid) -> ``edit``
-> ``io`` (STEP AP242, STL). ``measure`` (the six parameters) and ``metrics``
(distances) are shared math used by every stage. Heavy dependencies (OCP,
build123d, torch) are imported when first used, not by ``import paramcad``.
"""

from paramcad import dataset, metrics
from paramcad.errors import (
    DatasetError,
    FileFormatError,
    GeometryError,
    LabelError,
    ParamCadError,
    ParameterBoundError,
    ParameterValueError,
    PointCloudError,
    SpecError,
)
from paramcad.io import read_step, write_step
from paramcad.measure import Measurement, MeasureConfig
from paramcad.parts import FamilyPart, make_part, write_part_files
from paramcad.reconstruct import MeshResult, ReconstructConfig, reconstruct_mesh
from paramcad.spec import (
    CATEGORIES,
    LABEL_NAMES,
    LABELS,
    PAPER_BOUNDS,
    PARAMETER_NAMES,
    DesignSpec,
    ParameterVector,
    bounds_for,
)

__version__ = "0.1.0"

# Functions whose modules pull in torch or the CAD kernel: resolved on first use.
_LAZY = {
    "measure_solid": "paramcad.measure",
    "measure_mesh": "paramcad.measure",
    "measure_cloud": "paramcad.measure",
    "measure_points": "paramcad.measure",
    "classify": "paramcad.semantics.classifier",
    "ReconstructedPart": "paramcad.pipeline",
    "reconstruct_part": "paramcad.pipeline",
}


def __getattr__(name: str):
    if name == "generate":  # the callable subpackage (torch): paramcad.generate(spec, ...)
        import importlib

        return importlib.import_module("paramcad.generate")
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'paramcad' has no attribute {name!r}")

__all__ = [
    "CATEGORIES",
    "DatasetError",
    "DesignSpec",
    "FamilyPart",
    "FileFormatError",
    "GeometryError",
    "LABELS",
    "LABEL_NAMES",
    "LabelError",
    "MeasureConfig",
    "Measurement",
    "MeshResult",
    "PAPER_BOUNDS",
    "PARAMETER_NAMES",
    "ParamCadError",
    "ParameterBoundError",
    "ParameterValueError",
    "ParameterVector",
    "PointCloudError",
    "ReconstructConfig",
    "ReconstructedPart",
    "SpecError",
    "bounds_for",
    "classify",
    "dataset",
    "generate",
    "make_part",
    "measure_cloud",
    "measure_mesh",
    "measure_points",
    "measure_solid",
    "metrics",
    "read_step",
    "reconstruct",
    "reconstruct_mesh",
    "reconstruct_part",
    "write_part_files",
    "write_step",
]
