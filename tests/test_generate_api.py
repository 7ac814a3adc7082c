"""paramcad.generate(spec) on the shipped checkpoint, and the `paramcad generate` CLI."""

import json

import numpy as np
import pytest

import paramcad
from paramcad.errors import ParameterBoundError
from paramcad.generate import DEFAULT_CHECKPOINT, SamplingError, load_default_model
from paramcad.spec import DesignSpec


def test_shipped_checkpoint_is_the_trained_full_dataset_model():
    files = {p.name: p.stat().st_size for p in DEFAULT_CHECKPOINT.iterdir()}
    assert set(files) == {"config.json", "model.safetensors"}
    assert sum(files.values()) <= 20 * 2**20  # the 20 MB limit
    ck = load_default_model()
    meta = ck.metadata
    assert meta["train_parts"] == 840 and meta["steps"] >= 1000  # the 70 % train split of the 1,200-part build
    assert 1_000_000 <= meta["parameters"] <= 2_000_000
    assert ck.coord_scale_mm == 100.0


def test_generate_shapes_determinism_and_units():
    spec = DesignSpec("electronics", length=180, thickness=2.5, labels=["symmetrical structure", "streamlined"])
    a = paramcad.generate(spec, n=2, steps=10, seed=3, correction=False)
    b = paramcad.generate(spec, n=2, steps=10, seed=3, correction=False)
    c = paramcad.generate(spec, n=2, steps=10, seed=4, correction=False)
    assert a.points.shape == (2, 2048, 3) and np.isfinite(a.points).all()
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.allclose(a.points, c.points)
    assert np.asarray(a).shape == (2, 2048, 3) and len(a) == 2
    assert a.requested[0] == 180 and np.isnan(a.requested[1]) and a.measured.shape == (2, 6)
    d = a.as_dict()
    assert d["request"]["category"] == "electronics" and set(d["samples"][0]["deviation"]) == {"length", "thickness"}
    json.dumps(d)  # JSON-able


def test_generate_accepts_mappings_none_and_other_resolutions():
    r = paramcad.generate({"category": "vehicle", "length": 250.0}, n=1, steps=5, points=1000, correction=False)
    assert r.points.shape == (1, 1000, 3) and r.spec.category == "vehicle"
    r = paramcad.generate(None, n=1, steps=5, points=5000, correction=False)
    assert r.points.shape == (1, 5000, 3) and r.spec is None and np.isnan(r.requested).all()


def test_generate_rejects_bad_requests():
    with pytest.raises(SamplingError, match="points"):
        paramcad.generate(None, points=500)
    with pytest.raises(SamplingError, match="n must"):
        paramcad.generate(None, n=0)
    with pytest.raises(SamplingError, match="spec must"):
        paramcad.generate(3.5)
    with pytest.raises(ParameterBoundError, match="length"):
        paramcad.generate({"length": 5000.0})


def test_correction_lowers_the_consistency_loss():
    """Over 6 samples (3 seeds x 2) of the shipped model at the default sampler, Formula 10
    lowers L_cons; one seed alone is noise (seed 1: 0.247 -> 0.251 with the interval sampler,
    seeds 2 and 3: -15 %)."""
    from paramcad.spec.params import normalisation_vector

    spec = {"category": "appliance", "length": 120.0, "thickness": 3.0}
    s = normalisation_vector()
    l_off, l_on = [], []
    for seed in (1, 2, 3):
        off = paramcad.generate(spec, n=2, steps=20, seed=seed, correction=False)
        on = paramcad.generate(spec, n=2, steps=20, seed=seed, correction=True, eta_correction=0.1,
                               correction_steps=12)
        assert on.l_cons is not None
        # l_cons of the uncorrected run is not computed by sample(); measure it the same way
        given = ~np.isnan(off.requested)
        l_off.extend((((off.measured - off.requested) * s)[:, given] ** 2).sum(1))
        l_on.extend((((on.measured - on.requested) * s)[:, given] ** 2).sum(1))
    assert np.mean(l_on) < 0.98 * np.mean(l_off)


def test_cli_generate_writes_clouds_previews_and_json(tmp_path):
    from paramcad.cli import main
    from paramcad.io import read_point_cloud

    out = tmp_path / "gen"
    rc = main(["generate", "--category", "electronics", "--length", "180", "--thickness", "2.5",
               "--labels", "symmetrical structure,streamlined", "-n", "2", "--points", "2048", "--steps", "5",
               "--no-correction", "-o", str(out)])
    assert rc == 0
    summary = json.loads((out / "generated.json").read_text())
    assert summary["requested"] == {"length": 180.0, "thickness": 2.5}
    assert summary["request"]["labels"] == ["streamlined", "symmetrical structure"] or \
        set(summary["request"]["labels"]) == {"streamlined", "symmetrical structure"}
    for i in range(2):
        assert read_point_cloud(out / f"generated_{i:03d}.ply").shape == (2048, 3)
        assert np.load(out / f"generated_{i:03d}.npz")["points"].shape == (2048, 3)
        assert (out / f"generated_{i:03d}.png").stat().st_size > 1000
        assert set(summary["samples"][i]["measured"]) == set(paramcad.PARAMETER_NAMES)
    assert summary["sampler"]["steps"] == 5 and summary["sampler"]["correction"] is False
    assert summary["sampler"]["length_box"] == 1.05 and summary["sampler"]["condition_t_max"] == 600
    assert main(["generate", "--length", "180", "--length-box", "0", "--steps", "2", "--no-correction",
                 "--no-png", "--format", "npz", "-o", str(out)]) == 0
    assert json.loads((out / "generated.json").read_text())["sampler"]["length_box"] is None
    assert main(["generate", "--length", "9999", "-o", str(out)]) == 2  # out of bounds: a clear error, exit 2
    assert main(["generate", "--length", "180", "--thickness", "2.5", "--steps", "2", "--correction-steps", "1",
                 "--strong-correction", "--no-png", "--format", "npz", "-o", str(out)]) == 0
    sampler = json.loads((out / "generated.json").read_text())["sampler"]
    assert sampler["eta_correction"] == 0.1 and sampler["correction_weights"] == [1, 0.1, 1, 1, 1, 1]
    assert main(["generate", "--length", "180", "--steps", "2", "--correction-steps", "1", "--strong-correction",
                 "--eta", "0.01", "--correction-weights", "0,0,1,0,0,1", "--no-png", "--format", "npz",
                 "-o", str(out)]) == 0
    sampler = json.loads((out / "generated.json").read_text())["sampler"]  # explicit flags win
    assert sampler["eta_correction"] == 0.01 and sampler["correction_weights"] == [0, 0, 1, 0, 0, 1]
    assert sampler["plane_refresh"] == 10  # the default: g's mirror plane tracked, searched every 10 steps
    for flag, want in (("0", None), ("3", 3)):
        assert main(["generate", "--length", "180", "--steps", "2", "--correction-steps", "2", "--plane-refresh",
                     flag, "--no-png", "--format", "npz", "-o", str(out)]) == 0
        assert json.loads((out / "generated.json").read_text())["sampler"]["plane_refresh"] == want
    with pytest.raises(SystemExit):
        main(["generate", "--length", "180", "--correction-weights", "1,2", "-o", str(out)])


def test_cli_generate_from_text_uses_the_parser(tmp_path):
    from paramcad.cli import main

    out = tmp_path / "gen"
    rc = main(["generate", "--text", "a streamlined electronics housing, about 180 mm long with 2.5 mm walls",
               "-n", "1", "--steps", "3", "--no-correction", "--no-png", "--format", "npz", "-o", str(out)])
    assert rc == 0
    summary = json.loads((out / "generated.json").read_text())
    assert summary["request"]["category"] == "electronics" and "streamlined" in summary["request"]["labels"]
    assert summary["requested"]["length"] == 180.0 and summary["requested"]["thickness"] == 2.5
    assert (out / "generated_000.npz").is_file() and not (out / "generated_000.ply").exists()


def test_shipped_model_responds_to_its_condition():
    """Category is learned: the median extent of an appliance request (knobs, brackets <= 260 mm) is smaller
    than a vehicle one (hub caps up to 360 mm). Measured with the shipped model (20 steps, 2 samples each):
    robust extents ~150-200 mm (appliance) vs ~180-270 mm (vehicle)."""
    def robust_extent(cat):
        g = paramcad.generate({"category": cat}, n=2, steps=20, seed=0, correction=False)
        p = g.points
        return float(np.mean((np.percentile(p, 95, axis=1) - np.percentile(p, 5, axis=1)).max(1)))

    assert robust_extent("appliance") < robust_extent("vehicle")


def test_the_length_box_holds_the_shipped_model_to_the_requested_length():
    """Default sampler: every point inside the 1.05 L cube about the centre and g(length) near L;
    without the box (the paper's sampler) the same seeds come out far larger (docs/generate.md)."""
    from paramcad.generate.generator import LENGTH_BOX_MARGIN

    spec = {"category": "appliance", "length": 100.0}
    boxed = paramcad.generate(spec, n=2, steps=20, seed=0, correction=False)
    free = paramcad.generate(spec, n=2, steps=20, seed=0, correction=False, length_box=None)
    assert np.abs(boxed.points).max() <= LENGTH_BOX_MARGIN * 50.0 * (1 + 1e-4)
    # the box bounds g(length) by its diagonal, not by L: a cloud may lie along it (v5, seed 0,
    # 20 steps: 105 and 128 mm); it keeps g(length) far nearer L than the paper's sampler does
    assert boxed.measured[:, 0].max() <= np.sqrt(3.0) * LENGTH_BOX_MARGIN * 100.0 * (1 + 1e-4)
    assert np.abs(boxed.measured[:, 0] - 100.0).min() < 10.0
    assert np.abs(boxed.measured[:, 0] - 100.0).mean() < 0.5 * np.abs(free.measured[:, 0] - 100.0).mean()
    assert np.abs(free.points).max() > 60.0 and free.measured[:, 0].min() > boxed.measured[:, 0].max()
