"""Common types of the part families: parameters, interfaces, feature facts.

A family is data plus pure functions: a frozen dataclass of its own parameters
(mm, with bounds), ``build(params) -> build123d.Solid``, the part's declared
interfaces, and the geometric facts from which the semantic labels follow
(``paramcad.spec.labels``). Sampling is deterministic from a seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Callable, Literal, Mapping

import numpy as np

__all__ = [
    "ParamRange",
    "Interface",
    "PartFeatures",
    "Family",
    "param_range",
    "ranges_of",
    "check_ranges",
    "sample_uniform",
    "sample_constrained",
    "blend_continuity",
    "G2_SETBACK",
]

# Setback of a curvature-continuous (G2) corner blend, in units of its nominal
# radius times tan(turn / 2): the quintic blend of generators._cad then has, at
# a 90 degree corner, a smallest radius of curvature equal to the nominal one.
G2_SETBACK = 1.0 / 0.7427

InterfaceKind = Literal["mounting_face", "hole_axis", "mating_plane", "shaft_axis"]


@dataclass(frozen=True)
class ParamRange:
    """Bound of one family parameter: [lower, upper] in ``unit``."""

    lower: float
    upper: float
    unit: str = "mm"
    integer: bool = False
    doc: str = ""


def param_range(lower: float, upper: float, unit: str = "mm", integer: bool = False, doc: str = "") -> Any:
    """Dataclass field whose metadata carries its ParamRange (no default)."""
    return field(metadata={"range": ParamRange(lower, upper, unit, integer, doc)})


def ranges_of(params_type: type) -> dict[str, ParamRange]:
    """Name -> ParamRange of every ranged field of a family parameter dataclass."""
    return {f.name: f.metadata["range"] for f in fields(params_type) if "range" in f.metadata}


def check_ranges(params: Any) -> None:
    """Raise ParameterBoundError if a family parameter is outside its range."""
    from paramcad.errors import ParameterBoundError, ParameterValueError

    for name, r in ranges_of(type(params)).items():
        v = getattr(params, name)
        if not np.isfinite(v):
            raise ParameterValueError(f"{type(params).__name__}.{name} must be finite, got {v}")
        if not (r.lower <= v <= r.upper):
            raise ParameterBoundError(f"{type(params).__name__}.{name}", float(v), r.lower, r.upper, r.unit)


def sample_uniform(params_type: type, rng: np.random.Generator, **fixed: Any) -> dict[str, Any]:
    """Uniform draw of every ranged field (integers inclusive); ``fixed`` overrides."""
    out: dict[str, Any] = {}
    for name, r in ranges_of(params_type).items():
        if name in fixed:
            out[name] = fixed[name]
        elif r.integer:
            out[name] = int(rng.integers(int(r.lower), int(r.upper) + 1))
        else:
            out[name] = float(rng.uniform(r.lower, r.upper))
    return out


def sample_constrained(
    params_type: type,
    rng: np.random.Generator,
    repair: Callable[[dict[str, Any]], dict[str, Any] | None],
    max_draws: int = 500,
) -> Any:
    """Uniform draws passed through ``repair`` until one is admissible.

    ``repair`` enforces the derived constraints of a family on a draw of
    ``sample_uniform`` (clamping inside the ranges), or returns None to reject
    it; the first accepted draw is returned as ``params_type``. Deterministic
    given the rng state; raises ParameterValueError after ``max_draws`` rejections.
    """
    from paramcad.errors import ParameterValueError

    for _ in range(max_draws):
        values = repair(sample_uniform(params_type, rng))
        if values is not None:
            params = params_type(**values)
            check_ranges(params)
            return params
    raise ParameterValueError(f"no admissible {params_type.__name__} in {max_draws} draws")


def blend_continuity(has_g1: bool, has_g2: bool) -> Literal["G0", "G1", "G2"]:
    """Class of a part's blends: G1 if any is a tangent arc or fillet, G2 if
    all are curvature-continuous (G2 blends, splines), G0 if it has none."""
    return "G1" if has_g1 else "G2" if has_g2 else "G0"


@dataclass(frozen=True)
class Interface:
    """A declared interface of a part: where it mates with other parts.

    origin : (3,) float, mm, a point on the face / axis.
    direction : (3,) float, unit normal of a face or plane, or the axis direction.
    radius : mm, for hole and shaft axes.
    """

    kind: InterfaceKind
    name: str
    origin: tuple[float, float, float]
    direction: tuple[float, float, float]
    radius: float | None = None


@dataclass(frozen=True)
class PartFeatures:
    """Geometric facts a family knows about one of its parts (mm).

    These, with the measured six parameters, decide the semantic labels
    (``paramcad.spec.labels``). Counts are of features actually in the solid.
    """

    n_through_holes: int = 0
    hole_radii: tuple[float, ...] = ()
    n_bosses: int = 0
    n_ribs: int = 0
    n_cutouts: int = 0
    n_vent_slots: int = 0
    n_spokes: int = 0
    fillet_radius: float = 0.0
    chamfer: float = 0.0
    wall: float = 0.0
    is_axisymmetric_base: bool = False
    is_hollow: bool = False
    has_flange: bool = False
    has_d_flat: bool = False
    has_snap_features: bool = False
    has_grip_texture: bool = False
    has_pointer_mark: bool = False
    has_dome: bool = False
    has_collar: bool = False
    has_recess: bool = False
    has_slot: bool = False
    has_lip: bool = False
    has_draft: bool = False
    bolt_pattern: Literal["none", "circular", "rectangular", "linear"] = "none"
    continuity: Literal["G0", "G1", "G2"] = "G0"

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Family:
    """One parametric part family.

    name : unique id, e.g. "device_shell".
    category : "electronics", "appliance" or "vehicle".
    params_type : frozen dataclass of the family's parameters (mm, ranged).
    sample : rng -> params (deterministic given the rng state).
    build : params -> build123d.Solid (valid, closed, positive volume).
    interfaces : params -> tuple of Interface.
    features : params -> PartFeatures.
    """

    name: str
    category: str
    params_type: type
    sample: Callable[[np.random.Generator], Any]
    build: Callable[[Any], Any]
    interfaces: Callable[[Any], tuple[Interface, ...]]
    features: Callable[[Any], PartFeatures]
    description: str = ""

    def sample_seeded(self, seed: int) -> Any:
        """Parameters drawn from ``np.random.default_rng(seed)``."""
        return self.sample(np.random.default_rng(seed))

    def ranges(self) -> Mapping[str, ParamRange]:
        return ranges_of(self.params_type)
