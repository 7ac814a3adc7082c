"""Text front: a table of phrasings (good and bad), units, unplaced words, errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from paramcad import DesignSpec
from paramcad.errors import LabelError, ParameterBoundError, SpecError
from paramcad.semantics.text import parse_text, stem

ISSUE_TEXT = ("a streamlined, symmetrical electronics housing with a modular interface, "
              "about 180 mm long and 2.5 mm walls")

# (text, category, labels that must be found, explicit parameters)
GOOD = [
    (ISSUE_TEXT, "electronics",
     {"streamlined", "symmetrical structure", "modular interface", "hollow shell"},
     {"length": 180.0, "thickness": 2.5}),
    ("symmetric vehicle bracket, length of 25 cm", "vehicle", {"symmetrical structure"}, {"length": 250.0}),
    ("a part with mirror symmetry, 0.3 m long", None, {"symmetrical structure"}, {"length": 300.0}),
    ("Streamline appliance knob with modular interfaces", "appliance", {"streamlined", "modular interface"}, {}),
    ("wall thickness 3 mm, volume 120 cm³", None, set(), {"thickness": 3.0, "volume": 120.0}),
    ("walls of 0.4 cm and 80 cc of material", None, set(), {"thickness": 4.0, "volume": 80.0}),
    ("a 150 ml housing, 3.5 mm thick", None, {"hollow shell"}, {"volume": 150.0, "thickness": 3.5}),
    ("curvature 0.05 /mm, symmetry 0.9", None, set(), {"curvature": 0.05, "symmetry": 0.9}),
    ("symmetry of 90%", None, set(), {"symmetry": 0.9}),
    ("radius of curvature 20 mm", None, set(), {"curvature": 0.05}),
    ("local thickness 8 mm, ribbed, 3 mm walls", None, {"stiffening ribs"}, {"local_thickness": 8.0, "thickness": 3.0}),
    ("Thin-walled, rounded, vented electronics casing", "electronics",
     {"thin-walled", "rounded corners", "ventilation", "hollow shell"}, {}),
    ("a collar curve and bolt holes", None, {"collar curve", "mounting holes"}, {}),
    ("structural support with gussets, 200 mm in length", None, {"structural support", "stiffening ribs"},
     {"length": 200.0}),
    ("a large bore and a D bore", None, {"large bore", "D-shaft bore"}, {}),
]


@pytest.mark.parametrize("text,category,labels,explicit", GOOD)
def test_good_phrasings(text: str, category: str | None, labels: set[str], explicit: dict[str, float]) -> None:
    r = parse_text(text, mapping=False)
    assert r.category == category
    assert labels <= set(r.labels), (labels - set(r.labels), r.matches)
    assert set(r.explicit) == set(explicit)
    for k, v in explicit.items():
        assert r.explicit[k] == pytest.approx(v)
    assert r.unplaced == ()


def test_inflections_name_one_label() -> None:
    for word in ("symmetric", "symmetrical", "symmetry", "Symmetrical", "symmetrically"):
        assert parse_text(f"a {word} part", mapping=False).labels == ("symmetrical structure",), word
    for word in ("asymmetric", "asymmetrical", "asymmetry", "lopsided"):
        assert parse_text(f"an {word} part", mapping=False).labels == ("asymmetric layout",), word
    assert stem("walls") == stem("walled") == stem("wall")
    assert stem("streamlined") == stem("streamline")


def test_unplaced_words_are_reported() -> None:
    r = parse_text("a purple symmetric housing that glows, 40 mm", mapping=False)
    assert "purple" in r.unplaced
    assert "glows" in r.unplaced
    assert any("40" in u for u in r.unplaced)  # a length with no word naming the parameter
    assert set(r.labels) == {"symmetrical structure", "hollow shell"}


def test_negation_excludes() -> None:
    r = parse_text("a housing without ribs, not symmetric", mapping=False)
    assert "stiffening ribs" in r.excluded and "symmetrical structure" in r.excluded
    assert "stiffening ribs" not in r.labels and "symmetrical structure" not in r.labels
    with pytest.raises(LabelError, match="both requested"):
        parse_text("ribbed, without ribs", mapping=False)


@pytest.mark.parametrize("text,error,match", [
    ("symmetric and asymmetric", LabelError, "symmetric.*asymmetric"),
    ("thin walls but thick-walled", LabelError, "thin.*thick"),
    ("a hollow solid", LabelError, "hollow.*solid"),
    ("900 mm long", ParameterBoundError, "length"),
    ("0.5 mm walls", ParameterBoundError, "thickness"),
    ("volume 2 l", ParameterBoundError, "volume"),
    ("180 mm long and 20 cm long", SpecError, "two values for 'length'"),
    ("an electronics vehicle", SpecError, "two categories"),
    ("a small part, 300 mm long", LabelError, "small part"),
    ("", SpecError, "non-empty"),
])
def test_bad_phrasings(text: str, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        DesignSpec.parse(text, mapping=False)


def test_design_spec_parse_merges_mapping_explicit_wins() -> None:
    spec = DesignSpec.parse(ISSUE_TEXT)
    assert spec.category == "electronics"
    assert spec.length == 180.0 and spec.thickness == 2.5  # explicit numbers win
    assert spec.parsed.mapped["length"] != 180.0 or spec.parsed.mapped["thickness"] != 2.5
    assert set(spec.params.given) == {"length", "curvature", "thickness", "symmetry", "volume", "local_thickness"}
    assert spec.unplaced == ()
    bare = DesignSpec.parse(ISSUE_TEXT, mapping=False)
    assert set(bare.params.given) == {"length", "thickness"}


def test_collar_curve_text_maps_to_paper_values() -> None:
    spec = DesignSpec.parse("an antenna radome with a collar curve")
    assert 0.30 <= spec.curvature <= 0.40
    assert 300.0 <= spec.length <= 340.0


def test_cli_parse_prints_json() -> None:
    out = subprocess.run([sys.executable, "-m", "paramcad.cli", "parse", ISSUE_TEXT],
                         capture_output=True, text=True, check=True).stdout
    d = json.loads(out)
    assert d["category"] == "electronics" and d["params"]["length"] == 180.0
    assert "unplaced" in d
    bad = subprocess.run([sys.executable, "-m", "paramcad.cli", "parse", "symmetric and asymmetric"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "contradict" in bad.stderr


def test_conflicting_label_ranges_are_noted_not_dropped() -> None:
    r = parse_text("a small part with a collar curve")
    assert set(r.labels) == {"small part", "collar curve"}
    assert r.params["length"] <= 120.0  # the definition of "small part" (applied first: same score, dictionary order)
    assert any("collar curve" in n and "length" in n for n in r.notes)
