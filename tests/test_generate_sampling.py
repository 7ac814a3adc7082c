"""Sampling: DDIM through ``sample``, guidance, inversion round trips, and the Formula 10 correction.

The toy measurement g(.) stands in for ``paramcad.measure.cloud.measure_cloud``: length and
thickness from the spread of x and z (2 sqrt(3) std, the extent of a uniform spread), other
parameters constant. The analytic eps model is exact for data ~ N(mu, sd^2 I) (see
test_generate_schedulers.py).
"""

import importlib.util
import math

from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from paramcad.generate.conditioning import Condition
from paramcad.generate.model import Denoiser, DenoiserConfig
from paramcad.generate.sampling import (SamplingError, consistency_loss, ddim_invert, default_measure_fn,
                                        guided_eps, sample, x0_bound)
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler

TINY = DenoiserConfig(width=32, latent_width=32, n_latents=8, latent_layers=2, latent_heads=2, cond_dim=32,
                      cond_hidden=32, cond_heads=4, cond_head_dim=8, time_dim=32)
SCALE = 100.0


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def toy_measure(p):
    """(B, N, 3) mm -> (B, 6): length = 2 sqrt(3) std(x), thickness = 2 sqrt(3) std(z), rest constant."""
    B = p.shape[0]
    k = 2 * math.sqrt(3)
    const = lambda v: torch.full((B,), v, dtype=p.dtype)  # noqa: E731
    return torch.stack([k * p[..., 0].std(dim=1), const(0.1), k * p[..., 2].std(dim=1), const(0.5), const(100.0),
                        const(4.0)], dim=-1)


class GaussianEps:
    """Exact eps for x0 ~ N(mu, sd^2 I) in model space; differentiable in x."""

    def __init__(self, sched, mu=0.0, sd=0.5):
        self.ab, self.mu, self.sd = sched.alphas_cumprod, mu, sd
        self.calls = 0

    def __call__(self, x, t, cond=None):
        self.calls += 1
        ab = float(self.ab[t])
        return math.sqrt(1 - ab) * (x - math.sqrt(ab) * self.mu) / (ab * self.sd**2 + 1 - ab)


def _tiny(seed=0, **kw):
    m = Denoiser(replace(TINY, **kw))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return m.eval()


def _cond():
    raw = np.full((2, 6), np.nan)
    raw[0, 0] = 250.0  # length only
    raw[1, [0, 2]] = [120.0, 30.0]  # length and thickness
    return Condition.from_raw(raw)


def test_sample_shapes_scale_and_determinism():
    m = _tiny()
    s = DDIMScheduler()
    c = _cond()
    a = sample(m, s, c, n_points=100, steps=5, correction=False, generator=torch.Generator().manual_seed(0))
    b = sample(m, s, c, n_points=100, steps=5, correction=False, generator=torch.Generator().manual_seed(0))
    assert a.points_mm.shape == (2, 100, 3) and torch.equal(a.points_mm, b.points_mm)
    assert a.l_cons_trace is None
    # mm = model units * coord_scale_mm: a 2x scale doubles the output for the same start noise
    big = sample(m, s, c, n_points=100, steps=5, correction=False, generator=torch.Generator().manual_seed(0),
                 coord_scale_mm=2 * TINY.coord_scale_mm)
    assert torch.allclose(big.points_mm, 2 * a.points_mm)
    # unconditional batch
    assert sample(m, s, None, n_points=10, steps=3, batch_size=3).points_mm.shape == (3, 10, 3)
    assert m.training is False


def test_sample_with_analytic_eps_recovers_target_mean_in_mm():
    s = DDIMScheduler()
    eps = GaussianEps(s, mu=0.3, sd=0.4)
    out = sample(eps, s, None, n_points=4000, steps=200, batch_size=2, coord_scale_mm=SCALE,
                 generator=torch.Generator().manual_seed(1))
    assert eps.calls == 200  # one call a step without guidance
    pts = out.points_mm / SCALE
    assert float(pts.mean()) == pytest.approx(0.3, abs=0.01)
    assert float(pts.std()) == pytest.approx(0.4, rel=0.03)


def test_guided_eps_formula_and_cost():
    m = _tiny()
    x = torch.randn(2, 30, 3)
    c = _cond()
    with torch.no_grad():
        ec, eu = m(x, 400, c), m(x, 400, None)
        assert torch.allclose(guided_eps(m, x, 400, c, 3.0), eu + 3.0 * (ec - eu), atol=1e-5)
        assert torch.equal(guided_eps(m, x, 400, c, 1.0), ec)
        assert torch.allclose(guided_eps(m, x, 400, c, 0.0), eu, atol=1e-6)
    s = DDIMScheduler()
    eps = GaussianEps(s)
    sample(eps, s, c, n_points=8, steps=4, guidance_scale=2.0, correction=False, coord_scale_mm=SCALE)
    assert eps.calls == 4  # conditional and unconditional branches batched in one call


@pytest.mark.parametrize("iters, max_err", [(3, 1e-3)])
def test_inversion_round_trip_with_small_network(iters, max_err):
    """x0 -> ddim_invert -> sample returns x0: with 3 fixed-point iterations a step, max error
    < 1e-3 (measured ~1e-4 for data of std 0.5, 100 steps). Plain inversion (eps taken at the
    lower level) is only as good as the network is smooth: on this random-weight network it
    measured RMS 0.16-0.39, and is only checked to be much worse. The network has no local
    blocks: their k-NN graph makes eps_theta jump where a neighbour set changes, and on random
    weights the fixed point does not converge (max error ~50 units measured; docs/generate.md)."""
    m = _tiny(local_blocks=0)
    s = DDIMScheduler()
    c = _cond()
    x0 = 0.5 * torch.randn(2, 128, 3, generator=torch.Generator().manual_seed(2))
    xT = ddim_invert(m, s, x0, c, steps=100, fixed_point_iters=iters)
    back = sample(m, s, c, n_points=128, steps=100, x_T=xT, correction=False).points_mm / TINY.coord_scale_mm
    err = float((back - x0).abs().max())
    assert err < max_err
    xT0 = ddim_invert(m, s, x0, c, steps=100)
    back0 = sample(m, s, c, n_points=128, steps=100, x_T=xT0, correction=False).points_mm / TINY.coord_scale_mm
    assert float((back0 - x0).abs().max()) > 10 * err


def test_consistency_loss_counts_given_parameters_only():
    c = _cond()
    p = torch.randn(2, 500, 3) * 50
    g = toy_measure(p)
    loss = consistency_loss(p, c, toy_measure)
    expect0 = ((g[0, 0] - 250.0) / 500.0) ** 2
    expect1 = ((g[1, 0] - 120.0) / 500.0) ** 2 + ((g[1, 2] - 30.0) / 10.0) ** 2
    assert torch.allclose(loss, torch.stack([expect0, expect1]), rtol=1e-5)
    with pytest.raises(SamplingError, match=r"\(B, 6\)"):
        consistency_loss(p, c, lambda q: q[..., :5].mean(1))


def test_consistency_loss_weights_scale_each_normalised_residual():
    c = _cond()
    p = torch.randn(2, 500, 3) * 50
    g = toy_measure(p)
    w = torch.tensor([0.5, 1.0, 3.0, 1.0, 1.0, 1.0], dtype=torch.float64)
    loss = consistency_loss(p, c, toy_measure, w)
    expect0 = (0.5 * (g[0, 0] - 250.0) / 500.0) ** 2
    expect1 = (0.5 * (g[1, 0] - 120.0) / 500.0) ** 2 + (3.0 * (g[1, 2] - 30.0) / 10.0) ** 2
    assert torch.allclose(loss, torch.stack([expect0, expect1]), rtol=1e-5)
    # a zero weight drops its term: row 1 keeps only the thickness
    only = consistency_loss(p, c, toy_measure, torch.tensor([0.0, 0, 1, 0, 0, 0]))
    assert float(only[0]) == 0.0
    assert torch.allclose(only[1], ((g[1, 2] - 30.0) / 10.0) ** 2, rtol=1e-5)


def test_correction_weights_steer_only_the_weighted_terms():
    """Row 1 asks for length 120 mm and thickness 30 mm; the Gaussian data give ~170 mm for
    both. With the paper's weights eta = 0.1 corrects the thickness (s = 1/10 mm) and barely
    the length (s = 1/500 mm); weighted (50, 1, 0, 1, 1, 1) it corrects the length and leaves
    the thickness exactly where the uncorrected sampler puts it. Measured (length, thickness):
    off (172.4, 166.0), paper weights (172.4, 32.8), weighted (127.6, 166.0) mm."""
    s = DDIMScheduler()
    c = _cond()
    kw = dict(n_points=512, steps=50, measure_fn=toy_measure, coord_scale_mm=SCALE, correction_max_step=None,
              eta_correction=0.1)
    x_t = torch.randn(2, 512, 3, generator=torch.Generator().manual_seed(3))
    off = sample(GaussianEps(s), s, c, correction=False, x_T=x_t, **kw)
    paper = sample(GaussianEps(s), s, c, x_T=x_t, **kw)
    length = sample(GaussianEps(s), s, c, x_T=x_t, correction_weights=(50, 1, 0, 1, 1, 1), **kw)
    g_off, g_paper, g_len = (toy_measure(o.points_mm.double())[1] for o in (off, paper, length))
    assert abs(float(g_paper[2]) - 30.0) < 0.05 * abs(float(g_off[2]) - 30.0)  # thickness corrected
    assert abs(float(g_len[0]) - 120.0) < 0.25 * abs(float(g_off[0]) - 120.0)  # length corrected
    assert abs(float(g_len[2] - g_off[2])) < 1e-3 * float(g_off[2])  # thickness left alone
    # l_cons stays the unweighted Formula 8
    assert torch.allclose(length.l_cons, consistency_loss(length.points_mm, c, toy_measure), rtol=1e-5)


@pytest.mark.parametrize("bad", [(1, 1, 1), (1, 1, 1, 1, 1, -1), (0,) * 6, (1, 1, float("nan"), 1, 1, 1), "abc",
                                 "111111"])
def test_bad_correction_weights_are_named(bad):
    s = DDIMScheduler()
    with pytest.raises(SamplingError, match="correction_weights"):
        sample(GaussianEps(s), s, _cond(), n_points=64, steps=5, measure_fn=toy_measure, coord_scale_mm=SCALE,
               correction_weights=bad)


@pytest.mark.parametrize("mode", ["x0", "model"])
def test_gradient_correction_lowers_consistency_loss(mode):
    """Same start noise, with and without Formula 10: the correction lowers L_cons.

    Data sd 0.5 (model units) gives thickness ~173 mm against a target of 30 mm. Measured
    L_cons of row 1 without correction 162; with eta = 1e-3 (paper) 151; with eta = 0.1, 0.08.
    """
    s = DDIMScheduler()
    eps = GaussianEps(s, sd=0.5)
    c = _cond()
    kw = dict(n_points=512, steps=50, generator=None, measure_fn=toy_measure, coord_scale_mm=SCALE,
              correction_grad=mode, correction_max_step=None)  # plain Formula 10, no trust region
    off = sample(eps, s, c, correction=False, x_T=torch.randn(2, 512, 3, generator=torch.Generator().manual_seed(3)),
                 **kw)
    for eta_c, factor in ((1e-3, 0.99), (0.1, 0.01)):
        on = sample(eps, s, c, correction=True, eta_correction=eta_c,
                    x_T=torch.randn(2, 512, 3, generator=torch.Generator().manual_seed(3)), **kw)
        assert on.l_cons is not None and off.l_cons is not None
        assert bool((on.l_cons <= off.l_cons).all())
        assert float(on.l_cons[1]) < factor * float(off.l_cons[1]), (eta_c, on.l_cons, off.l_cons)
        assert on.l_cons_trace is not None and on.l_cons_trace.shape == (50, 2)
    # the trace without correction is available for measuring the effect
    traced = sample(eps, s, c, correction=False, return_trace=True,
                    x_T=torch.randn(2, 512, 3, generator=torch.Generator().manual_seed(3)), **kw)
    assert traced.l_cons_trace.shape == (50, 2) and torch.equal(traced.points_mm, off.points_mm)


def test_no_given_parameter_means_no_correction():
    s = DDIMScheduler()
    eps = GaussianEps(s)
    c = Condition.from_raw(np.full((1, 6), np.nan), ["vehicle"])
    calls = []

    def spy(p):
        calls.append(1)
        return toy_measure(p)

    kw = dict(n_points=64, steps=10, measure_fn=spy, coord_scale_mm=SCALE)
    a = sample(eps, s, c, correction=True, x_T=torch.ones(1, 64, 3), **kw)
    b = sample(eps, s, c, correction=False, x_T=torch.ones(1, 64, 3), **kw)
    assert torch.equal(a.points_mm, b.points_mm) and not calls and a.l_cons is None


def test_non_finite_measurement_does_not_poison_sample():
    s = DDIMScheduler()
    eps = GaussianEps(s)
    c = _cond()

    def nan_thickness(p):
        g = toy_measure(p)
        return torch.cat([g[:, :2], g[:, 2:3] * float("nan"), g[:, 3:]], dim=1)

    out = sample(eps, s, c, n_points=64, steps=10, measure_fn=nan_thickness, coord_scale_mm=SCALE,
                 eta_correction=0.1)
    assert bool(torch.isfinite(out.points_mm).all()) and bool(torch.isfinite(out.l_cons).all())


def test_missing_measurement_module_is_a_clear_error():
    if importlib.util.find_spec("paramcad.measure.cloud") is not None:
        fn = default_measure_fn()
        assert callable(fn)
        return
    s = DDIMScheduler()
    with pytest.raises(SamplingError, match="measure_fn"):
        sample(GaussianEps(s), s, _cond(), n_points=8, steps=2, coord_scale_mm=SCALE)
    # without the correction it samples, and l_cons is simply not computed
    out = sample(GaussianEps(s), s, _cond(), n_points=8, steps=2, coord_scale_mm=SCALE, correction=False)
    assert out.l_cons is None


def test_bad_arguments_raise():
    m = _tiny()
    s = DDIMScheduler()
    c = _cond()
    for kw, frag in ((dict(scheduler=DDPMScheduler()), "DDIMScheduler"), (dict(guidance_scale=-1.0), "guidance"),
                     (dict(eta_correction=-1.0), "eta_correction"), (dict(correction_grad="adam"), "correction_grad"),
                     (dict(n_points=0), "n_points"), (dict(batch_size=5), "batch_size"),
                     (dict(x_T=torch.zeros(2, 7, 3)), "x_T"), (dict(cond="long"), "Condition"),
                     (dict(scheduler=DDIMScheduler(num_train_timesteps=500)), "train timesteps")):
        args = dict(model=m, scheduler=s, cond=c, n_points=8, steps=2)
        args.update(kw)
        with pytest.raises(SamplingError, match=frag):
            sample(**args)
    with pytest.raises(SamplingError, match="coord_scale_mm"):
        sample(GaussianEps(s), s, None, n_points=4, steps=2)
    with pytest.raises(SamplingError, match="fixed_point_iters"):
        ddim_invert(m, s, torch.zeros(2, 4, 3), c, steps=2, fixed_point_iters=-1)


def test_correction_steps_limits_correction_to_the_last_steps():
    s = DDIMScheduler()
    eps = GaussianEps(s)
    c = _cond()
    calls = []

    def spy(p):
        calls.append(1)
        return toy_measure(p)

    kw = dict(n_points=128, steps=20, measure_fn=spy, coord_scale_mm=SCALE, eta_correction=0.1,
              correction_max_step=None)
    x_T = torch.randn(2, 128, 3, generator=torch.Generator().manual_seed(4))
    off = sample(eps, s, c, correction=False, x_T=x_T, **kw)
    calls.clear()
    none = sample(eps, s, c, correction=True, correction_steps=0, x_T=x_T, **kw)
    assert torch.equal(none.points_mm, off.points_mm)
    five = sample(eps, s, c, correction=True, correction_steps=5, x_T=x_T, **kw)
    full = sample(eps, s, c, correction=True, x_T=x_T, **kw)
    assert float(full.l_cons[1]) < float(five.l_cons[1]) < float(off.l_cons[1])
    assert five.l_cons_trace.shape == (5, 2) and full.l_cons_trace.shape == (20, 2)
    calls.clear()
    sample(eps, s, c, correction=True, correction_steps=5, x_T=x_T, **kw)
    assert len(calls) == 5 + 1  # measured only where corrected, plus the final l_cons
    with pytest.raises(SamplingError, match="correction_steps"):
        sample(eps, s, c, correction_steps=-1, x_T=x_T, **kw)


@pytest.mark.skipif(importlib.util.find_spec("paramcad.measure.cloud") is None,
                    reason="paramcad.measure.cloud not present")
def test_correction_with_the_real_measurement():
    """Default g = measure_cloud: length 250 mm and thickness 5 mm asked of a Gaussian blob (sd 50 mm).
    Measured L_cons 0.0819 without and 0.0683 with eta = 0.1 over the last 5 of 20 steps (the blob
    measures 276 mm long, 7.8 mm thick; with eta = 1e-2 the change is ~2 %)."""
    from paramcad.measure.cloud import measure_cloud

    s = DDIMScheduler()
    raw = np.full((1, 6), np.nan)
    raw[0, [0, 2]] = [250.0, 5.0]
    c = Condition.from_raw(raw)
    x_T = torch.randn(1, 256, 3, generator=torch.Generator().manual_seed(0))
    kw = dict(n_points=256, steps=20, coord_scale_mm=SCALE, x_T=x_T, correction_steps=5, eta_correction=1e-1)
    off = sample(GaussianEps(s), s, c, correction=False, measure_fn=measure_cloud, **kw)
    on = sample(GaussianEps(s), s, c, correction=True, **kw)  # measure_fn defaults to measure_cloud
    assert float(on.l_cons[0]) < 0.9 * float(off.l_cons[0])


def test_plane_refresh_tracks_the_plane_of_the_real_measurement_only():
    """plane_refresh=1 searches the plane at every step: the same samples as without tracking; a
    longer refresh corrects with the tracked plane (another sample, which the correction still
    steers: measured L_cons 0.300 uncorrected, 0.219 searched, 0.222 tracked), and it cannot
    apply to a custom g."""
    from paramcad.measure.cloud import measure_cloud

    s = DDIMScheduler()
    raw = np.full((1, 6), np.nan)
    raw[0, [0, 3]] = [250.0, 0.9]
    c = Condition.from_raw(raw)
    x_T = torch.randn(1, 256, 3, generator=torch.Generator().manual_seed(0))
    kw = dict(n_points=256, steps=10, coord_scale_mm=SCALE, x_T=x_T, correction_steps=6, eta_correction=1e-1,
              measure_fn=measure_cloud)
    off = sample(GaussianEps(s), s, c, correction=False, **kw)
    full = sample(GaussianEps(s), s, c, **kw)
    every = sample(GaussianEps(s), s, c, plane_refresh=1, **kw)
    tracked = sample(GaussianEps(s), s, c, plane_refresh=5, **kw)
    assert torch.equal(full.points_mm, every.points_mm)
    # the default g computes only the given terms (length, symmetry): the same sample as all six
    six = sample(GaussianEps(s), s, c, **{**kw, "measure_fn": lambda p: measure_cloud(p)})
    assert torch.allclose(full.points_mm, six.points_mm, rtol=0, atol=1e-4)
    assert not torch.equal(full.points_mm, tracked.points_mm)
    assert float(tracked.l_cons[0]) < 0.8 * float(off.l_cons[0])
    # the result's L_cons is always the full g
    with torch.no_grad():
        want = consistency_loss(tracked.points_mm, c, measure_cloud)
    assert torch.allclose(tracked.l_cons, want)
    with pytest.raises(SamplingError, match="plane_refresh"):
        sample(GaussianEps(s), s, c, plane_refresh=0, **kw)
    with pytest.raises(SamplingError, match="custom measure_fn"):
        sample(GaussianEps(s), s, c, **{**kw, "measure_fn": toy_measure, "plane_refresh": 5})


def test_correction_trust_region_caps_each_point_move():
    """correction_max_step bounds one correction's move per point (model units), however large eta is."""
    from paramcad.measure.cloud import measure_cloud

    s = DDIMScheduler()
    raw = np.full((1, 6), np.nan)
    raw[0, [0, 2]] = [150.0, 5.0]
    c = Condition.from_raw(raw)
    x_T = torch.randn(1, 256, 3, generator=torch.Generator().manual_seed(0))
    kw = dict(n_points=256, steps=10, coord_scale_mm=SCALE, x_T=x_T, correction_steps=1, eta_correction=1e3,
              measure_fn=measure_cloud)
    off = sample(GaussianEps(s), s, c, correction=False, **kw).points_mm
    capped = sample(GaussianEps(s), s, c, correction=True, correction_max_step=0.002, **kw).points_mm
    free = sample(GaussianEps(s), s, c, correction=True, correction_max_step=None, **kw).points_mm
    move = (capped - off).norm(dim=-1) / SCALE
    assert float(move.max()) <= 0.002 * (1 + 1e-4) and float(move.max()) > 0.001
    assert float(((free - off).norm(dim=-1) / SCALE).max()) > 0.01  # uncapped, eta = 1e3 jumps far
    with pytest.raises(SamplingError, match="correction_max_step"):
        sample(GaussianEps(s), s, c, correction=True, correction_max_step=-1.0, **kw)


@pytest.mark.parametrize("guidance", [1.0, 2.0])
def test_condition_interval_gives_the_network_the_null_condition_above_t_max(guidance):
    """condition_t_max = 600: every network call at t <= 600 carries the request (with guidance:
    the request and the null row), every call above gets None (the null condition); None
    conditions every call (the paper)."""
    sched = DDIMScheduler()
    seen: list[tuple[int, tuple[bool, ...]]] = []
    gauss = GaussianEps(DDPMScheduler())

    def spy(x, t, cond=None):
        rows = () if cond is None else tuple(bool(v) for v in cond.param_mask.any(dim=1))
        seen.append((int(t), rows))
        return gauss(x, t, cond)

    raw = np.full((1, 6), np.nan)
    raw[0, 0] = 150.0
    cond = Condition.from_raw(raw)
    out = sample(spy, sched, cond, n_points=64, steps=20, guidance_scale=guidance, correction=False,
                 generator=torch.Generator().manual_seed(0), condition_t_max=600, coord_scale_mm=SCALE)
    assert torch.isfinite(out.points_mm).all()
    ts = [int(t) for t in sched.timesteps]
    assert [t for t, _ in seen] == ts and any(t > 600 for t in ts) and any(t <= 600 for t in ts)
    below = (True,) if guidance == 1.0 else (True, False)
    assert all(rows == (below if t <= 600 else ()) for t, rows in seen)
    seen.clear()
    sample(spy, sched, cond, n_points=64, steps=20, correction=False, generator=torch.Generator().manual_seed(0),
           coord_scale_mm=SCALE)
    assert all(rows == (True,) for _, rows in seen) and len(seen) == len(ts)
    for bad in (-1, 1.5, True):
        with pytest.raises(SamplingError, match="condition_t_max"):
            sample(spy, sched, cond, n_points=8, steps=2, correction=False, condition_t_max=bad, coord_scale_mm=SCALE)


def test_condition_interval_changes_only_the_steps_above_it():
    """On a tiny network, condition_t_max = 999 (above every timestep) is the plain conditional
    sample, bit for bit, and condition_t_max = 0 is the unconditional one up to the last step."""
    m = _tiny()
    sched = DDIMScheduler()
    raw = np.full((1, 6), np.nan)
    raw[0, 0] = 150.0
    cond = Condition.from_raw(raw)
    kw = dict(n_points=32, steps=5, correction=False, coord_scale_mm=SCALE)
    plain = sample(m, sched, cond, generator=torch.Generator().manual_seed(1), **kw).points_mm
    every = sample(m, sched, cond, generator=torch.Generator().manual_seed(1), condition_t_max=999, **kw).points_mm
    assert torch.equal(plain, every)
    none = sample(m, sched, None, generator=torch.Generator().manual_seed(1), **kw).points_mm
    late = sample(m, sched, cond, generator=torch.Generator().manual_seed(1), condition_t_max=0, **kw).points_mm
    assert not torch.equal(late, plain)
    assert float((late - none).abs().max()) < float((plain - none).abs().max())


def test_x0_bound_is_half_the_requested_length_times_the_margin_in_model_units():
    raw = np.full((3, 6), np.nan)
    raw[0, 0], raw[2, [0, 2]] = 250.0, [120.0, 3.0]  # sample 1 gives no length
    cond = Condition.from_raw(raw)
    b = x0_bound(cond, SCALE, clip_x0=None, length_box=1.05)
    assert b.shape == (3, 1, 1)
    assert b.flatten().tolist() == pytest.approx([1.05 * 125.0 / SCALE, math.inf, 1.05 * 60.0 / SCALE])
    # with clip_x0 the tighter bound holds; without a box clip_x0 alone
    assert x0_bound(cond, SCALE, clip_x0=1.0, length_box=1.05).flatten().tolist() == pytest.approx(
        [1.0, 1.0, 0.63])
    assert x0_bound(cond, SCALE, clip_x0=3.0) == 3.0 and x0_bound(cond, SCALE) is None
    assert x0_bound(None, SCALE, 3.0, 1.05) == 3.0 and x0_bound(Condition.null(2), SCALE, None, 1.05) is None
    for kw, frag in ((dict(length_box=0.0), "length_box"), (dict(length_box=True), "length_box"),
                     (dict(clip_x0=-1.0, length_box=1.0), "clip_x0")):
        with pytest.raises(SamplingError, match=frag):
            x0_bound(cond, SCALE, **kw)


def test_length_box_holds_each_sample_inside_its_requested_length():
    """Data ~ N(0, 0.5^2): unboxed samples spread past +-60 mm; with the box each request with a
    length L ends inside [-L/2, L/2] mm per coordinate (the last x0_hat is clamped and the last
    DDIM step returns it), and a request without a length is left as it was."""
    s = DDIMScheduler()
    raw = np.full((3, 6), np.nan)
    raw[0, 0], raw[2, 0] = 40.0, 90.0
    cond = Condition.from_raw(raw)
    kw = dict(n_points=500, steps=30, correction=False, coord_scale_mm=SCALE)
    free = sample(GaussianEps(s), s, cond, generator=torch.Generator().manual_seed(0), **kw).points_mm
    boxed = sample(GaussianEps(s), s, cond, generator=torch.Generator().manual_seed(0), length_box=1.0,
                   **kw).points_mm
    assert float(free[0].abs().max()) > 60.0
    assert float(boxed[0].abs().max()) <= 20.0 * (1 + 1e-4) and float(boxed[2].abs().max()) <= 45.0 * (1 + 1e-4)
    assert float(boxed[0].abs().max()) > 19.0  # the box is filled, not shrunk past it
    torch.testing.assert_close(boxed[1], free[1])
    with pytest.raises(SamplingError, match="length_box"):
        sample(GaussianEps(s), s, cond, length_box=-1.0, **kw)


@settings(max_examples=40, deadline=None)
@given(lengths=st.lists(st.one_of(st.none(), st.floats(10.0, 500.0)), min_size=1, max_size=5),
       margin=st.floats(0.5, 2.0), clip=st.one_of(st.none(), st.floats(0.05, 5.0)))
def test_property_the_length_box_never_loosens_the_clamp_and_bounds_only_given_lengths(lengths, margin, clip):
    """For any batch of requests (length given or not), margin and clip_x0: each bound is
    min(clip, m L / 2 / scale) where L is given and clip (inf) elsewhere, positive, and clamping
    with it keeps every coordinate inside it and leaves coordinates already inside unchanged."""
    from paramcad.generate.schedulers import clamp_x0

    raw = np.full((len(lengths), 6), np.nan)
    raw[:, 0] = [np.nan if v is None else v for v in lengths]
    cond = Condition.from_raw(raw)
    b = x0_bound(cond, SCALE, clip, margin)
    if all(v is None for v in lengths):
        assert b == clip
        return
    b = b.flatten()
    for i, v in enumerate(lengths):
        want = math.inf if v is None else margin * v / 2 / SCALE
        want = want if clip is None else min(want, clip)
        assert float(b[i]) == pytest.approx(want, rel=1e-6) and float(b[i]) > 0
    x = torch.randn(len(lengths), 16, 3, generator=torch.Generator().manual_seed(len(lengths))) * 3
    y = clamp_x0(x, b.view(-1, 1, 1))
    inside = x.abs() <= b.view(-1, 1, 1)
    assert bool((y.abs() <= b.view(-1, 1, 1) * (1 + 1e-6)).all()) and torch.equal(y[inside], x[inside])
