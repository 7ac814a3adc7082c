"""Parametric part families of the three categories (electronics, appliance, vehicle).

Each family is a :class:`generators.base.Family`: a frozen, ranged parameter
dataclass, a deterministic sampler, a pure ``build(params) -> build123d.Solid``
(one valid closed solid), the part's declared interfaces and its feature facts.
Importing this package is cheap; build123d is imported on the first ``build``.
"""

from __future__ import annotations

from generators.appliance import CONTROL_KNOB, MOUNTING_BRACKET
from generators.base import Family
from generators.electronics import DEVICE_SHELL, MOTOR_CAN, RADOME
from generators.vehicle import FLANGED_BRACKET, HUB_CAP
from paramcad.errors import SpecError
from paramcad.spec.params import CATEGORIES

__all__ = ["FAMILIES", "UnknownFamilyError", "families_for", "get_family"]

FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (DEVICE_SHELL, MOTOR_CAN, RADOME, CONTROL_KNOB, MOUNTING_BRACKET, FLANGED_BRACKET, HUB_CAP)
}


class UnknownFamilyError(KeyError):
    """A family name that is not in FAMILIES; the message lists the known names."""

    def __str__(self) -> str:  # KeyError would show the repr of its argument
        return str(self.args[0])


def families_for(category: str) -> list[Family]:
    """Families of ``category`` ("electronics", "appliance", "vehicle"), in FAMILIES order."""
    if category not in CATEGORIES:
        raise SpecError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    return [f for f in FAMILIES.values() if f.category == category]


def get_family(name: str) -> Family:
    """The family called ``name``; raises UnknownFamilyError listing the known names."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise UnknownFamilyError(f"unknown part family {name!r}; known: {', '.join(FAMILIES)}") from None
