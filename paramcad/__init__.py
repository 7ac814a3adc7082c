"""paramcad: design intent -> editable CAD on the OpenCascade kernel.

Data flow: ``spec`` (parameters, labels, request) -> ``generate`` (diffusion)
-> ``reconstruct`` (points -> mesh) -> ``brep`` (mesh -> solid) -> ``edit``
-> ``io`` (STEP AP242, STL). ``measure`` (the six parameters) and ``metrics``
(distances) are shared math used by every stage. Heavy dependencies (OCP,
build123d, torch) are imported when first used, not by ``import paramcad``.
"""

from paramcad import dataset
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
from paramcad.parts import FamilyPart, make_part, write_part_files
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
    "PAPER_BOUNDS",
    "PARAMETER_NAMES",
    "ParamCadError",
    "ParameterBoundError",
    "ParameterValueError",
    "ParameterVector",
    "PointCloudError",
    "SpecError",
    "bounds_for",
    "dataset",
    "make_part",
    "read_step",
    "write_part_files",
    "write_step",
]
