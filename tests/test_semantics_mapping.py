"""Semantics -> parameters: the paper's worked examples, bounds, Formula 6, weight files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from paramcad.errors import FileFormatError
from paramcad.semantics.mapping import (DEFAULT_MAPPING_DIR, bound_arrays, label_ranges, load_mapper,
                                        map_labels, text_label_vector)
from paramcad.spec.labels import LABEL_NAMES, label_index
from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES, bounds_for


def _onehot(*names: str, base: float = 0.0) -> np.ndarray:
    v = np.full(len(LABEL_NAMES), base)
    for n in names:
        v[label_index(n)] = 1.0
    return v


@pytest.mark.parametrize("category", [None, *CATEGORIES])
def test_collar_curve_paper_example(category: str | None) -> None:
    mapper = load_mapper()
    for probs in (_onehot("collar curve"), text_label_vector(["collar curve"], category=category)):
        v = map_labels(probs, category, mapper).values
        assert v["curvature"] == pytest.approx(0.35, abs=0.05)
        assert v["length"] == pytest.approx(320.0, abs=20.0)


@pytest.mark.parametrize("category", [None, *CATEGORIES])
def test_structural_support_paper_example(category: str | None) -> None:
    mapper = load_mapper()
    for probs in (_onehot("structural support"), text_label_vector(["structural support"], category=category)):
        v = map_labels(probs, category, mapper).values
        assert v["length"] >= 150.0 and v["local_thickness"] >= 6.0 and v["symmetry"] >= 0.85


def test_definition_ranges_apply() -> None:
    v = map_labels(_onehot("thin-walled", "small part")).values
    assert v["thickness"] <= 2.5 and v["length"] <= 120.0
    v = map_labels(_onehot("thick-walled", "large part")).values
    assert v["thickness"] >= 5.0 and v["length"] >= 250.0


def test_conflicting_ranges_are_reported() -> None:
    r = map_labels(_onehot("collar curve", "small part"))  # length 300-340 vs <= 120
    assert r.conflicts and {p for _, p in r.conflicts} == {"length"}
    assert bounds_for(None)["length"].contains(r.values["length"])


@given(st.lists(st.floats(0.0, 1.0), min_size=50, max_size=50), st.sampled_from([None, *CATEGORIES]))
def test_outputs_inside_design_bounds(probs: list[float], category: str | None) -> None:
    r = map_labels(np.array(probs), category)
    b = bounds_for(category)
    for p in PARAMETER_NAMES:
        assert b[p].contains(r.values[p]), (p, r.values[p])


def test_learned_mlp_tracks_the_data_without_ranges() -> None:
    """The MLP alone (no ranges) orders parts by size: 'large part' longer than 'small part'."""
    m = load_mapper()
    big = m.mlp(text_label_vector(["large part"], mapper=m)[None])[0]
    small = m.mlp(text_label_vector(["small part"], mapper=m)[None])[0]
    assert big[0] > small[0] + 50.0
    cfg = json.loads((DEFAULT_MAPPING_DIR / "config.json").read_text())
    assert cfg["final"]["val_boundary"] < 1e-2


def test_label_ranges_intersect_paper_and_definition() -> None:
    r = label_ranges("structural support")
    assert r["symmetry"].lower == 0.85 and r["symmetry"].upper == 0.95
    assert label_ranges("collar curve")["curvature"].lower == pytest.approx(0.30)


def test_boundary_loss_matches_reference() -> None:
    torch = pytest.importorskip("torch")
    from paramcad.semantics.train_mapping import boundary_loss

    rng = np.random.default_rng(0)
    c = rng.normal(size=(7, 6)) * 2
    lo, hi = -np.ones(6), np.ones(6)
    ref = np.mean([sum((min(max(x, a), b) - x) ** 2 for x, a, b in zip(row, lo, hi)) for row in c])
    got = float(boundary_loss(torch.tensor(c), torch.tensor(lo), torch.tensor(hi)))
    assert got == pytest.approx(ref)
    assert float(boundary_loss(torch.zeros(3, 6), torch.tensor(lo), torch.tensor(hi))) == 0.0


def test_tiny_training_learns_and_saves(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from paramcad.semantics.train_mapping import MappingData, MappingTrainConfig, train_mapping

    rng = np.random.default_rng(1)
    labels = (rng.random((64, 50)) < 0.3).astype(float)
    lo, hi = bound_arrays("electronics")
    params = lo + (hi - lo) * (0.2 + 0.6 * labels[:, :6])  # parameter k follows label k
    data = MappingData(labels, params, np.array(["electronics"] * 64))
    mapper, curves = train_mapping(data, data, MappingTrainConfig(steps=300, eval_every=50, hide_max=0.0),
                                   out_dir=tmp_path / "m")
    assert curves["val_l2"][-1] < 0.5 * curves["val_l2"][0]
    again = load_mapper(tmp_path / "m")
    x = labels[:5]
    assert np.allclose(again.mlp(x), mapper.mlp(x), rtol=1e-5, atol=1e-6)


def test_bad_weight_files_raise(tmp_path: Path) -> None:
    d = tmp_path / "w"
    shutil.copytree(DEFAULT_MAPPING_DIR, d)
    (d / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(FileFormatError, match="cannot read"):
        load_mapper(d)
    shutil.rmtree(d)
    shutil.copytree(DEFAULT_MAPPING_DIR, d)
    cfg = json.loads((d / "config.json").read_text())
    cfg["label_names"] = cfg["label_names"][::-1]
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(FileFormatError, match="label dictionary"):
        load_mapper(d)
    cfg["label_names"] = list(LABEL_NAMES)
    cfg["kind"] = "something else"
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(FileFormatError, match="expected kind"):
        load_mapper(d)
    with pytest.raises(FileFormatError, match="missing"):
        load_mapper(tmp_path / "nowhere")
