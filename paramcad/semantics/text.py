"""Text front: a design sentence -> category, labels and explicit parameters.

``parse_text("a streamlined, symmetrical electronics housing with a modular
interface, about 180 mm long and 2.5 mm walls")`` finds

1. explicit quantities (a number, a unit and the word that names the
   parameter: "180 mm long", "length of 18 cm", "2.5 mm walls", "wall
   thickness 3 mm", "volume 120 cm³", "curvature 0.3 /mm", "symmetry 0.9");
   units are converted to the parameter's unit (mm, cm^3, mm^-1);
2. the category (a category word: "electronics", "appliance", "vehicle" and a
   few product nouns);
3. labels: word n-grams (longest first) matched against the dictionary's names
   and synonyms after a light stemming, so "symmetric", "symmetrical" and
   "symmetry" all name "symmetrical structure"; "no"/"without"/"not"/"non"
   before a label excludes it.

Everything else that is not a filler word ("a", "with", "and", ...) is
reported in ``ParseResult.unplaced``, never dropped silently. Contradictory
labels, a label excluded and requested at once, two values for one
parameter, or an explicit value outside a requested label's own range raise
``LabelError`` / ``SpecError`` naming both sides; a value outside the design
bounds raises the usual ``ParameterBoundError`` (from ``ParameterVector``).
Pure Python: no torch; the mapped parameters come from
``paramcad.semantics.mapping`` (numpy inference) when its weights load.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping

from paramcad.errors import LabelError, SpecError
from paramcad.spec.labels import CONTRADICTIONS, LABELS
from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES

__all__ = [
    "ParseResult",
    "Quantity",
    "parse_text",
    "stem",
    "CATEGORY_WORDS",
    "FILLER_WORDS",
    "PRODUCT_NOUNS",
]

# Category words (stemmed on lookup). A word here is consumed by the category
# only; "housing" stays a label synonym ("hollow shell").
CATEGORY_WORDS: Mapping[str, str] = {
    "electronics": "electronics", "electronic": "electronics", "device": "electronics",
    "phone": "electronics", "smartphone": "electronics", "radome": "electronics",
    "antenna": "electronics", "motor": "electronics", "gadget": "electronics",
    "appliance": "appliance", "appliances": "appliance", "household": "appliance",
    "kitchen": "appliance", "knob": "appliance", "home": "appliance",
    "vehicle": "vehicle", "automotive": "vehicle", "car": "vehicle", "truck": "vehicle",
    "wheel": "vehicle", "auto": "vehicle",
}

# What the object is called; placed (reported in ParseResult.nouns), no label.
PRODUCT_NOUNS: frozenset[str] = frozenset(
    """bracket brackets cover covers cap caps lid mount mounts holder frame panel plate can knob
    radome hub phone device appliance vehicle motor""".split()
)

FILLER_WORDS: frozenset[str] = frozenset(
    """a an the and or with of for to in on at by its it is be are that which this
    has have having featuring feature features include includes including plus some very
    quite fairly rather about around approximately approx roughly nearly almost circa
    design designed part component piece shape thing something product one also but
    should must needs need want wanted like as well made using use""".split()
)

_NEGATIONS = frozenset({"no", "without", "not", "non", "never"})

# ----------------------------------------------------------------- stemming

_SUFFIXES = ("ically", "ations", "ation", "ated", "ical", "ally", "ness", "ings", "ing", "ity",
             "ies", "ied", "ed", "es", "ic", "al", "ly", "s", "y", "e")


def stem(word: str) -> str:
    """Crude English stem: one suffix off, doubled final consonant undoubled.

    symmetric / symmetrical / symmetry -> "symmetr"; walls / walled / wall ->
    "wal"; streamlined / streamline -> "streamlin". Words of 4 letters or
    fewer are kept whole (so "rim", "cap" and "dome" stay themselves).
    """
    w = word.lower()
    if len(w) > 4:
        for suf in _SUFFIXES:
            if w.endswith(suf) and len(w) - len(suf) >= 3:
                w = w[: -len(suf)]
                break
    if len(w) >= 3 and w[-1] == w[-2] and w[-1] not in "aeiou":
        w = w[:-1]
    return w


_BREAK = ","


def _words(text: str) -> list[str]:
    """Lower-case words and numbers; punctuation between them becomes a break token ","."""
    toks = re.findall(r"\d+(?:\.\d+)?|[a-z]+|[,;:.()!?]", text.lower().replace("-", " "))
    return [_BREAK if t in ",;:.()!?" else t for t in toks]


def _key(words: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    return tuple(stem(w) for w in words)


# alias (word tuple as written, and stemmed) -> label name; an exact match wins
# over a stemmed one ("rounded" is "rounded corners", "round" is "revolved form")
_EXACT_KEYS: dict[tuple[str, ...], str] = {}
_ALIAS_KEYS: dict[tuple[str, ...], str] = {}
for _lab in LABELS:
    for _alias in (_lab.name, *_lab.synonyms):
        _EXACT_KEYS.setdefault(tuple(_words(_alias)), _lab.name)
        _ALIAS_KEYS.setdefault(_key(_words(_alias)), _lab.name)
# inflections the synonym lists do not spell out
for _extra, _name in (("symmetry", "symmetrical structure"), ("asymmetry", "asymmetric layout"),
                      ("streamline", "streamlined"), ("ventilated", "ventilation")):
    _ALIAS_KEYS.setdefault(_key(_words(_extra)), _name)
_MAX_NGRAM = max(len(k) for k in _ALIAS_KEYS)
_LABEL_BY_NAME = {lab.name: lab for lab in LABELS}

# ---------------------------------------------------------------- quantities

_NUM = r"(?P<num>\d+(?:\.\d+)?|\.\d+)"
_LEN_UNIT = r"(?P<unit>mm|millimet(?:er|re)s?|cm|centimet(?:er|re)s?|m|met(?:er|re)s?|in|inch|inches)"
_VOL_UNIT = r"(?P<unit>cm3|cm\^3|cm³|cc|ml|millilit(?:er|re)s?|l|lit(?:er|re)s?|mm3|mm\^3|mm³)"
_CURV_UNIT = r"(?P<unit>/\s*mm|per\s+mm|mm\^-1|mm-1|mm⁻¹|1/mm)"
_APPROX = r"(?:(?:about|around|approximately|approx\.?|roughly|nearly|circa|~)\s*)?"
_LENGTH_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
_VOLUME_TO_CM3 = {"cm3": 1.0, "ml": 1.0, "l": 1000.0, "mm3": 1e-3}


def _len_unit(u: str) -> float:
    u = u.lower()
    if u.startswith("milli"):
        return 1.0
    if u.startswith("centi"):
        return 10.0
    if u.startswith("met"):
        return 1000.0
    if u.startswith("inch"):
        return 25.4
    return _LENGTH_TO_MM[u]


def _vol_unit(u: str) -> float:
    u = u.lower().replace("^", "").replace("³", "3")
    if u in ("cc",) or u.startswith("millil"):
        return 1.0
    if u.startswith("lit"):
        return 1000.0
    return _VOLUME_TO_CM3[u]


def _pattern(*parts: str) -> re.Pattern[str]:
    return re.compile(r"\b" + r"\s*".join(parts) + r"(?![a-z0-9])", re.IGNORECASE)


_THICK_WORDS = r"(?:wall\s+thickness|walls?|shell\s+thickness|thickness|thick\s+walls?|thick)"
_LOCAL_WORDS = r"(?:local\s+thickness|locally|reinforced\s+to|reinforcement\s+of|ribs?\s+thickness|max(?:imum)?\s+thickness)"
# (parameter, converter kind, pattern) in order of precedence: the first
# pattern that claims a stretch of text wins it.
_QUANTITY_PATTERNS: tuple[tuple[str, str, re.Pattern[str]], ...] = (
    ("local_thickness", "len", _pattern(_LOCAL_WORDS, r"(?:of|=|:|is)?", _APPROX + _NUM, _LEN_UNIT, r"(?:thick)?")),
    ("local_thickness", "len", _pattern(_APPROX + _NUM, _LEN_UNIT, r"(?:thick\s+)?" + r"(?:local\s+thickness|locally|reinforcement|ribs?)")),
    ("volume", "vol", _pattern(r"(?:volume|material\s+volume)", r"(?:of|=|:|is)?", _APPROX + _NUM, _VOL_UNIT)),
    ("volume", "vol", _pattern(_APPROX + _NUM, _VOL_UNIT, r"(?:of\s+material|volume|material)?")),
    ("curvature", "curv", _pattern(r"curvature", r"(?:of|=|:|is)?", _APPROX + _NUM, _CURV_UNIT)),
    ("curvature", "curv", _pattern(_APPROX + _NUM, _CURV_UNIT, r"(?:curvature)?")),
    ("curvature", "radius", _pattern(r"radius\s+of\s+curvature", r"(?:of|=|:|is)?", _APPROX + _NUM, _LEN_UNIT)),
    ("symmetry", "ratio", _pattern(r"symmetry(?:\s+score)?", r"(?:of|=|:|is)?", _APPROX + r"(?P<num>\d+(?:\.\d+)?|\.\d+)", r"(?P<unit>%)?")),
    ("thickness", "len", _pattern(r"(?:wall\s+thickness|walls?|thickness|shell)", r"(?:of|=|:|is|are)?", _APPROX + _NUM, _LEN_UNIT, r"(?:thick)?")),
    ("thickness", "len", _pattern(_APPROX + _NUM, _LEN_UNIT, _THICK_WORDS)),
    ("length", "len", _pattern(r"(?:length|long|overall\s+length)", r"(?:of|=|:|is)?", _APPROX + _NUM, _LEN_UNIT)),
    ("length", "len", _pattern(_APPROX + _NUM, _LEN_UNIT, r"(?:long|in\s+length|length|overall)")),
)
@dataclass(frozen=True)
class Quantity:
    """An explicit value found in the text: parameter, value in its unit, the phrase."""

    parameter: str
    value: float
    phrase: str


@dataclass(frozen=True)
class ParseResult:
    """What the parser found in a sentence.

    category : one of CATEGORIES or None.
    labels : requested labels, dictionary names, dictionary order.
    excluded : labels negated in the text ("no ribs", "not symmetric").
    explicit : parameters given as numbers, by name, in the parameter's unit.
    quantities : the phrase behind each explicit value.
    mapped : parameters from the semantics -> parameters mapping (empty when
        it was not used); ``params`` = mapped updated by explicit.
    unplaced : phrases (maximal runs of non-filler words, or numbers) the
        parser could not place; they are reported, never dropped.
    matches : (phrase, label) for every label match.
    nouns : product nouns recognised as the object named ("bracket", "cover");
        they set no label and, unless also a category word, no category.
    notes : what the mapping could not do (a label's range skipped because it
        conflicts with another requested label's; no mapping weights).
    """

    text: str
    category: str | None
    labels: tuple[str, ...]
    excluded: tuple[str, ...] = ()
    explicit: Mapping[str, float] = field(default_factory=dict)
    quantities: tuple[Quantity, ...] = ()
    mapped: Mapping[str, float] = field(default_factory=dict)
    unplaced: tuple[str, ...] = ()
    matches: tuple[tuple[str, str], ...] = ()
    nouns: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def params(self) -> dict[str, float]:
        """Mapped parameters with the explicit ones written over them."""
        out = dict(self.mapped)
        out.update(self.explicit)
        return out

    def as_dict(self) -> dict[str, object]:
        return {
            "category": self.category, "labels": list(self.labels), "excluded": list(self.excluded),
            "explicit": dict(self.explicit), "mapped": dict(self.mapped), "params": self.params,
            "unplaced": list(self.unplaced), "nouns": list(self.nouns), "notes": list(self.notes), "matches": [list(m) for m in self.matches],
            "quantities": [{"parameter": q.parameter, "value": q.value, "phrase": q.phrase} for q in self.quantities],
        }


def _convert(kind: str, num: float, unit: str | None) -> float:
    if kind == "len":
        return num * _len_unit(unit or "mm")
    if kind == "vol":
        return num * _vol_unit(unit or "cm3")
    if kind == "curv":
        return num
    if kind == "radius":
        if num <= 0:
            raise SpecError(f"a radius of curvature must be positive, got {num:g}")
        return 1.0 / (num * _len_unit(unit or "mm"))
    if kind == "ratio":
        return num / 100.0 if unit == "%" else num
    raise AssertionError(kind)


def _extract_quantities(text: str) -> tuple[list[Quantity], str]:
    """Explicit quantities, and the text with their phrases blanked out."""
    found: list[Quantity] = []
    buf = list(text)
    for name, kind, pat in _QUANTITY_PATTERNS:
        for m in pat.finditer("".join(buf)):
            phrase = m.group(0).strip()
            value = _convert(kind, float(m.group("num")), m.groupdict().get("unit"))
            found.append(Quantity(name, value, phrase))
            buf[m.start(): m.end()] = [" "] * (m.end() - m.start())
    by_name: dict[str, Quantity] = {}
    for q in found:
        prev = by_name.get(q.parameter)
        if prev is not None and abs(prev.value - q.value) > 1e-9 * max(1.0, abs(q.value)):
            raise SpecError(f"two values for {q.parameter!r}: {prev.phrase!r} and {q.phrase!r}")
        by_name[q.parameter] = q
    return found, "".join(buf)


def _match_words(words: list[str]) -> tuple[str | None, list[tuple[str, str]], set[str], list[str], list[str]]:
    """Category, label matches (phrase, label), excluded labels, unplaced phrases, product nouns."""
    keys = _key(words)
    used = [False] * len(words)
    category: str | None = None
    cat_phrases: dict[str, str] = {}
    matches: list[tuple[str, str]] = []
    excluded: set[str] = set()
    nouns: list[str] = []
    i = 0
    while i < len(words):
        hit = None
        for n in range(min(_MAX_NGRAM, len(words) - i), 0, -1):
            if _BREAK in words[i: i + n]:
                continue
            name = _EXACT_KEYS.get(tuple(words[i: i + n])) or _ALIAS_KEYS.get(keys[i: i + n])
            if name is not None:
                hit = (n, name)
                break
        if hit is None:
            if words[i] in PRODUCT_NOUNS:
                nouns.append(words[i])
                used[i] = True
            cat = CATEGORY_WORDS.get(words[i])
            if cat is not None:
                if category is not None and cat != category:
                    raise SpecError(f"two categories named: {cat_phrases[category]!r} ({category}) and "
                                    f"{words[i]!r} ({cat})")
                category = cat
                cat_phrases.setdefault(cat, words[i])
                used[i] = True
            i += 1
            continue
        n, name = hit
        phrase = " ".join(words[i: i + n])
        j = i - 1
        while j >= 0 and words[j] in FILLER_WORDS and not used[j]:
            j -= 1
        if j >= 0 and words[j] in _NEGATIONS and not used[j]:
            excluded.add(name)
            used[j] = True
            phrase = f"{words[j]} {phrase}"
        else:
            matches.append((phrase, name))
        for k in range(i, i + n):
            used[k] = True
        i += n
    if category is None:
        for w in words:
            if w in CATEGORIES:
                category = w
    unplaced: list[str] = []
    run: list[str] = []
    for w, u in zip(words, used):
        if u or w in FILLER_WORDS or w in _NEGATIONS or w == _BREAK:
            if run:
                unplaced.append(" ".join(run))
                run = []
            continue
        run.append(w)
    if run:
        unplaced.append(" ".join(run))
    return category, matches, excluded, unplaced, nouns


def _check_labels(matches: list[tuple[str, str]], excluded: set[str]) -> None:
    phrase_of: dict[str, str] = {}
    for phrase, name in matches:
        phrase_of.setdefault(name, phrase)
    for a, b in CONTRADICTIONS:
        if a in phrase_of and b in phrase_of:
            raise LabelError(f"contradictory labels: {phrase_of[a]!r} ({a}) and {phrase_of[b]!r} ({b})")
    both = excluded & set(phrase_of)
    if both:
        name = sorted(both)[0]
        raise LabelError(f"label {name!r} is both requested ({phrase_of[name]!r}) and excluded")


def _check_label_ranges(labels: tuple[str, ...], explicit: Mapping[str, float], quantities: list[Quantity]) -> None:
    """An explicit value must satisfy the parameter ranges in a requested label's definition."""
    phrase = {q.parameter: q.phrase for q in quantities}
    for name in labels:
        for p, b in _LABEL_BY_NAME[name].param_ranges.items():
            if p in explicit and not b.contains(explicit[p]):
                raise LabelError(f"label {name!r} needs {p} in [{b.lower:g}, {b.upper:g}] but the text gives "
                                 f"{phrase[p]!r} ({explicit[p]:g})")


def parse_text(text: str, *, mapping: bool = True) -> ParseResult:
    """Parse a design sentence (see the module docstring).

    text : the sentence. mapping : fill the parameters the text does not give
    from the labels with the shipped semantics -> parameters mapping
    (``paramcad.semantics.mapping.map_labels``); skipped when its weights are
    missing. Raises LabelError / SpecError / ParameterBoundError as described.
    """
    if not isinstance(text, str) or not text.strip():
        raise SpecError("parse: expected a non-empty design sentence")
    quantities, rest = _extract_quantities(text)
    words = _words(rest)
    category, matches, excluded, unplaced, nouns = _match_words(words)
    _check_labels(matches, excluded)
    names = {n for _, n in matches}
    labels = tuple(lab.name for lab in LABELS if lab.name in names)
    explicit = {q.parameter: q.value for q in quantities}
    _check_label_ranges(labels, explicit, quantities)
    mapped: dict[str, float] = {}
    notes: list[str] = []
    if mapping:
        from paramcad.semantics.mapping import label_ranges, mapped_parameters_for_text

        result = mapped_parameters_for_text(labels, excluded=tuple(sorted(excluded)), category=category)
        if result is None:
            notes.append("no semantics -> parameters weights shipped: only explicit parameters are set")
        else:
            mapped = dict(result.values)
            for name, p in result.conflicts:
                b = label_ranges(name)[p]
                notes.append(f"{name!r}: its {p} range [{b.lower:g}, {b.upper:g}] was not applied (it conflicts "
                             f"with the range of a label applied before it)")
    ordered = {p: explicit[p] for p in PARAMETER_NAMES if p in explicit}
    return ParseResult(
        text=text, category=category, labels=labels,
        excluded=tuple(lab.name for lab in LABELS if lab.name in excluded),
        explicit=ordered, quantities=tuple(quantities), mapped=mapped,
        unplaced=tuple(unplaced), matches=tuple(matches), nouns=tuple(nouns), notes=tuple(notes),
    )
