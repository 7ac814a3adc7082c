"""Shape semantics (paper section II.B): text front, label classifier, semantics -> parameters.

- ``text``: a design sentence -> category, labels, explicit parameters (no torch).
- ``mapping``: label probabilities -> the six parameters (MLP + analytic ranges; numpy inference).
- ``pointnet2`` / ``classifier``: PointNet++ multi-label classifier (torch, imported on use).
- ``features``: the structured geometric-primitive vector fed to the classifier.
"""

from paramcad.semantics.mapping import MappedParameters, SemanticMapper, load_mapper, map_labels
from paramcad.semantics.text import ParseResult, Quantity, parse_text

__all__ = [
    "MappedParameters",
    "ParseResult",
    "Quantity",
    "SemanticMapper",
    "load_mapper",
    "map_labels",
    "parse_text",
]
