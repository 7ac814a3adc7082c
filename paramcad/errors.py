"""Typed exceptions raised by paramcad.

Every error says what was wrong and where (which parameter, which file, which
array), so a script or CI log points straight at the bad input.
"""

from __future__ import annotations

__all__ = [
    "ParamCadError",
    "ParameterBoundError",
    "ParameterValueError",
    "LabelError",
    "SpecError",
    "PointCloudError",
    "GeometryError",
    "DatasetError",
    "FileFormatError",
]


class ParamCadError(Exception):
    """Base class of every error paramcad raises on purpose."""


class ParameterValueError(ParamCadError, ValueError):
    """A design parameter is non-finite, unknown or of the wrong type."""


class ParameterBoundError(ParameterValueError):
    """A design parameter lies outside its bound.

    Attributes: ``name`` (parameter), ``value``, ``lower``, ``upper``, ``unit``.
    """

    def __init__(self, name: str, value: float, lower: float, upper: float, unit: str) -> None:
        self.name, self.value, self.lower, self.upper, self.unit = name, value, lower, upper, unit
        u = f" {unit}" if unit else ""
        super().__init__(
            f"parameter {name!r} = {value:g}{u} is outside its bound [{lower:g}, {upper:g}]{u}"
        )


class LabelError(ParamCadError, ValueError):
    """An unknown semantic label, or labels that contradict each other."""


class SpecError(ParamCadError, ValueError):
    """A design request that cannot be valid (unknown category, bad field)."""


class PointCloudError(ParamCadError, ValueError):
    """A point cloud that is empty, non-finite or of the wrong shape."""


class GeometryError(ParamCadError, RuntimeError):
    """A solid or mesh that is invalid, open or empty where a closed one is needed."""


class DatasetError(ParamCadError, RuntimeError):
    """A dataset directory that is missing, incomplete or corrupted."""


class FileFormatError(ParamCadError, ValueError):
    """A file that is malformed, truncated or of an unexpected format."""
