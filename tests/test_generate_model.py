"""The denoiser: config, permutation equivariance, Formula 7 attention, the local k-NN block, condition masking,
training."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from paramcad.errors import PointCloudError, SpecError
from paramcad.generate.conditioning import NO_CATEGORY, Condition, denormalise_params, normalise_params
from paramcad.generate.losses import denoising_loss, loss_weights
from paramcad.generate.model import (ConditionAttention, Denoiser, DenoiserConfig, LocalBlock, count_parameters,
                                     knn_indices)
from paramcad.generate.schedulers import DDPMScheduler
from paramcad.spec import DesignSpec, ParameterVector
from paramcad.spec.labels import LABEL_NAMES
from paramcad.spec.params import NORMALISATION, PARAMETER_NAMES

TINY = DenoiserConfig(width=32, latent_width=32, n_latents=8, latent_layers=2, latent_heads=2, cond_dim=32,
                      cond_hidden=32, cond_heads=4, cond_head_dim=8, time_dim=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _randomise(model, seed=0):
    """Give the zero-initialised (adaLN-Zero) layers random weights so every path is exercised."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return model.eval()


def _cond(B=2):
    raw = np.full((B, 6), np.nan)
    raw[0, [0, 2]] = [180.0, 2.5]
    if B > 1:
        raw[1, [1, 4, 5]] = [0.2, 120.0, 4.0]
    cats = (["electronics", None] + ["vehicle"] * (B - 2))[:B]
    labels = ([["streamlined", "symmetrical structure"], None] + [()] * (B - 2))[:B]
    return Condition.from_raw(raw, cats, labels)


# -- config -----------------------------------------------------------------------------
def test_config_json_round_trip_and_frozen():
    cfg = DenoiserConfig(width=64, n_latents=32, coord_scale_mm=250.0)
    assert DenoiserConfig.from_json(cfg.to_json()) == cfg
    assert DenoiserConfig.from_json(DenoiserConfig().to_json()) == DenoiserConfig()
    with pytest.raises(Exception):
        cfg.width = 3  # type: ignore[misc]
    # the paper's conditioning sizes are the defaults
    d = DenoiserConfig()
    assert (d.cond_dim, d.cond_heads, d.cond_head_dim) == (128, 4, 32)


@pytest.mark.parametrize("kw", [dict(width=0), dict(n_latents=-1), dict(latent_width=30, latent_heads=4),
                                dict(coord_scale_mm=0.0), dict(coord_scale_mm=float("inf")), dict(time_dim=33),
                                dict(width=True), dict(point_mlp_ratio="2")])
def test_bad_config_raises(kw):
    with pytest.raises(SpecError, match=next(iter(kw))):
        DenoiserConfig(**kw)
    with pytest.raises(SpecError, match="unknown"):
        DenoiserConfig.from_dict({"width": 64, "depth": 3})
    with pytest.raises(SpecError, match="malformed"):
        DenoiserConfig.from_json('{"width": 6')


def test_default_size():
    m = Denoiser()
    # pinned: a change of architecture shows here; the default is v1 (no local blocks), v2 has two
    assert count_parameters(m) == 1_750_979
    assert count_parameters(Denoiser(DenoiserConfig(local_blocks=2))) == 1_803_491
    assert 1_000_000 <= count_parameters(m) <= 2_000_000


def test_config_without_local_fields_is_the_v1_architecture():
    v1 = {k: v for k, v in DenoiserConfig().to_dict().items() if not k.startswith("local_")}
    cfg = DenoiserConfig.from_dict(v1)
    assert cfg.local_blocks == 0 and len(Denoiser(cfg).local) == 0
    assert DenoiserConfig().local_blocks == 0  # the shipped architecture; v2 asks for local_blocks=2
    assert DenoiserConfig.from_dict({**v1, "local_blocks": 1}).local_blocks == 1
    for kw in (dict(local_blocks=-1), dict(local_k=0), dict(local_width=0), dict(local_rel_scale=0.0)):
        with pytest.raises(SpecError, match=next(iter(kw))):
            DenoiserConfig(**kw)


# -- Formula 7 attention ---------------------------------------------------------------------------
def slow_condition_attention(m: ConditionAttention, z, tokens):
    """Textbook multi-head scaled dot-product attention, one head at a time (queries: points)."""
    H, D = m.heads, m.head_dim
    h = m.norm(z)
    q = m.q(h)
    kv = m.kv(tokens)
    k, v = kv[..., : H * D], kv[..., H * D:]
    outs = []
    for i in range(H):
        sl = slice(i * D, (i + 1) * D)
        w = torch.softmax(q[..., sl] @ k[..., sl].transpose(1, 2) / math.sqrt(D), dim=-1)
        outs.append(w @ v[..., sl])
    return m.out(torch.cat(outs, dim=-1))


def test_condition_attention_equals_textbook_multihead_attention():
    torch.manual_seed(0)
    m = ConditionAttention(width=48, cond_dim=128, heads=4, head_dim=32)
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(0, 0.2)
    z, tokens = torch.randn(3, 257, 48), torch.randn(3, 3, 128)
    got = m.attention(z, tokens)
    assert torch.allclose(got, slow_condition_attention(m, z, tokens), atol=1e-5, rtol=1e-5)
    assert torch.allclose(m(z, tokens), z + got)  # z' = z + Attention(z, h_c)  (Formula 7)


# -- equivariance ------------------------------------------------------------------------------
@pytest.mark.parametrize("cfg, n", [(TINY, 300), (replace(TINY, local_blocks=2, local_k=8), 300),
                                    (DenoiserConfig(), 512), (DenoiserConfig(local_blocks=2), 512)])
def test_permutation_equivariance(cfg, n):
    m = _randomise(Denoiser(cfg))
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, n, 3, generator=g)
    perm = torch.randperm(n, generator=g)
    c = _cond(2)
    t = torch.tensor([10, 700])
    with torch.no_grad():
        out = m(x, t, c)
        out_p = m(x[:, perm], t, c)
    assert out.shape == (2, n, 3)
    assert torch.allclose(out_p, out[:, perm], atol=1e-5, rtol=0)
    assert float(out.std()) > 1e-3  # not trivially zero


# -- local k-NN block ---------------------------------------------------------------------------
@pytest.mark.parametrize("B, N, k", [(2, 2048, 16), (3, 1000, 16), (2, 50, 8), (1, 5, 16), (1, 3000, 16)])
def test_knn_indices_are_the_brute_force_neighbours(B, N, k):
    x = torch.randn(B, N, 3, generator=torch.Generator().manual_seed(N))
    got = knn_indices(x, k, chunk=700)  # several query chunks, padded column groups for N % 16 != 0
    want = torch.cdist(x, x).topk(min(k, N), dim=-1, largest=False).indices
    assert got.shape == (B, N, min(k, N))
    assert torch.equal(got.sort(-1).values, want.sort(-1).values)
    assert torch.equal(got[..., 0], torch.arange(N).expand(B, -1))  # each point is its own nearest


def _edge_reference(blk: LocalBlock, z, x, idx):
    """The EdgeConv layer edge by edge: max_j LeakyReLU(W1 h_j + W2' h_i + P s (x_j - x_i)), then the MLP."""
    h = blk.norm(z)
    hj = torch.stack([h[b][idx[b]] for b in range(len(z))])  # (B, N, k, W)
    xj = torch.stack([x[b][idx[b]] for b in range(len(z))])
    e = torch.nn.functional.leaky_relu(blk.nbr(hj) + blk.ctr(h)[:, :, None]
                                       + blk.pos((xj - x[:, :, None]) * blk.rel_scale), 0.2).amax(dim=2)
    return z + blk.out(torch.nn.functional.silu(blk.mid(e)))


def test_local_block_equals_edge_by_edge_edgeconv_in_value_and_gradient():
    torch.manual_seed(0)
    blk = LocalBlock(width=24, hidden=16, rel_scale=20.0)
    assert float(blk.out.weight.detach().abs().sum() + blk.out.bias.detach().abs().sum()) == 0.0  # zero-init
    z = torch.randn(2, 90, 24)
    assert torch.equal(blk(z, torch.randn(2, 90, 3), knn_indices(torch.randn(2, 90, 3), 8)), z)
    with torch.no_grad():
        blk.out.weight.normal_(0, 0.3)
    x = torch.randn(2, 90, 3) * 0.1
    idx = knn_indices(x, 8)
    z1, z2 = z.clone().requires_grad_(True), z.clone().requires_grad_(True)
    fast, ref = blk(z1, x, idx), _edge_reference(blk, z2, x, idx)
    assert fast.shape == (2, 90, 24)
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
    with torch.no_grad():
        torch.testing.assert_close(blk(z, x, idx), ref, rtol=1e-5, atol=1e-5)  # the inference path
    (fast.square().sum()).backward()
    (ref.square().sum()).backward()
    torch.testing.assert_close(z1.grad, z2.grad, rtol=1e-4, atol=1e-5)
    assert float(z1.grad.abs().max()) > 0


def test_local_blocks_with_v1_weights_compute_the_v1_function():
    v1 = _randomise(Denoiser(replace(TINY, local_blocks=0)))
    v2 = Denoiser(replace(TINY, local_blocks=2, local_k=8)).eval()
    missing, unexpected = v2.load_state_dict(v1.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("local.") for k in missing)
    x, c = torch.randn(2, 200, 3), _cond(2)
    with torch.no_grad():
        assert torch.equal(v2(x, torch.tensor([5, 600]), c), v1(x, torch.tensor([5, 600]), c))
        for p in v2.local.parameters():  # and the blocks do change it once trained
            p.add_(0.1)
        assert not torch.allclose(v2(x, 5, c), v1(x, 5, c))


def test_local_block_sees_neighbours_only():
    """Moving far-away points leaves a point's local-block contribution alone; moving its neighbours does not."""
    torch.manual_seed(0)
    blk = LocalBlock(width=16, hidden=8, rel_scale=20.0)
    with torch.no_grad():
        blk.out.weight.normal_(0, 0.3)
    x = torch.cat([torch.randn(1, 20, 3) * 0.01, torch.randn(1, 80, 3) * 0.01 + 5.0], dim=1)
    z = torch.randn(1, 100, 16)
    base = blk(z, x, knn_indices(x, 8))
    x2 = x.clone()
    x2[:, 20:] += 0.3
    with torch.no_grad():
        moved_far = blk(z, x2, knn_indices(x2, 8))
        x3 = x.clone()
        x3[:, 1:20] *= 3
        moved_near = blk(z, x3, knn_indices(x3, 8))
    torch.testing.assert_close(moved_far[:, :20], base[:, :20])
    assert not torch.allclose(moved_near[:, 0], base[:, 0])


def test_any_number_of_points_and_batch_independence():
    m = _randomise(Denoiser(TINY))
    x = torch.randn(3, 40, 3)
    c = _cond(3)
    with torch.no_grad():
        full = m(x, 500, c)
        one = m(x[1:2], 500, c[1:2])
        assert m(torch.randn(1, 1, 3), 3, None).shape == (1, 1, 3)
    assert torch.allclose(full[1:2], one, atol=1e-6)


# -- conditioning -------------------------------------------------------------------------------
def test_condition_from_specs_normalises_in_parameter_order():
    spec = DesignSpec("vehicle", length=250, curvature=0.05, labels=["streamlined"])
    c = Condition.from_specs([spec, ParameterVector(thickness=4.0), {"volume": 150.0}])
    assert c.batch_size == 3
    assert c.param_mask.tolist() == [[True, True, False, False, False, False],
                                     [False, False, True, False, False, False],
                                     [False, False, False, False, True, False]]
    assert float(c.params[0, 0]) == pytest.approx(250 * NORMALISATION["length"])
    assert float(c.params[0, 1]) == pytest.approx(0.05 * NORMALISATION["curvature"])
    assert float(c.params[1, 2]) == pytest.approx(4.0 * NORMALISATION["thickness"])
    assert c.category.tolist() == [2, NO_CATEGORY, NO_CATEGORY]
    assert c.label_mask.tolist() == [True, False, False]
    assert float(c.labels[0, LABEL_NAMES.index("streamlined")]) == 1.0
    raw = c.target_raw()
    assert float(raw[0, 0]) == pytest.approx(250.0) and math.isnan(float(raw[0, 2]))
    v = torch.rand(4, 6, dtype=torch.float64)
    assert torch.allclose(denormalise_params(normalise_params(v)), v)
    assert PARAMETER_NAMES[0] == "length"


def test_condition_validation():
    with pytest.raises(SpecError, match="category"):
        Condition.from_raw(np.full((1, 6), np.nan), ["boat"])
    with pytest.raises(SpecError, match="params"):
        Condition.from_raw(np.zeros((2, 5)))
    with pytest.raises(SpecError, match="finite"):
        Condition.from_raw(np.array([[np.inf] + [np.nan] * 5]))
    with pytest.raises(Exception):
        Condition.from_raw(np.full((1, 6), np.nan), None, [["no such label"]])
    c = _cond(2)
    with pytest.raises(SpecError, match="finite where param_mask"):
        Condition(c.params.masked_fill(c.param_mask, float("nan")), c.param_mask, c.category, c.labels, c.label_mask)
    with pytest.raises(SpecError, match="probability"):
        c.drop(p_all=1.5)


def test_masked_parameters_do_not_matter():
    """Missing parameters give the same output whatever value (even NaN) sits under the mask."""
    m = _randomise(Denoiser(TINY))
    x = torch.randn(2, 50, 3)
    c = _cond(2)
    junk = torch.where(c.param_mask, c.params, torch.full_like(c.params, 1e6))
    junk2 = torch.where(c.param_mask, c.params, torch.full_like(c.params, float("nan")))
    labels_junk = torch.where(c.label_mask[:, None], c.labels, torch.ones_like(c.labels))
    with torch.no_grad():
        ref = m(x, 123, c)
        # Condition rejects NaN only where a parameter is given; bypass its checks for junk under the mask
        for params, labels in ((junk, c.labels), (junk2, c.labels), (c.params, labels_junk)):
            other = Condition.__new__(Condition)
            for name, val in zip(("params", "param_mask", "category", "labels", "label_mask"),
                                 (params, c.param_mask, c.category, labels, c.label_mask)):
                object.__setattr__(other, name, val)
            assert torch.equal(m(x, 123, other), ref)


def test_condition_changes_output_and_drop_mask_gives_null():
    m = _randomise(Denoiser(TINY))
    x = torch.randn(2, 50, 3)
    c = _cond(2)
    with torch.no_grad():
        out = m(x, 300, c)
        null = m(x, 300, None)
        assert not torch.allclose(out, null, atol=1e-4)
        # changing a given parameter changes the output
        c2 = Condition(c.params + 0.5 * c.param_mask, c.param_mask, c.category, c.labels, c.label_mask)
        assert not torch.allclose(m(x, 300, c2), out, atol=1e-5)
        # category and labels each matter
        c3 = Condition(c.params, c.param_mask, torch.tensor([0, 1]), c.labels, c.label_mask)
        assert not torch.allclose(m(x, 300, c3), out, atol=1e-5)
        # drop_mask: the dropped row equals the unconditional output, the kept row is unchanged
        dropped = m(x, 300, c, drop_mask=torch.tensor([True, False]))
        assert torch.equal(dropped[0], null[0]) and torch.equal(dropped[1], out[1])
        assert torch.equal(m(x, 300, c.null_like()), null)


def test_condition_dropout_for_training():
    c = Condition.from_raw(np.tile([[200.0, 0.1, 3.0, 0.5, 100.0, 4.0]], (4000, 1)), ["appliance"] * 4000,
                           [["streamlined"]] * 4000)
    d = c.drop(p_all=0.1, p_param=0.3, p_category=0.3, p_labels=0.3, generator=torch.Generator().manual_seed(0))
    null_rows = (~d.param_mask.any(1)) & (d.category == NO_CATEGORY) & ~d.label_mask
    assert 0.08 < float(null_rows.float().mean()) < 0.13
    assert 0.6 < float(d.param_mask.float().mean()) < 0.66  # 0.9 * 0.7
    assert bool((d.params[~d.param_mask] == 0).all()) and bool((d.labels[~d.label_mask] == 0).all())
    assert torch.equal(c.drop(0, 0, 0, 0).params, c.params)


def test_bad_inputs_raise():
    m = Denoiser(TINY)
    with pytest.raises(PointCloudError):
        m(torch.zeros(2, 10), 3)
    with pytest.raises(PointCloudError):
        m(torch.zeros(1, 0, 3), 3)
    with pytest.raises(SpecError, match="t must be"):
        m(torch.zeros(1, 5, 3), 1000)
    with pytest.raises(SpecError):
        m(torch.zeros(2, 5, 3), torch.tensor([1.0, 2.0]))
    with pytest.raises(SpecError, match="batch"):
        m(torch.zeros(2, 5, 3), 4, _cond(3))


# -- speed --------------------------------------------------------------------------------
# -- training ------------------------------------------------------------------------------
def _toy_batch(g, B, N=64):
    """Circles in z = 0 of radius r (model units), conditioned on length = 2 r * 100 mm."""
    r = 0.3 + 0.7 * torch.rand(B, generator=g)
    ang = 2 * math.pi * torch.rand(B, N, generator=g)
    x = torch.stack([r[:, None] * ang.cos(), r[:, None] * ang.sin(), torch.zeros(B, N)], dim=-1)
    raw = np.full((B, 6), np.nan)
    raw[:, 0] = (2 * r * 100).numpy()
    return x, Condition.from_raw(raw)


def test_tiny_model_training_reduces_loss():
    torch.manual_seed(0)
    m = Denoiser(TINY)
    sched = DDPMScheduler()
    g_eval = torch.Generator().manual_seed(123)
    x_eval, c_eval = _toy_batch(g_eval, 32)
    t_eval = torch.randint(0, 1000, (32,), generator=g_eval)

    def eval_loss():
        with torch.no_grad():
            return float(denoising_loss(m, sched, x_eval, c_eval, torch.Generator().manual_seed(7), t=t_eval).loss)

    before = eval_loss()
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(1)
    for _ in range(50):
        x, c = _toy_batch(g, 16)
        out = denoising_loss(m, sched, x, c.drop(generator=g), generator=g)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
    after = eval_loss()
    print(f"eps-MSE before {before:.3f}, after 50 steps {after:.3f}")
    assert after < 0.7 * before, (before, after)


@pytest.mark.parametrize("gamma", [0.0, 0.1, 0.5])
def test_input_perturbation_matches_its_bayes_loss(gamma):
    """DDPM-IP with x0 = 0: x_t = sigma_t (eps + gamma xi). The Bayes predictor E[eps | x_t] =
    x_t / (sigma_t (1 + gamma^2)) has eps-MSE gamma^2 / (1 + gamma^2); the plain one, x_t / sigma_t,
    has gamma^2 (analytic oracles)."""
    sched = DDPMScheduler()
    sig = sched._sqrt_1m_ab  # (T,) sigma_t

    def bayes(x, t, c):
        return x / (sig[t][:, None, None] * (1 + gamma**2))

    def plain(x, t, c):
        return x / sig[t][:, None, None]

    x0 = torch.zeros(64, 512, 3)
    for model, want in ((bayes, gamma**2 / (1 + gamma**2)), (plain, gamma**2)):
        out = denoising_loss(model, sched, x0, generator=torch.Generator().manual_seed(0), input_perturbation=gamma)
        assert float(out.loss) == pytest.approx(want, abs=0.01 * max(want, 0.01)), (gamma, want)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), True, "0.1"])
def test_input_perturbation_rejects_bad_values(bad):
    with pytest.raises(PointCloudError, match="input_perturbation"):
        denoising_loss(lambda x, t, c: x, DDPMScheduler(), torch.zeros(1, 4, 3), input_perturbation=bad)


def test_v_weighting_is_the_velocity_mse():
    """weighting="v": the loss is the MSE of v = sqrt(ab) eps - sqrt(1 - ab) x0, with v_hat from
    the network's eps and x0_hat (analytic oracle: v_hat - v = (eps_hat - eps) / sqrt(ab)), up to
    the weights' mean over t (loss_weights), and it equals the plain loss where 1/ab = 1 on average."""
    sched = DDPMScheduler()
    torch.manual_seed(0)
    m = Denoiser(TINY).eval()
    x0 = 0.5 * torch.randn(6, 40, 3)
    t = torch.tensor([0, 10, 300, 600, 850, 999])
    w = loss_weights(sched, "v", max_weight=1e9)
    with torch.no_grad():
        out = denoising_loss(m, sched, x0, generator=torch.Generator().manual_seed(3), t=t, weighting="v",
                             max_weight=1e9)
        g = torch.Generator().manual_seed(3)
        noise = torch.randn(x0.shape, generator=g)
        x_t = sched.add_noise(x0, noise, t)
        eps_hat = m(x_t, t, None)
    ab = sched.alphas_cumprod.to(torch.float64)[t][:, None, None]
    x0_hat = sched.predict_x0(eps_hat, t, x_t).to(torch.float64)
    v = ab.sqrt() * noise - (1 - ab).sqrt() * x0
    v_hat = ab.sqrt() * eps_hat - (1 - ab).sqrt() * x0_hat
    v_mse = ((v_hat - v) ** 2).mean(dim=(1, 2))
    mean_w = (1.0 / sched.alphas_cumprod.to(torch.float64)).mean()
    assert float(out.loss) == pytest.approx(float(v_mse.mean() / mean_w), rel=1e-4)
    assert float(w.mean()) == pytest.approx(1.0) and torch.all(w[1:] >= w[:-1])


def test_loss_weights_cap_and_reject_bad_values():
    sched = DDPMScheduler()
    assert torch.equal(loss_weights(sched, "eps"), torch.ones(1000, dtype=torch.float64))
    w = loss_weights(sched, "v", max_weight=100.0)
    inv = 1.0 / sched.alphas_cumprod.to(torch.float64)
    capped = torch.clamp(inv, max=100.0)
    assert torch.allclose(w * capped.mean(), capped)
    assert float(w.max() / w.min()) == pytest.approx(100.0 / float(inv[0]))
    for bad in (0.5, float("inf"), float("nan"), True):
        with pytest.raises(PointCloudError, match="max_weight"):
            loss_weights(sched, "v", max_weight=bad)
    with pytest.raises(PointCloudError, match="weighting"):
        denoising_loss(lambda x, t, c: x, sched, torch.zeros(1, 4, 3), weighting="x0")
