"""The parameter vector, the label dictionary and DesignSpec."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from paramcad.errors import LabelError, ParameterBoundError, ParameterValueError, SpecError
from paramcad.spec import (CONTRADICTIONS, LABEL_NAMES, LABELS, NORMALISATION, PAPER_BOUNDS, PARAMETER_NAMES,
                           DesignSpec, LabelContext, ParameterVector, assign_labels, canonical_label,
                           labels_to_vector, vector_to_labels)


def test_paper_bounds_and_normalisation():
    assert PARAMETER_NAMES == ("length", "curvature", "thickness", "symmetry", "volume", "local_thickness")
    expect = {"length": (50, 500), "curvature": (0.01, 1.0), "thickness": (1, 10), "symmetry": (0.3, 0.95),
              "volume": (50, 300), "local_thickness": (2, 10)}
    assert {k: (b.lower, b.upper) for k, b in PAPER_BOUNDS.items()} == expect
    assert NORMALISATION["length"] == 1 / 500 and NORMALISATION["curvature"] == 100
    assert NORMALISATION["thickness"] == 1 / 10


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_out_of_range_names_parameter_and_bound(name):
    b = PAPER_BOUNDS[name]
    for bad in (b.lower - 1e-3 * max(1, b.lower), b.upper * 1.01 + 1e-6):
        with pytest.raises(ParameterBoundError) as err:
            ParameterVector(**{name: bad})
        assert err.value.name == name and name in str(err.value)
        assert f"{b.lower:g}" in str(err.value) and f"{b.upper:g}" in str(err.value)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(bad):
    with pytest.raises(ParameterValueError, match="length"):
        ParameterVector(length=bad)


def test_non_number_rejected():
    with pytest.raises(ParameterValueError, match="thickness"):
        ParameterVector(thickness="3")  # type: ignore[arg-type]
    with pytest.raises(ParameterValueError):
        ParameterVector(thickness=True)  # type: ignore[arg-type]


@st.composite
def subsets(draw):
    vals = {}
    for n in PARAMETER_NAMES:
        if draw(st.booleans()):
            b = PAPER_BOUNDS[n]
            vals[n] = draw(st.floats(b.lower, b.upper, allow_nan=False))
    return vals


@given(subsets())
def test_any_subset_round_trips_through_arrays(vals):
    pv = ParameterVector(**vals)
    arr = pv.to_array()
    assert arr.shape == (6,)
    assert set(pv.given) == set(vals)
    assert np.array_equal(pv.mask(), [n in vals for n in PARAMETER_NAMES])
    assert ParameterVector.from_array(arr) == pv
    norm = pv.normalised()
    for k, n in enumerate(PARAMETER_NAMES):
        if n in vals:
            assert norm[k] == pytest.approx(vals[n] * NORMALISATION[n])
        else:
            assert np.isnan(norm[k])


def test_dictionary_has_50_unique_labels_with_definitions():
    assert len(LABELS) == 50 == len(set(LABEL_NAMES))
    for lab in LABELS:
        assert lab.definition and callable(lab.rule)
    for a, b in CONTRADICTIONS:
        assert a in LABEL_NAMES and b in LABEL_NAMES
    # The paper's worked mappings are kept.
    collar = LABELS[LABEL_NAMES.index("collar curve")]
    assert (collar.paper_ranges["curvature"].lower, collar.paper_ranges["curvature"].upper) == (0.30, 0.40)
    support = LABELS[LABEL_NAMES.index("structural support")]
    assert support.param_ranges["length"].lower == 150 and support.param_ranges["local_thickness"].lower == 6


def test_synonyms_and_unknown_labels():
    assert canonical_label("Symmetric") == "symmetrical structure"
    assert canonical_label("thin  walls") == "thin-walled"
    assert canonical_label("D-bore") == "D-shaft bore"
    with pytest.raises(LabelError, match="unknown semantic label"):
        canonical_label("sparkly")


def test_label_vectors_round_trip():
    names = ("streamlined", "flange", "spoked")
    v = labels_to_vector(names)
    assert v.shape == (50,) and v.sum() == 3
    assert vector_to_labels(v) == names
    with pytest.raises(LabelError):
        vector_to_labels(np.zeros(49))


def _ctx(**over):
    feats = dict(n_through_holes=4, hole_radii=(3.0, 3.0, 3.0, 3.0), n_bosses=0, n_ribs=3, n_cutouts=0,
                 n_vent_slots=0, n_spokes=0, fillet_radius=4.0, chamfer=0.0, wall=4.0, is_axisymmetric_base=False,
                 is_hollow=False, has_flange=True, has_d_flat=False, has_snap_features=False, has_grip_texture=False,
                 has_pointer_mark=False, has_dome=False, has_collar=False, has_recess=False, has_slot=False,
                 has_lip=False, has_draft=False, bolt_pattern="rectangular", continuity="G1")
    feats.update(over)
    params = dict(length=200.0, curvature=0.05, thickness=4.0, symmetry=0.97, volume=120.0, local_thickness=8.0)
    return LabelContext(features=feats, params=params, extents=(200.0, 80.0, 40.0),
                        interface_kinds=("mounting_face", "hole_axis", "mating_plane"))


def test_assign_labels_follows_definitions():
    got = set(assign_labels(_ctx()))
    for expected in ("symmetrical structure", "structural support", "stiffening ribs", "mounting holes",
                     "rectangular bolt pattern", "flange", "rounded corners", "surface continuity",
                     "modular interface", "solid body", "local reinforcement"):
        assert expected in got
    for absent in ("asymmetric layout", "hollow shell", "sharp edges", "spoked", "thin-walled"):
        assert absent not in got
    # No assignment ever violates a contradiction.
    for a, b in CONTRADICTIONS:
        assert not (a in got and b in got)


def test_design_spec_validates_and_canonicalises():
    s = DesignSpec(category="electronics", length=180, thickness=2.5, labels=["Streamlined", "symmetric"])
    assert s.length == 180.0 and s.thickness == 2.5 and s.curvature is None
    assert s.labels == ("streamlined", "symmetrical structure")
    assert s.label_vector().sum() == 2
    assert DesignSpec.from_dict(s.as_dict()) == s
    with pytest.raises(SpecError, match="category"):
        DesignSpec(category="furniture")
    with pytest.raises(ParameterBoundError, match="length"):
        DesignSpec(category="vehicle", length=10)
    with pytest.raises(LabelError, match="contradict"):
        DesignSpec(labels=["symmetric", "asymmetric"])
    with pytest.raises(SpecError, match="unknown field"):
        DesignSpec(lenght=100)


def test_category_bounds_widen_only_where_declared():
    from paramcad.spec import CATEGORY_BOUNDS, bounds_for

    for cat, over in CATEGORY_BOUNDS.items():
        b = bounds_for(cat)
        for name in PARAMETER_NAMES:
            if name not in over:
                assert b[name] == PAPER_BOUNDS[name]
    assert ParameterVector(symmetry=0.99, category="electronics").symmetry == 0.99
    with pytest.raises(ParameterBoundError, match="symmetry"):
        ParameterVector(symmetry=0.99)  # the paper's bound when no category is given
    assert ParameterVector(volume=20.0, category="appliance").volume == 20.0
    with pytest.raises(ParameterBoundError, match="volume"):
        ParameterVector(volume=20.0, category="vehicle")
