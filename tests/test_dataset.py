"""Dataset builder: contents, determinism, resume after a kill, loader errors."""

import json
from pathlib import Path

import numpy as np
import pytest

from paramcad.dataset import BuildConfig, build_dataset, load, plan_parts
from paramcad.dataset.build import stratified_split
from paramcad.errors import DatasetError
from paramcad.spec import CATEGORIES, LABEL_NAMES

SMALL = BuildConfig(per_category=2, points=256, dense_points=1024, seed=7)


@pytest.fixture(scope="module")
def built(small_dataset):
    """The session's small dataset (tests/conftest.py), built with SMALL's settings."""
    out, manifest = small_dataset
    assert json.loads((out / "build.json").read_text()) == SMALL.identity()
    return out, manifest


def test_plan_is_stratified_and_covers_every_family():
    from generators import FAMILIES

    tasks = plan_parts(BuildConfig(per_category=400))
    assert len(tasks) == 1200 and len({t.id for t in tasks}) == 1200
    for cat in CATEGORIES:
        cat_tasks = [t for t in tasks if t.category == cat]
        assert len(cat_tasks) == 400
        counts = {s: sum(t.split == s for t in cat_tasks) for s in ("train", "val", "test")}
        assert counts == {"train": 280, "val": 60, "test": 60}
    assert {t.family for t in tasks} == set(FAMILIES)


def test_stratified_split_shares():
    splits = stratified_split(100, (0.7, 0.15, 0.15), np.random.default_rng(0))
    assert splits.count("train") == 70 and splits.count("val") == 15 and splits.count("test") == 15


def test_records_have_the_documented_fields(built):
    out, manifest = built
    ds = load(out)
    assert len(ds) == 6 == manifest["counts"]["total"]
    for rec in ds:
        assert rec.points.shape == (256, 3) and rec.points.dtype == np.float32
        assert rec.normals.shape == (256, 3)
        assert np.allclose(np.linalg.norm(rec.normals, axis=1), 1.0, atol=1e-4)
        assert rec.dense.shape == (1024, 3) and rec.dense_normals.shape == (1024, 3)
        assert rec.params.shape == (6,) and np.all(np.isfinite(rec.params))
        assert rec.labels.shape == (len(LABEL_NAMES),) and set(np.unique(rec.labels)) <= {0, 1}
        assert rec.category in CATEGORIES and rec.split in ("train", "val", "test")
        assert rec.family_params and isinstance(rec.family_params, dict)
        assert list(rec.label_names) == [n for n, b in zip(LABEL_NAMES, rec.labels) if b]
        # the cloud lies inside the measured principal extents of the part
        assert float(np.ptp(rec.points, axis=0).max()) <= rec.meta["measurement"]["length"] * 1.05 + 1.0
    assert sum(manifest["label_frequency"].values()) == sum(int(r.labels.sum()) for r in ds)
    assert len(ds.split("train")) + len(ds.split("val")) + len(ds.split("test")) == 6


def test_same_seed_same_bytes_and_resume_after_kill(built, tmp_path):
    out, _ = built
    partial = build_dataset(tmp_path, SMALL, workers=1, progress=False, limit=2)  # "killed" after 2 parts
    assert partial["complete"] is False and partial["missing"] == 4
    with pytest.raises(DatasetError, match="no manifest"):
        load(tmp_path)
    # a half-written temp file from a kill is ignored and does not block the resume
    (tmp_path / "parts" / ".electronics-0001.safetensors.x.safetensors").write_bytes(b"\0" * 10)
    build_dataset(tmp_path, SMALL, workers=1, progress=False)
    for f in sorted((out / "parts").glob("*.safetensors")):
        assert f.read_bytes() == (tmp_path / "parts" / f.name).read_bytes(), f.name
    assert (out / "manifest.json").read_bytes() == (tmp_path / "manifest.json").read_bytes()


def test_other_settings_in_same_directory_refused(built):
    out, _ = built
    with pytest.raises(DatasetError, match="other settings"):
        build_dataset(out, BuildConfig(per_category=2, points=256, dense_points=1024, seed=8), progress=False)


def test_corrupted_part_and_missing_dir_raise(built, tmp_path):
    out, _ = built
    with pytest.raises(DatasetError):
        load(tmp_path / "nowhere")
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    ds = load(copy)
    victim = copy / "parts" / f"{ds.ids[0]}.safetensors"
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(DatasetError, match="cannot read"):
        ds[0]
    (copy / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match="malformed"):
        load(copy)


def test_bad_build_settings_raise():
    with pytest.raises(DatasetError):
        BuildConfig(per_category=0)
    with pytest.raises(DatasetError):
        BuildConfig(split=(0.5, 0.5, 0.5))


def test_dask_backend_builds_the_same_parts(built, tmp_path):
    pytest.importorskip("dask.distributed")
    out, _ = built
    build_dataset(tmp_path, SMALL, workers=2, backend="dask", progress=False)
    for f in sorted((out / "parts").glob("*.safetensors")):
        assert f.read_bytes() == (tmp_path / "parts" / f.name).read_bytes(), f.name
