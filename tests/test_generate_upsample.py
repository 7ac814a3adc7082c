"""Upsampling the 2,048-point base: dense points stay on the surface (analytic sphere and box)."""

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError
from paramcad.generate.conditioning import Condition
from paramcad.generate.model import Denoiser, DenoiserConfig
from paramcad.generate.sampling import SamplingError
from paramcad.generate.schedulers import DDIMScheduler
from paramcad.generate.upsample import densify, farthest_point_sample, resample, sample_dense

R = 50.0
BOX = np.array([120.0, 60.0, 8.0])  # the housing of dependencies.md's Chamfer floor


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def sphere(n, seed):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return R * v / np.linalg.norm(v, axis=1, keepdims=True)


def box(n, seed):
    """Area-uniform samples of the surface of a BOX-sized cuboid centred at 0."""
    rng = np.random.default_rng(seed)
    ex = BOX
    areas = np.array([ex[1] * ex[2], ex[0] * ex[2], ex[0] * ex[1]])
    ax = rng.choice(3, size=n, p=areas / areas.sum())
    pts = (rng.random((n, 3)) - 0.5) * ex
    pts[np.arange(n), ax] = rng.choice([-1.0, 1.0], size=n) * ex[ax] / 2
    return pts


def box_distance(q):
    """Unsigned distance to the cuboid surface (slow, obvious)."""
    h = BOX / 2
    d = np.abs(q) - h
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    inside = np.minimum(d.max(axis=1), 0.0)
    return np.abs(outside + inside)


@pytest.mark.parametrize("seed", [0, 1])
def test_densified_sphere_stays_on_sphere(seed):
    base = sphere(2048, seed)
    dense = densify(base, 25_000, seed=seed)
    assert dense.shape == (25_000, 3) and np.array_equal(dense[:2048], base)  # base kept, first
    err = np.abs(np.linalg.norm(dense[2048:], axis=1) - R)
    # measured max 0.0042 mm, mean 0.00036 mm (base spacing ~1.9 mm)
    assert err.max() < 0.02 and err.mean() < 0.002


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_densified_box_stays_on_box_with_sharp_edges(seed):
    base = box(2048, seed)
    dense = densify(base, 25_000, seed=seed)
    err = box_distance(dense[2048:])
    nn = cKDTree(base).query(base, k=2)[0][:, 1]
    # measured: mean 0.026-0.032 mm, 99th percentile 0.56-0.65 mm, max 1.2-1.35 mm, against a median
    # neighbour spacing of 1.35 mm; the new points never lie farther off than the base's own spacing
    assert err.mean() < 0.06
    assert np.percentile(err, 99) < 0.6 * np.median(nn)
    assert err.max() < nn.max()
    # and they fill the surface: a fresh dense sample of the true surface is closer to them than to the base
    truth = box(25_000, seed + 100)
    assert cKDTree(dense).query(truth)[0].mean() < 0.7 * cKDTree(base).query(truth)[0].mean()


def test_densify_smooths_noisy_base():
    base = sphere(2048, 3) + np.random.default_rng(4).normal(scale=0.2, size=(2048, 3))
    dense = densify(base, 20_000)
    new_err = np.abs(np.linalg.norm(dense[2048:], axis=1) - R).mean()
    base_err = np.abs(np.linalg.norm(base, axis=1) - R).mean()
    assert new_err < base_err  # measured 0.08 mm against 0.16 mm


def test_resample_down_is_a_farthest_point_subset():
    base = box(2048, 5)
    out = resample(base, 1000)
    assert out.shape == (1000, 3)
    assert cKDTree(base).query(out)[0].max() == 0.0  # every point is a base point
    assert len(np.unique(out, axis=0)) == 1000
    rnd = base[np.random.default_rng(0).choice(2048, 1000, replace=False)]
    assert cKDTree(out).query(out, k=2)[0][:, 1].min() > cKDTree(rnd).query(rnd, k=2)[0][:, 1].min()
    idx = farthest_point_sample(base, 10, seed=1)
    assert np.array_equal(idx, farthest_point_sample(base, 10, seed=1)) and len(set(idx.tolist())) == 10


def test_resample_is_deterministic_and_exact_size():
    base = sphere(2048, 6)
    for n in (1000, 2048, 5000, 25_000):
        a, b = resample(base, n, seed=3), resample(base, n, seed=3)
        assert a.shape == (n, 3) and np.array_equal(a, b)
    assert not np.array_equal(resample(base, 5000, seed=3), resample(base, 5000, seed=4))
    assert np.array_equal(densify(base, 2048), base)


def test_bad_inputs_raise():
    base = sphere(100, 0)
    with pytest.raises(PointCloudError):
        densify(base, 50)
    with pytest.raises(PointCloudError):
        densify(base[:, :2], 200)
    with pytest.raises(PointCloudError, match="non-finite"):
        densify(np.vstack([base, [[np.nan, 0, 0]]]), 300)
    with pytest.raises(PointCloudError):
        densify(base[:5], 300)
    with pytest.raises(PointCloudError):
        resample(base, 0)
    with pytest.raises(PointCloudError):
        farthest_point_sample(base, 101)


def test_sample_dense_with_a_model():
    cfg = DenoiserConfig(width=32, latent_width=32, n_latents=8, latent_layers=1, latent_heads=2, cond_dim=32,
                         cond_hidden=32, cond_heads=4, cond_head_dim=8, time_dim=32)
    m = Denoiser(cfg).eval()
    s = DDIMScheduler()
    c = Condition.from_raw(np.full((2, 6), np.nan), ["vehicle", None])
    g = torch.Generator().manual_seed(0)
    dense, base = sample_dense(m, s, c, n_points=3000, base_points=256, steps=5, generator=g, correction=False)
    assert dense.shape == (2, 3000, 3) and base.points_mm.shape == (2, 256, 3)
    assert np.allclose(dense[:, :256], base.points_mm.numpy(), atol=1e-4)
    refined, _ = sample_dense(m, s, c, n_points=1000, base_points=256, steps=50, refine_t=30, generator=g,
                              correction=False)
    assert refined.shape == (2, 1000, 3) and np.isfinite(refined).all()
    with pytest.raises(SamplingError, match="n_points"):
        sample_dense(m, s, c, n_points=500, base_points=256, steps=2)
    with pytest.raises(SamplingError, match="refine_t"):
        sample_dense(m, s, c, n_points=1000, base_points=256, steps=2, refine_t=5000)
