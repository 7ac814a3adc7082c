"""The 50-label semantic dictionary (paper section II.B.1), ground-truth side.

Each label has a machine-checkable definition over a part's geometric facts
(``generators.base.PartFeatures``), its declared interfaces and its measured
six parameters, so the dataset's labels follow from geometry, not from taste.
Where the paper gives a label -> parameter mapping (collar curve, structural
support) it is kept as ``paper_ranges``; ``param_ranges`` are the parameter
conditions that are part of a label's own definition.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from paramcad.errors import LabelError
from paramcad.spec.params import Bound

__all__ = [
    "LabelContext",
    "SemanticLabel",
    "LABELS",
    "LABEL_NAMES",
    "CONTRADICTIONS",
    "label_index",
    "canonical_label",
    "assign_labels",
    "labels_to_vector",
    "vector_to_labels",
    "check_contradictions",
]


@dataclass(frozen=True)
class LabelContext:
    """What a label definition may look at.

    features : PartFeatures.as_dict() of the part.
    params : measured six parameters by name (mm, mm^-1, -, cm^3, mm).
    extents : (3,) principal extents, mm, descending.
    interface_kinds : kinds of the part's declared interfaces (with repeats).
    """

    features: Mapping[str, Any]
    params: Mapping[str, float]
    extents: tuple[float, float, float]
    interface_kinds: tuple[str, ...] = ()

    def f(self, key: str) -> Any:
        return self.features[key]

    def p(self, key: str) -> float:
        return float(self.params[key])

    @property
    def aspect(self) -> float:
        """Length over width of the principal extents."""
        return self.extents[0] / max(self.extents[1], 1e-9)

    @property
    def flatness(self) -> float:
        """Height over length of the principal extents."""
        return self.extents[2] / max(self.extents[0], 1e-9)

    def n_interfaces(self, *kinds: str) -> int:
        return sum(k in kinds for k in self.interface_kinds)


@dataclass(frozen=True)
class SemanticLabel:
    """One dictionary entry: name, synonyms, definition text and rule."""

    name: str
    definition: str
    rule: Callable[[LabelContext], bool]
    synonyms: tuple[str, ...] = ()
    param_ranges: Mapping[str, Bound] = field(default_factory=dict)
    paper_ranges: Mapping[str, Bound] = field(default_factory=dict)


def _L(name: str, definition: str, rule: Callable[[LabelContext], bool], synonyms: Iterable[str] = (),
       param_ranges: Mapping[str, Bound] | None = None, paper_ranges: Mapping[str, Bound] | None = None) -> SemanticLabel:
    return SemanticLabel(name, definition, rule, tuple(synonyms), dict(param_ranges or {}), dict(paper_ranges or {}))


_INF = float("inf")

LABELS: tuple[SemanticLabel, ...] = (
    # --- overall form ------------------------------------------------------
    _L("streamlined", "doubly curved main surface (dome) with tangent-continuous (G1 or G2) blends",
       lambda c: c.f("has_dome") and c.f("continuity") in ("G1", "G2"),
       ("aerodynamic", "sleek", "flowing", "smooth form")),
    _L("symmetrical structure", "mirror score about the best principal plane >= 0.90",
       lambda c: c.p("symmetry") >= 0.90, ("symmetric", "symmetrical", "mirror symmetric", "balanced"),
       param_ranges={"symmetry": Bound(0.90, 1.0)}),
    _L("asymmetric layout", "mirror score about the best principal plane < 0.80",
       lambda c: c.p("symmetry") < 0.80, ("asymmetric", "asymmetrical", "unsymmetric", "lopsided"),
       param_ranges={"symmetry": Bound(0.0, 0.80)}),
    _L("revolved form", "base body is a solid or shell of revolution",
       lambda c: c.f("is_axisymmetric_base"), ("axisymmetric", "turned", "round", "rotational")),
    _L("domed surface", "has a doubly curved dome or crown surface",
       lambda c: c.f("has_dome"), ("dome", "domed", "crowned", "convex top")),
    _L("elongated", "principal length >= 2.5 x principal width",
       lambda c: c.aspect >= 2.5, ("long", "slender", "oblong")),
    _L("compact footprint", "principal length < 1.3 x principal width",
       lambda c: c.aspect < 1.3, ("compact", "square footprint", "round footprint")),
    _L("low profile", "principal height <= 0.15 x principal length",
       lambda c: c.flatness <= 0.15, ("flat", "slim", "low-profile", "thin profile")),
    _L("tall profile", "principal height >= 0.45 x principal length",
       lambda c: c.flatness >= 0.45, ("tall", "deep", "high profile")),
    _L("large part", "length >= 250 mm", lambda c: c.p("length") >= 250.0, ("large", "big", "oversized"),
       param_ranges={"length": Bound(250.0, _INF)}),
    _L("small part", "length <= 120 mm", lambda c: c.p("length") <= 120.0, ("small", "miniature", "tiny"),
       param_ranges={"length": Bound(0.0, 120.0)}),
    _L("lightweight", "material volume < 50 cm^3", lambda c: c.p("volume") < 50.0,
       ("light", "low mass", "material-saving"), param_ranges={"volume": Bound(0.0, 50.0)}),
    _L("heavy-duty", "material volume >= 150 cm^3", lambda c: c.p("volume") >= 150.0,
       ("heavy duty", "robust", "massive", "rugged"), param_ranges={"volume": Bound(150.0, _INF)}),
    # --- walls ---------------------------------------------------------------
    _L("thin-walled", "median wall thickness <= 2.5 mm", lambda c: c.p("thickness") <= 2.5,
       ("thin wall", "thin walls", "slim walls"), param_ranges={"thickness": Bound(0.0, 2.5)}),
    _L("thick-walled", "median wall thickness >= 5 mm", lambda c: c.p("thickness") >= 5.0,
       ("thick wall", "thick walls", "sturdy walls"), param_ranges={"thickness": Bound(5.0, _INF)}),
    _L("uniform wall", "local thickness <= 1.5 x median wall thickness",
       lambda c: c.p("local_thickness") <= 1.5 * c.p("thickness"), ("even wall", "constant thickness")),
    _L("local reinforcement", "local thickness >= 2 x median wall thickness",
       lambda c: c.p("local_thickness") >= 2.0 * c.p("thickness"), ("reinforced", "thickened", "locally thickened")),
    _L("hollow shell", "the body is a shell around a cavity", lambda c: c.f("is_hollow"),
       ("hollow", "shelled", "housing", "enclosure", "casing")),
    _L("solid body", "the body has no cavity (plate, bracket or solid)", lambda c: not c.f("is_hollow"),
       ("solid", "plate-like")),
    _L("structural support", "two or more ribs or gussets, length >= 150 mm, local thickness >= 6 mm, symmetry >= 0.85",
       lambda c: c.f("n_ribs") >= 2 and c.p("length") >= 150.0 and c.p("local_thickness") >= 6.0 and c.p("symmetry") >= 0.85,
       ("support", "load bearing", "load-bearing", "supporting structure"),
       param_ranges={"length": Bound(150.0, _INF), "local_thickness": Bound(6.0, _INF), "symmetry": Bound(0.85, 1.0)},
       paper_ranges={"length": Bound(150.0, 500.0), "local_thickness": Bound(6.0, 10.0), "symmetry": Bound(0.85, 0.95)}),
    _L("stiffening ribs", "two or more ribs, gussets or webs", lambda c: c.f("n_ribs") >= 2,
       ("ribbed", "ribs", "gussets", "webbed", "stiffened")),
    # --- curvature and continuity ---------------------------------------------
    _L("surface continuity", "all main blends at least tangent-continuous (G1 or G2)",
       lambda c: c.f("continuity") in ("G1", "G2"), ("continuous surface", "smooth surface", "seamless", "tangent continuous")),
    _L("curvature continuous", "curvature-continuous (G2) main surface",
       lambda c: c.f("continuity") == "G2", ("G2", "class-A", "curvature-continuous")),
    _L("sharp edges", "edges left sharp (G0, no blends)", lambda c: c.f("continuity") == "G0",
       ("sharp", "crisp edges", "angular", "edgy")),
    _L("rounded corners", "blend radius >= 2 mm", lambda c: c.f("fillet_radius") >= 2.0,
       ("rounded", "filleted", "soft corners", "radiused")),
    _L("large blend radius", "blend radius >= 8 mm", lambda c: c.f("fillet_radius") >= 8.0,
       ("generous radius", "large fillets", "soft edges")),
    _L("chamfered edges", "has chamfered edges", lambda c: c.f("chamfer") > 0.0, ("chamfer", "chamfered", "bevelled", "beveled")),
    _L("highly curved", "area-weighted mean curvature >= 0.08 mm^-1", lambda c: c.p("curvature") >= 0.08,
       ("curvy", "strongly curved", "organic"), param_ranges={"curvature": Bound(0.08, _INF)}),
    _L("flat faced", "area-weighted mean curvature <= 0.03 mm^-1", lambda c: c.p("curvature") <= 0.03,
       ("flat faces", "planar", "prismatic", "boxy"), param_ranges={"curvature": Bound(0.0, 0.03)}),
    _L("collar curve", "a circular collar, rim ring or skirt around the body",
       lambda c: c.f("has_collar"), ("collar", "rim", "neck ring", "skirt"),
       paper_ranges={"curvature": Bound(0.30, 0.40), "length": Bound(300.0, 340.0)}),
    _L("draft angle", "walls drafted for moulding", lambda c: c.f("has_draft"), ("drafted", "tapered walls", "moulding draft")),
    # --- interfaces and holes -----------------------------------------------
    _L("modular interface", "two or more declared mounting faces or mating planes",
       lambda c: c.n_interfaces("mounting_face", "mating_plane") >= 2,
       ("modular", "interface", "interfaces", "mountable", "mating interface")),
    _L("planar mounting face", "at least one declared planar mounting face",
       lambda c: c.n_interfaces("mounting_face") >= 1, ("mounting face", "mounting surface", "base face")),
    _L("shaft interface", "a declared shaft axis (bore or shaft boss)", lambda c: c.n_interfaces("shaft_axis") >= 1,
       ("shaft", "axle", "spindle interface", "shaft boss")),
    _L("mounting holes", "two or more through holes", lambda c: c.f("n_through_holes") >= 2,
       ("holes", "bolt holes", "screw holes", "fixing holes")),
    _L("bolt circle", "holes on a circular bolt pattern", lambda c: c.f("bolt_pattern") == "circular",
       ("pitch circle", "circular bolt pattern", "PCD")),
    _L("rectangular bolt pattern", "holes on a rectangular pattern", lambda c: c.f("bolt_pattern") == "rectangular",
       ("rectangular holes", "four-corner fixing", "grid holes")),
    _L("linear hole row", "holes in a straight row", lambda c: c.f("bolt_pattern") == "linear",
       ("hole row", "inline holes")),
    _L("large bore", "a through hole of radius >= 6 mm", lambda c: max(c.f("hole_radii") or (0.0,)) >= 6.0,
       ("large hole", "bore", "central bore")),
    _L("screw bosses", "two or more bosses", lambda c: c.f("n_bosses") >= 2, ("bosses", "screw posts", "standoffs")),
    _L("flange", "has a mounting flange", lambda c: c.f("has_flange"), ("flanged", "mounting flange", "flange plate")),
    _L("D-shaft bore", "bore with a flat for a D-shaft", lambda c: c.f("has_d_flat"), ("D bore", "d-flat", "keyed bore")),
    _L("snap fit", "snap hooks or clip features", lambda c: c.f("has_snap_features"), ("snap", "clip", "clips", "snap-fit", "latch")),
    # --- surface details ------------------------------------------------------
    _L("grip texture", "grip ribs or knurling on a handled surface", lambda c: c.f("has_grip_texture"),
       ("grip", "knurled", "knurl", "grippy", "textured grip")),
    _L("pointer mark", "an indicator mark or pointer", lambda c: c.f("has_pointer_mark"), ("indicator", "pointer", "marker line")),
    _L("recessed panel", "a recess or pocket on a face", lambda c: c.f("has_recess"), ("recess", "pocket", "recessed", "inset panel")),
    _L("ventilation", "vent slots or windows", lambda c: c.f("n_vent_slots") >= 1, ("vented", "vents", "vent slots", "louvres", "cooling slots")),
    _L("port cut-outs", "openings for connectors or ports", lambda c: c.f("n_cutouts") >= 1, ("ports", "cut-outs", "cutouts", "openings", "connector openings")),
    _L("slotted", "an elongated slot", lambda c: c.f("has_slot"), ("slot", "slots", "adjustment slot")),
    _L("spoked", "three or more spokes", lambda c: c.f("n_spokes") >= 3, ("spokes", "spoke pattern")),
)

LABEL_NAMES: tuple[str, ...] = tuple(lab.name for lab in LABELS)
if len(LABEL_NAMES) != 50 or len(set(LABEL_NAMES)) != 50:
    raise AssertionError(f"the dictionary must hold 50 distinct labels, has {len(set(LABEL_NAMES))}")

# Pairs of labels that cannot both hold (their definitions exclude each other).
CONTRADICTIONS: tuple[tuple[str, str], ...] = (
    ("symmetrical structure", "asymmetric layout"),
    ("thin-walled", "thick-walled"),
    ("uniform wall", "local reinforcement"),
    ("hollow shell", "solid body"),
    ("sharp edges", "surface continuity"),
    ("sharp edges", "curvature continuous"),
    ("elongated", "compact footprint"),
    ("low profile", "tall profile"),
    ("large part", "small part"),
    ("lightweight", "heavy-duty"),
    ("highly curved", "flat faced"),
)

_INDEX = {n: i for i, n in enumerate(LABEL_NAMES)}
_ALIASES: dict[str, str] = {}
for _lab in LABELS:
    for _alias in (_lab.name, *_lab.synonyms):
        _key = " ".join(_alias.lower().replace("-", " ").split())
        if _ALIASES.get(_key, _lab.name) != _lab.name:
            raise AssertionError(f"alias {_alias!r} names two labels")
        _ALIASES[_key] = _lab.name


def canonical_label(name: str) -> str:
    """Dictionary name of ``name`` or one of its synonyms (case, '-' and spaces ignored)."""
    key = " ".join(str(name).lower().replace("-", " ").split())
    try:
        return _ALIASES[key]
    except KeyError:
        raise LabelError(f"unknown semantic label {name!r}; see paramcad.LABEL_NAMES") from None


def label_index(name: str) -> int:
    """Position of a label (or synonym) in the 50-vector."""
    return _INDEX[canonical_label(name)]


def check_contradictions(names: Iterable[str]) -> None:
    """Raise LabelError if two of ``names`` contradict each other."""
    got = {canonical_label(n) for n in names}
    for a, b in CONTRADICTIONS:
        if a in got and b in got:
            raise LabelError(f"labels {a!r} and {b!r} contradict each other")


def assign_labels(ctx: LabelContext) -> tuple[str, ...]:
    """Names of every label whose definition holds for ``ctx``, in dictionary order."""
    return tuple(lab.name for lab in LABELS if bool(lab.rule(ctx)))


def labels_to_vector(names: Iterable[str]) -> np.ndarray:
    """(50,) uint8 multi-hot vector in dictionary order."""
    v = np.zeros(len(LABEL_NAMES), dtype=np.uint8)
    for n in names:
        v[label_index(n)] = 1
    return v


def vector_to_labels(vector: Any, threshold: float = 0.5) -> tuple[str, ...]:
    """Names where ``vector`` (50,) >= threshold."""
    arr = np.asarray(vector, dtype=np.float64).reshape(-1)
    if arr.shape != (len(LABEL_NAMES),):
        raise LabelError(f"label vector must have shape ({len(LABEL_NAMES)},), got {arr.shape}")
    return tuple(n for n, x in zip(LABEL_NAMES, arr) if x >= threshold)
