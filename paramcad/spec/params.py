"""The six design parameters: names, units, bounds and loss normalisation.

Paper section II.B.2 fixes the parameter vector c in R^6 (length, curvature,
thickness, symmetry, volume, local thickness) and its bounds; section II.C.2
fixes the normalisation of the consistency loss (length / 500, curvature x 100,
thickness / 10). The other three scale factors are ours (docs/parameters.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Iterable, Mapping

import numpy as np

from paramcad.errors import ParameterBoundError, ParameterValueError, SpecError

__all__ = [
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "CATEGORIES",
    "Bound",
    "PAPER_BOUNDS",
    "CATEGORY_BOUNDS",
    "NORMALISATION",
    "bounds_for",
    "normalisation_vector",
    "ParameterVector",
]

PARAMETER_NAMES: tuple[str, ...] = (
    "length",
    "curvature",
    "thickness",
    "symmetry",
    "volume",
    "local_thickness",
)

PARAMETER_UNITS: Mapping[str, str] = {
    "length": "mm",
    "curvature": "mm^-1",
    "thickness": "mm",
    "symmetry": "",
    "volume": "cm^3",
    "local_thickness": "mm",
}

CATEGORIES: tuple[str, ...] = ("electronics", "appliance", "vehicle")


@dataclass(frozen=True)
class Bound:
    """Closed interval [lower, upper] of one parameter, in its unit."""

    lower: float
    upper: float

    def contains(self, value: float) -> bool:
        return self.lower <= value <= self.upper

    def clip(self, value: float) -> float:
        return min(max(value, self.lower), self.upper)


# Paper section II.B.2: "length [50, 500] mm, curvature [0.01, 1.0] mm^-1,
# thickness [1.0, 10.0] mm, symmetry [0.3, 0.95], volume [50, 300] cm^3, and
# local thickness [2, 10] mm".
PAPER_BOUNDS: Mapping[str, Bound] = {
    "length": Bound(50.0, 500.0),
    "curvature": Bound(0.01, 1.0),
    "thickness": Bound(1.0, 10.0),
    "symmetry": Bound(0.3, 0.95),
    "volume": Bound(50.0, 300.0),
    "local_thickness": Bound(2.0, 10.0),
}

# Where a category's parts cannot all fall inside the paper's bounds, the
# category declares its own (docs/parameters.md, "Category bounds", gives the
# measured ranges of the 1,200-part dataset that set them). Anything not
# listed uses the paper's bound.
# - symmetry: our mirror score is ~1.0 on exactly symmetric parts and the
#   brackets with offset bosses reach 0.08-0.12, so [0.05, 1.0] everywhere.
# - curvature: flat brackets with sharp edges measure 0.000-0.003 mm^-1.
# - local thickness: uniform 1.5 mm walls have a P90 thickness of 1.5 mm.
# - appliance volume: a hollow control knob is 12-60 cm^3.
_SYMMETRY = Bound(0.05, 1.0)
CATEGORY_BOUNDS: Mapping[str, Mapping[str, Bound]] = {
    "electronics": {"symmetry": _SYMMETRY, "curvature": Bound(0.0, 1.0), "local_thickness": Bound(1.5, 10.0)},
    "appliance": {"symmetry": _SYMMETRY, "curvature": Bound(0.0, 1.0), "volume": Bound(10.0, 300.0)},
    "vehicle": {"symmetry": _SYMMETRY, "curvature": Bound(0.0, 1.0), "local_thickness": Bound(1.5, 10.0)},
}

# Scale s_k so that s_k * c_k is the normalised term of the consistency loss
# (Formula 8). Paper: length / 500, curvature x 100, thickness / 10. Ours:
# symmetry x 1 (already in [0, 1]), volume / 300 (its upper bound, like length
# and thickness), local thickness / 10 (same unit and bound as thickness).
NORMALISATION: Mapping[str, float] = {
    "length": 1.0 / 500.0,
    "curvature": 100.0,
    "thickness": 1.0 / 10.0,
    "symmetry": 1.0,
    "volume": 1.0 / 300.0,
    "local_thickness": 1.0 / 10.0,
}


def bounds_for(category: str | None = None) -> dict[str, Bound]:
    """Bounds of the six parameters for ``category`` (paper bounds if None)."""
    out = dict(PAPER_BOUNDS)
    if category is not None:
        if category not in CATEGORY_BOUNDS:
            raise SpecError(f"unknown category {category!r}; expected one of {CATEGORIES}")
        out.update(CATEGORY_BOUNDS[category])
    return out


@dataclass(frozen=True)
class ParameterVector:
    """Any subset of the six design parameters; missing ones are ``None``.

    Units: length mm, curvature mm^-1, thickness mm, symmetry (0..1),
    volume cm^3, local thickness mm. Construction checks every given value is
    finite and inside ``bounds_for(category)``; an error names the parameter
    and its bound.
    """

    length: float | None = None
    curvature: float | None = None
    thickness: float | None = None
    symmetry: float | None = None
    volume: float | None = None
    local_thickness: float | None = None
    category: str | None = None

    def __post_init__(self) -> None:
        bounds = bounds_for(self.category)
        for name in PARAMETER_NAMES:
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ParameterValueError(
                    f"parameter {name!r} must be a number, got {type(value).__name__}"
                )
            value = float(value)
            if not math.isfinite(value):
                raise ParameterValueError(f"parameter {name!r} must be finite, got {value}")
            b = bounds[name]
            if not b.contains(value):
                raise ParameterBoundError(name, value, b.lower, b.upper, PARAMETER_UNITS[name])
            object.__setattr__(self, name, value)

    # -- conversions -------------------------------------------------------
    def as_dict(self) -> dict[str, float]:
        """The given parameters only, by name."""
        return {n: getattr(self, n) for n in PARAMETER_NAMES if getattr(self, n) is not None}

    @property
    def given(self) -> tuple[str, ...]:
        return tuple(n for n in PARAMETER_NAMES if getattr(self, n) is not None)

    def to_array(self) -> np.ndarray:
        """(6,) float64 in PARAMETER_NAMES order, NaN where not given."""
        return np.array(
            [np.nan if getattr(self, n) is None else getattr(self, n) for n in PARAMETER_NAMES],
            dtype=np.float64,
        )

    def mask(self) -> np.ndarray:
        """(6,) bool, True where the parameter is given."""
        return ~np.isnan(self.to_array())

    def normalised(self) -> np.ndarray:
        """(6,) float64 scaled by NORMALISATION, NaN where not given."""
        return self.to_array() * normalisation_vector()

    @classmethod
    def from_array(cls, values: Iterable[float], category: str | None = None) -> "ParameterVector":
        """Inverse of ``to_array``: NaN entries become ``None``."""
        vals = [float(v) for v in values]
        if len(vals) != len(PARAMETER_NAMES):
            raise ParameterValueError(f"expected {len(PARAMETER_NAMES)} values, got {len(vals)}")
        kw = {n: (None if math.isnan(v) else v) for n, v in zip(PARAMETER_NAMES, vals)}
        return cls(category=category, **kw)

    @classmethod
    def from_dict(cls, values: Mapping[str, float], category: str | None = None) -> "ParameterVector":
        unknown = set(values) - set(PARAMETER_NAMES)
        if unknown:
            raise ParameterValueError(
                f"unknown parameter(s) {sorted(unknown)}; expected a subset of {PARAMETER_NAMES}"
            )
        return cls(category=category, **dict(values))

    def replace(self, **changes: float | None) -> "ParameterVector":
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        kw.update(changes)
        return ParameterVector(**kw)


def normalisation_vector() -> np.ndarray:
    """(6,) float64 scale factors in PARAMETER_NAMES order."""
    return np.array([NORMALISATION[n] for n in PARAMETER_NAMES], dtype=np.float64)
