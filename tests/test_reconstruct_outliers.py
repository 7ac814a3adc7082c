"""Outlier removal: planted outliers go, real points stay, nothing is ever added."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paramcad.errors import PointCloudError
from paramcad.reconstruct import _analytic as A
from paramcad.reconstruct.outliers import density_outlier_mask, log_density, validate_points


def _planted(gen, n, share, seed=1):
    p, _, dist = gen(n)
    rng = np.random.default_rng(seed)
    m = max(int(share * n), 40)
    out = rng.uniform(p.min(0) - 10, p.max(0) + 10, (m, 3))
    return p, out, dist(out) > 2.0


@pytest.mark.parametrize("gen", [A.sphere, A.torus], ids=["sphere", "torus"])
def test_dense_cloud_planted_outliers_removed_no_real_point_lost(gen):
    p, out, far = _planted(gen, 25_000, 0.02)
    keep = density_outlier_mask(np.vstack([p, out]))
    assert keep[: len(p)].all(), "a real point was removed"
    removed_far = (~keep[len(p):])[far].mean()
    assert removed_far >= 0.97, f"only {removed_far:.1%} of far outliers removed"


@pytest.mark.parametrize("gen", [A.sphere, A.torus], ids=["sphere", "torus"])
def test_sparse_cloud_planted_outliers(gen):
    p, out, far = _planted(gen, 2048, 0.02)
    keep = density_outlier_mask(np.vstack([p, out]))
    assert (~keep[: len(p)]).sum() == 0
    assert (~keep[len(p):])[far].mean() >= 0.6


@pytest.mark.parametrize("gen", [A.sphere, A.torus], ids=["sphere", "torus"])
def test_clean_cloud_keeps_everything_with_guard_but_not_bare_rule(gen):
    p, _, _ = gen(25_000)
    assert density_outlier_mask(p).all()
    # the bare mu - 2 sigma rule trims the natural tail (~1.5-2 %): why the guard exists
    bare = (~density_outlier_mask(p, min_ratio=1.0)).mean()
    assert 0.005 < bare < 0.04


def test_log_density_is_needed_raw_density_rule_removes_nothing():
    p, out, _ = _planted(A.torus, 25_000, 0.02)
    x = np.vstack([p, out])
    rho = np.exp(log_density(x))
    raw_removed = (rho < rho.mean() - 2 * rho.std())[len(p):].sum()
    log_removed = (~density_outlier_mask(x, min_ratio=1.0))[len(p):].sum()
    assert raw_removed < 0.1 * len(out) < log_removed


def test_log_density_matches_slow_reference():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(60, 3))
    k = 5
    ref = []
    for i in range(len(x)):
        d = np.sort(np.linalg.norm(x - x[i], axis=1))[1 : k + 1]
        ref.append(-3 * np.log(d.mean()))
    np.testing.assert_allclose(log_density(x, k), ref, rtol=1e-12)


clouds = arrays(
    np.float64,
    st.tuples(st.integers(20, 150), st.just(3)),
    elements=st.floats(-100, 100, allow_nan=False, width=64),
)


@settings(max_examples=60)
@given(clouds, st.integers(1, 12), st.floats(0.5, 4.0), st.floats(1.0, 3.0))
def test_property_mask_never_adds_points(x, k, n_sigma, ratio):
    keep = density_outlier_mask(x, k=k, n_sigma=n_sigma, min_ratio=ratio)
    assert keep.shape == (len(x),) and keep.dtype == bool
    assert x[keep].shape[0] <= x.shape[0]


@settings(max_examples=40)
@given(clouds, st.floats(0.01, 100.0), arrays(np.float64, 3, elements=st.floats(-1e3, 1e3)))
def test_property_mask_invariant_to_scale_translation_permutation(x, scale, shift):
    # distinct points only: ties in kNN make neighbour sets ambiguous
    x = x + 1e-3 * np.random.default_rng(0).normal(size=x.shape)
    keep = density_outlier_mask(x)
    assert np.array_equal(density_outlier_mask(x * scale + shift), keep)
    perm = np.random.default_rng(1).permutation(len(x))
    assert np.array_equal(density_outlier_mask(x[perm]), keep[perm])


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((0, 3)), "empty"),
        (np.zeros((10, 2)), r"shape \(n, 3\)"),
        (np.full((30, 3), np.nan), "non-finite"),
        (np.zeros((5, 3)), "at least"),
        ("not numbers", "points"),
    ],
)
def test_invalid_clouds_raise_point_cloud_error_naming_argument(bad, match):
    with pytest.raises(PointCloudError, match=match) as err:
        density_outlier_mask(bad)
    assert "points" in str(err.value)


def test_bad_settings_raise():
    x = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(PointCloudError, match="n_sigma"):
        density_outlier_mask(x, n_sigma=-1)
    with pytest.raises(PointCloudError, match="min_ratio"):
        density_outlier_mask(x, min_ratio=0.5)
    assert validate_points(x.tolist()).dtype == np.float64
