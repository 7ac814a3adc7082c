"""DesignSpec: the request every later stage takes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from paramcad.errors import SpecError
from paramcad.spec.labels import LABEL_NAMES, canonical_label, check_contradictions, labels_to_vector
from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES, ParameterVector

__all__ = ["DesignSpec"]


@dataclass(frozen=True, init=False)
class DesignSpec:
    """What a part should be: a category, any subset of the six parameters, labels.

    >>> DesignSpec(category="electronics", length=180, thickness=2.5,
    ...            labels=["symmetrical structure", "streamlined"])

    Validated on construction: the category must be one of ``CATEGORIES`` (or
    None for any), every parameter finite and inside ``bounds_for(category)``,
    every label (or synonym) in the dictionary, no two labels contradictory.
    Labels are stored by their dictionary names, in dictionary order.
    """

    category: str | None
    params: ParameterVector
    labels: tuple[str, ...] = field(default=())

    def __init__(self, category: str | None = None, *, labels: Iterable[str] = (),
                 params: ParameterVector | Mapping[str, float] | None = None, **values: float) -> None:
        if category is not None and category not in CATEGORIES:
            raise SpecError(f"unknown category {category!r}; expected one of {CATEGORIES}")
        unknown = set(values) - set(PARAMETER_NAMES)
        if unknown:
            raise SpecError(f"unknown field(s) {sorted(unknown)}; parameters are {PARAMETER_NAMES}")
        if isinstance(labels, str):
            labels = [s for s in labels.split(",") if s.strip()]
        names = {canonical_label(n) for n in labels}
        check_contradictions(names)
        merged: dict[str, float] = {}
        if isinstance(params, ParameterVector):
            merged.update(params.as_dict())
        elif params is not None:
            merged.update(params)
        merged.update({k: v for k, v in values.items() if v is not None})
        object.__setattr__(self, "category", category)
        object.__setattr__(self, "params", ParameterVector.from_dict(merged, category=category))
        object.__setattr__(self, "labels", tuple(n for n in LABEL_NAMES if n in names))

    def __getattr__(self, name: str) -> Any:
        if name in PARAMETER_NAMES:
            return getattr(self.params, name)
        raise AttributeError(name)

    def label_vector(self) -> np.ndarray:
        """(50,) uint8 multi-hot vector of the requested labels."""
        return labels_to_vector(self.labels)

    def as_dict(self) -> dict[str, Any]:
        return {"category": self.category, "params": self.params.as_dict(), "labels": list(self.labels)}

    @property
    def parsed(self) -> Any:
        """The ``paramcad.semantics.text.ParseResult`` of a spec made by :meth:`parse`, else None."""
        return self.__dict__.get("_parsed")

    @property
    def unplaced(self) -> tuple[str, ...]:
        """Phrases of the parsed text that the parser could not place (() if not parsed)."""
        return tuple(self.parsed.unplaced) if self.parsed is not None else ()

    @classmethod
    def parse(cls, text: str, *, mapping: bool = True) -> "DesignSpec":
        """A spec from a design sentence (``paramcad.semantics.text.parse_text``).

        Category, labels (synonyms and inflections), explicit numbers with
        units; the other parameters from the semantics -> parameters mapping
        (``mapping=False``: explicit numbers only). ``spec.parsed`` holds the
        full result, ``spec.unplaced`` the phrases that could not be placed.
        Contradictions raise LabelError, out-of-bound numbers ParameterBoundError.
        """
        from paramcad.semantics.text import parse_text

        result = parse_text(text, mapping=mapping)
        spec = cls(result.category, labels=result.labels, params=result.params)
        object.__setattr__(spec, "_parsed", result)
        return spec

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DesignSpec":
        return cls(d.get("category"), labels=d.get("labels", ()), params=d.get("params") or {})
