"""Design intent: the six parameters, the label dictionary and the request type."""

from paramcad.spec.design import DesignSpec
from paramcad.spec.labels import (
    CONTRADICTIONS,
    LABEL_NAMES,
    LABELS,
    LabelContext,
    SemanticLabel,
    assign_labels,
    canonical_label,
    labels_to_vector,
    vector_to_labels,
)
from paramcad.spec.params import (
    CATEGORIES,
    CATEGORY_BOUNDS,
    NORMALISATION,
    PAPER_BOUNDS,
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    Bound,
    ParameterVector,
    bounds_for,
    normalisation_vector,
)

__all__ = [
    "Bound",
    "CATEGORIES",
    "CATEGORY_BOUNDS",
    "CONTRADICTIONS",
    "DesignSpec",
    "LABELS",
    "LABEL_NAMES",
    "LabelContext",
    "NORMALISATION",
    "PAPER_BOUNDS",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "ParameterVector",
    "SemanticLabel",
    "assign_labels",
    "bounds_for",
    "canonical_label",
    "labels_to_vector",
    "normalisation_vector",
    "vector_to_labels",
]
