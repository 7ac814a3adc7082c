"""DDPM and DDIM schedulers: golden tables, slow references, analytic Gaussian oracles.

Analytic oracle: data x0 ~ N(mu, s^2 I). Then x_t ~ N(sqrt(ab_t) mu, v_t I) with
v_t = ab_t s^2 + 1 - ab_t, and the exact noise prediction is
eps*(x_t, t) = E[eps | x_t] = sqrt(1 - ab_t) (x_t - sqrt(ab_t) mu) / v_t.
"""

import math

import pytest
import torch

from paramcad.errors import ParamCadError
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler, SchedulerError, scheduler_from_dict


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def slow_alphas_cumprod(T=1000, b0=1e-4, b1=0.02):
    out, prod = [], 1.0
    for i in range(T):
        beta = b0 + (b1 - b0) * i / (T - 1)
        prod *= 1.0 - beta
        out.append(prod)
    return out


def gaussian_eps(mu, s, sched):
    ab_table = sched.alphas_cumprod

    def eps(x, t, cond=None):
        ab = float(ab_table[t])
        return math.sqrt(1 - ab) * (x - math.sqrt(ab) * mu) / (ab * s * s + 1 - ab)

    return eps


# -- shared behaviour of both schedulers (diffusers-style common tests) --------------------------
@pytest.mark.parametrize("cls", [DDPMScheduler, DDIMScheduler])
class TestSchedulerCommon:
    def test_golden_tables(self, cls):
        s = cls()
        assert s.alphas_cumprod.dtype == torch.float64 and s.alphas_cumprod.shape == (1000,)
        # Pinned: a change in the beta schedule or its indexing fails here.
        golden = {0: 0.9999, 1: 0.9997800920720721, 99: 0.89701814567496, 249: 0.5240853738253606,
                  499: 0.07858724288177824, 749: 0.003350550438936774, 999: 4.0358297653756754e-05}
        for t, v in golden.items():
            assert float(s.alphas_cumprod[t]) == pytest.approx(v, rel=1e-12), t
        assert float(s.betas[0]) == pytest.approx(1e-4, rel=1e-12)
        assert float(s.betas[-1]) == pytest.approx(0.02, rel=1e-12)
        assert torch.allclose(s.alphas, 1 - s.betas)

    def test_alphas_cumprod_matches_slow_product(self, cls):
        ref = torch.tensor(slow_alphas_cumprod(), dtype=torch.float64)
        assert torch.allclose(cls().alphas_cumprod, ref, rtol=1e-12, atol=0)

    def test_add_noise_matches_slow_reference(self, cls):
        s = cls()
        g = torch.Generator().manual_seed(0)
        x0, noise = torch.randn(5, 7, 3, generator=g), torch.randn(5, 7, 3, generator=g)
        t = torch.tensor([0, 1, 500, 998, 999])
        out = s.add_noise(x0, noise, t)
        ref = slow_alphas_cumprod()
        for b in range(5):
            ab = ref[int(t[b])]
            expect = math.sqrt(ab) * x0[b].double() + math.sqrt(1 - ab) * noise[b].double()
            assert torch.allclose(out[b].double(), expect, atol=1e-6, rtol=0)
        # scalar t broadcasts over the batch
        assert torch.equal(s.add_noise(x0, noise, 250), s.add_noise(x0, noise, torch.full((5,), 250)))

    def test_predict_x0_inverts_add_noise(self, cls):
        s = cls()
        g = torch.Generator().manual_seed(1)
        x0, noise = torch.randn(4, 9, 3, generator=g), torch.randn(4, 9, 3, generator=g)
        t = torch.tensor([0, 10, 300, 900])
        assert torch.allclose(s.predict_x0(noise, t, s.add_noise(x0, noise, t)), x0, atol=2e-4)

    def test_config_round_trip(self, cls):
        s = cls(num_train_timesteps=500, beta_start=2e-4, beta_end=0.03, beta_schedule="scaled_linear")
        r = cls.from_config(s.config)
        assert r.config == s.config and torch.equal(r.alphas_cumprod, s.alphas_cumprod)
        d = scheduler_from_dict({"class": cls.__name__, "config": s.config})
        assert type(d) is cls and d.config == s.config

    @pytest.mark.parametrize("kw", [dict(num_train_timesteps=1), dict(num_train_timesteps=10.0),
                                    dict(beta_start=0.0), dict(beta_end=1.5), dict(beta_start=0.1, beta_end=0.01),
                                    dict(beta_schedule="quadratic"), dict(beta_start=float("nan"))])
    def test_bad_config_raises(self, cls, kw):
        with pytest.raises(SchedulerError) as err:
            cls(**kw)
        assert isinstance(err.value, ParamCadError) and isinstance(err.value, ValueError)
        assert next(iter(kw)) in str(err.value)

    def test_bad_add_noise_arguments_raise(self, cls):
        s = cls()
        x = torch.zeros(2, 4, 3)
        for bad_t in (1000, -1, 2.0, True, torch.tensor([1.0, 2.0]), torch.tensor([1, 2, 3])):
            with pytest.raises(SchedulerError):
                s.add_noise(x, x, bad_t)
        with pytest.raises(SchedulerError, match="shape"):
            s.add_noise(x, torch.zeros(2, 5, 3), 3)
        with pytest.raises(SchedulerError):
            cls.from_config({"num_train_timesteps": 10, "bogus": 1})


# -- DDPM ---------------------------------------------------------------------------------
def slow_ddpm_step(eps, t, x, noise, T=1000):
    ab = slow_alphas_cumprod(T)
    beta = 1e-4 + (0.02 - 1e-4) * t / (T - 1)
    mean = (x.double() - beta / math.sqrt(1 - ab[t]) * eps.double()) / math.sqrt(1 - beta)
    if t == 0:
        return mean
    var = beta * (1 - ab[t - 1]) / (1 - ab[t])
    return mean + math.sqrt(var) * noise.double()


def test_ddpm_step_matches_slow_reference():
    s = DDPMScheduler()
    g = torch.Generator().manual_seed(2)
    x, eps, z = (torch.randn(3, 11, 3, generator=g) for _ in range(3))
    for t in (0, 1, 17, 500, 999):
        out = s.step(eps, t, x, noise=z)
        assert torch.allclose(out.double(), slow_ddpm_step(eps, t, x, z), atol=1e-5, rtol=1e-6), t
    # posterior variance golden values
    assert float(s.posterior_variance[0]) == 0.0
    assert float(s.posterior_variance[999]) == pytest.approx(0.02 * (1 - 4.0358297653756754e-05 / (1 - 0.02))
                                                             / (1 - 4.0358297653756754e-05), rel=1e-6)
    # generator-drawn noise is reproducible; t = 0 adds none
    a = s.step(eps, 10, x, generator=torch.Generator().manual_seed(5))
    b = s.step(eps, 10, x, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)
    assert torch.equal(s.step(eps, 0, x, noise=z), s.step(eps, 0, x, noise=2 * z))


def test_ddpm_ancestral_sampling_recovers_gaussian_target():
    """1000 ancestral steps with the exact eps turn N(0, I) into N(mu, s^2)."""
    s = DDPMScheduler()
    mu, sd = 1.5, 0.3
    eps = gaussian_eps(mu, sd, s)
    g = torch.Generator().manual_seed(3)
    x = torch.randn(1, 6000, 3, generator=g, dtype=torch.float64)
    for t in range(999, -1, -1):
        x = s.step(eps(x, t), t, x, generator=g)
    # sampling error of the mean: sd / sqrt(18000) ~ 2.2e-3; of the std ~ 1.6e-3
    assert float(x.mean()) == pytest.approx(mu, abs=0.01)
    assert float(x.std()) == pytest.approx(sd, rel=0.02)


def test_ddpm_step_bad_arguments():
    s = DDPMScheduler()
    x = torch.zeros(1, 4, 3)
    with pytest.raises(SchedulerError):
        s.step(x, torch.tensor([3, 4]), x)
    with pytest.raises(SchedulerError):
        s.step(x, 1000, x)
    with pytest.raises(SchedulerError, match="shape"):
        s.step(x, 3, x, noise=torch.zeros(1, 5, 3))


# -- DDIM ---------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 7, 50, 199, 200, 333, 999, 1000])
@pytest.mark.parametrize("spacing", ["trailing", "leading", "linspace"])
def test_ddim_set_timesteps_any_count(n, spacing):
    s = DDIMScheduler(timestep_spacing=spacing)
    ts = s.set_timesteps(n)
    assert ts.dtype == torch.long and ts.shape == (n,)
    assert len(set(ts.tolist())) == n and bool((ts[:-1] > ts[1:]).all())
    assert 0 <= int(ts.min()) and int(ts.max()) <= 999
    if spacing in ("trailing", "linspace"):
        assert int(ts[0]) == 999
    if spacing == "linspace" and n > 1:
        assert int(ts[-1]) == 0
    assert s.prev_timestep(int(ts[-1])) == -1
    assert torch.equal(s.inversion_timesteps, ts.flip(0))


def test_ddim_default_schedule_golden():
    s = DDIMScheduler()
    ts = s.set_timesteps()  # 200 (paper)
    assert ts[:3].tolist() == [999, 994, 989] and ts[-3:].tolist() == [14, 9, 4]
    assert DDIMScheduler(timestep_spacing="leading").set_timesteps(200)[:2].tolist() == [995, 990]


@pytest.mark.parametrize("bad", [0, 1001, -3, 2.5, True, "200"])
def test_ddim_bad_step_count_raises(bad):
    with pytest.raises(SchedulerError, match="num_inference_steps"):
        DDIMScheduler().set_timesteps(bad)


def slow_ddim_step(eps, t, t_prev, x, eta=0.0, noise=None):
    ab = slow_alphas_cumprod()
    a_t, a_p = ab[t], (ab[t_prev] if t_prev >= 0 else 1.0)
    x0 = (x.double() - math.sqrt(1 - a_t) * eps.double()) / math.sqrt(a_t)
    sigma = eta * math.sqrt((1 - a_p) / (1 - a_t)) * math.sqrt(1 - a_t / a_p)
    out = math.sqrt(a_p) * x0 + math.sqrt(1 - a_p - sigma**2) * eps.double()
    return out + sigma * noise.double() if eta > 0 else out


def test_ddim_step_matches_slow_reference():
    s = DDIMScheduler()
    s.set_timesteps(37)
    g = torch.Generator().manual_seed(4)
    x, eps, z = (torch.randn(2, 13, 3, generator=g) for _ in range(3))
    for t in s.timesteps.tolist():
        tp = s.prev_timestep(t)
        assert torch.allclose(s.step(eps, t, x).double(), slow_ddim_step(eps, t, tp, x), atol=2e-4, rtol=1e-5)
        got = s.step(eps, t, x, eta=0.7, noise=z).double()
        assert torch.allclose(got, slow_ddim_step(eps, t, tp, x, 0.7, z), atol=2e-4, rtol=1e-5)
    # eta = 0 is deterministic and draws no random numbers
    state = torch.get_rng_state()
    a, b = s.step(eps, 999, x), s.step(eps, 999, x)
    assert torch.equal(a, b) and torch.equal(state, torch.get_rng_state())


def test_ddim_step_errors():
    s = DDIMScheduler()
    x = torch.zeros(1, 4, 3)
    with pytest.raises(SchedulerError, match="set_timesteps"):
        s.step(x, 999, x)
    s.set_timesteps(10)
    with pytest.raises(SchedulerError, match="not in the 10-step schedule"):
        s.step(x, 998, x)
    with pytest.raises(SchedulerError, match="eta"):
        s.step(x, 999, x, eta=1.5)
    with pytest.raises(SchedulerError, match="timestep_spacing"):
        DDIMScheduler(timestep_spacing="uniform")


def ddim_gain(s, mu_unused, sd):
    """Closed form of the DDIM chain for Gaussian data with exact eps: x0 - mu = K (x_T - sqrt(ab_T) mu).

    One step maps y_t = x_t - sqrt(ab_t) mu to y_prev = [sqrt(ab_t ab_p) sd^2 + sqrt((1-ab_t)(1-ab_p))] / v_t * y_t.
    """
    ab = slow_alphas_cumprod()
    K = 1.0
    for t in s.timesteps.tolist():
        tp = s.prev_timestep(t)
        a_t, a_p = ab[t], (ab[tp] if tp >= 0 else 1.0)
        K *= (math.sqrt(a_t * a_p) * sd * sd + math.sqrt((1 - a_t) * (1 - a_p))) / (a_t * sd * sd + 1 - a_t)
    return K


@pytest.mark.parametrize("steps", [200, 50])
def test_ddim_with_analytic_eps_recovers_target(steps):
    s = DDIMScheduler()
    mu, sd = -0.8, 0.5
    eps = gaussian_eps(mu, sd, s)
    s.set_timesteps(steps)
    g = torch.Generator().manual_seed(6)
    xT = torch.randn(1, 8000, 3, generator=g, dtype=torch.float64)
    x = xT.clone()
    for t in s.timesteps.tolist():
        x = s.step(eps(x, t), t, x)
    # the whole chain equals its closed form (a slow, obviously-correct reference) ...
    K = ddim_gain(s, mu, sd)
    ab_T = float(s.alphas_cumprod[999])
    assert torch.allclose(x, mu + K * (xT - math.sqrt(ab_T) * mu), atol=1e-10)
    # ... and the samples have the target mean (sampling error ~ K / sqrt(24000) ~ 3e-3) and nearly its std:
    # deterministic DDIM shrinks the std by its discretisation factor K / sd (measured 0.985 at 200
    # steps, 0.943 at 50 for sd = 0.5)
    assert float(x.mean()) == pytest.approx(mu, abs=0.012)
    assert K / sd == pytest.approx(1.0, abs=0.025 if steps == 200 else 0.08)
    assert float(x.std()) == pytest.approx(sd, rel=0.03 if steps == 200 else 0.09)


@pytest.mark.parametrize("fixed_point_iters, max_err, rms_err", [(0, 0.04, 0.012), (3, 1e-5, 1e-6)])
def test_ddim_inversion_round_trip_analytic(fixed_point_iters, max_err, rms_err):
    """x0 -> invert (200 steps) -> sample (200 steps) returns x0.

    Plain inversion evaluates eps at the lower level (eps(x_prev, t) for eps(x_t, t)):
    measured max 0.025, RMS 0.008 for data of std 0.6. Three fixed-point iterations
    x_t <- invert(eps(x_t, t), t, x_prev) make each step the exact inverse of the DDIM
    step: measured max 3e-7.
    """
    s = DDIMScheduler()
    mu, sd = 0.4, 0.6
    eps = gaussian_eps(mu, sd, s)
    s.set_timesteps(200)
    g = torch.Generator().manual_seed(7)
    x0 = mu + sd * torch.randn(1, 2000, 3, generator=g, dtype=torch.float64)
    x = x0.clone()
    for t in s.inversion_timesteps.tolist():
        x_prev = x
        x = s.invert(eps(x_prev, t), t, x_prev)
        for _ in range(fixed_point_iters):
            x = s.invert(eps(x, t), t, x_prev)
    # the inverted latent has the forward marginal's spread at T (~1)
    ab_T = float(s.alphas_cumprod[999])
    assert float(x.std()) == pytest.approx(math.sqrt(ab_T * sd**2 + 1 - ab_T), rel=0.05)
    for t in s.timesteps.tolist():
        x = s.step(eps(x, t), t, x)
    err = (x - x0).abs()
    assert float(err.max()) < max_err and float(err.pow(2).mean().sqrt()) < rms_err


def _step_inputs(seed, batch, n, step_index):
    """A 10-step DDIM scheduler, random x_t (std 3) and eps of shape (batch, n, 3), and its t."""
    import torch

    from paramcad.generate import DDIMScheduler

    s = DDIMScheduler()
    s.set_timesteps(10)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, n, 3, generator=g) * 3
    eps = torch.randn(batch, n, 3, generator=g)
    return s, x, eps, int(s.timesteps[step_index])


def test_ddim_clip_x0_bounds_the_estimate_and_is_a_no_op_when_loose():
    import torch

    from paramcad.generate import SchedulerError

    s, x, eps, t = _step_inputs(0, 2, 50, 0)
    free = s.step(eps, t, x)
    torch.testing.assert_close(s.step(eps, t, x, clip_x0=1e9), free)
    clipped = s.step(eps, t, x, clip_x0=0.5)
    # x_prev = sqrt(ab_prev) x0 + sqrt(1 - ab_prev) eps', with eps' re-derived from the clamped x0:
    t_prev = s.prev_timestep(t)
    ab, abp = s.alpha_bar(t), s.alpha_bar(t_prev)
    x0 = ((x - (1 - ab) ** 0.5 * eps) / ab**0.5).clamp(-0.5, 0.5)
    eps2 = (x - ab**0.5 * x0) / (1 - ab) ** 0.5
    torch.testing.assert_close(clipped, abp**0.5 * x0 + (1 - abp) ** 0.5 * eps2, rtol=1e-5, atol=1e-5)
    with pytest.raises(SchedulerError, match="clip_x0"):
        s.step(eps, t, x, clip_x0=-1.0)


def test_ddim_clip_x0_per_sample_bounds_match_the_scalar_clip_of_each_sample():
    import torch

    from paramcad.generate import SchedulerError

    s, x, eps, t = _step_inputs(1, 3, 40, 2)
    bounds = torch.tensor([0.5, 2.0, float("inf")]).view(-1, 1, 1)
    out = s.step(eps, t, x, clip_x0=bounds)
    torch.testing.assert_close(out[0], s.step(eps[:1], t, x[:1], clip_x0=0.5)[0])
    torch.testing.assert_close(out[1], s.step(eps[1:2], t, x[1:2], clip_x0=2.0)[0])
    torch.testing.assert_close(out[2], s.step(eps[2:], t, x[2:])[0])  # inf: no clip
    for bad, frag in ((torch.tensor([0.5, -1.0, 1.0]).view(-1, 1, 1), "positive"),
                      (torch.tensor([0.5, float("nan"), 1.0]).view(-1, 1, 1), "positive"),
                      (torch.ones(2, 1, 1), "broadcast")):
        with pytest.raises(SchedulerError, match=frag):
            s.step(eps, t, x, clip_x0=bad)


@pytest.mark.parametrize("steps,max_off", [(200, 0.05), (1000, 0.02)])
def test_ddim_with_the_point_set_posterior_lands_on_the_set(steps, max_off):
    """Data uniform over a finite point set (a 'part' of 24 points on a ring, 0.26 apart, model
    units): the exact E[eps | x_t] is a softmax over the set. Deterministic DDIM from pure noise,
    with the x0 clamp on as in ``generate``, must put every sample on a point of the set and use
    the whole set. The output is x0_hat at the last timestep (trailing spacing: t = 4 at 200
    steps, noise 0.026; t = 0 at 1,000 steps), so a sample may sit that far off its point."""
    from paramcad.benchmarks.generate import _oracle_eps

    ang = torch.arange(24, dtype=torch.float64) * (2 * math.pi / 24)
    ring = torch.stack([torch.cos(ang), torch.sin(ang), 0.1 * torch.sin(3 * ang)], dim=1)[None]  # (1, 24, 3)
    sched = DDIMScheduler()
    sched.set_timesteps(steps)
    x = torch.randn(1, 512, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    for t in (int(v) for v in sched.timesteps):
        ab = float(sched.alphas_cumprod[t])
        eps = _oracle_eps(ring, x / math.sqrt(ab), torch.zeros_like(x), ab)
        x = sched.step(eps, t, x, eta=0.0, clip_x0=3.0)
    d = torch.cdist(x[0], ring[0])
    assert float(d.min(dim=1).values.max()) < max_off
    hit = torch.bincount(d.argmin(dim=1), minlength=24)
    assert int((hit > 0).sum()) == 24 and int(hit.max()) < 4 * 512 / 24
