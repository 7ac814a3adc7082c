"""DDPM: the forward process (Formula 1) and ancestral reverse step (Formula 2).

Ho, Jain & Abbeel, "Denoising Diffusion Probabilistic Models", 2020; paper
section II.A. Timesteps are indices ``t in {0, ..., T-1}`` (index t is the
paper's step t + 1); see ``_common``.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch

from paramcad.generate.schedulers._common import (
    ClosedForms,
    SchedulerError,
    check_same_shape,
    check_timestep,
    coef,
    make_betas,
)

__all__ = ["DDPMScheduler"]


class DDPMScheduler(ClosedForms):
    """Linear-beta DDPM with the paper's defaults (T = 1000, beta 1e-4 -> 0.02).

    Attributes (float64 tensors of shape (T,)): ``betas``, ``alphas`` (1 - beta),
    ``alphas_cumprod`` (alpha_bar), ``posterior_variance``
    (beta_t (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t), with alpha_bar_{-1} = 1).
    """

    def __init__(
        self,
        num_train_timesteps: int = 1000,
        beta_start: float = 1e-4,
        beta_end: float = 0.02,
        beta_schedule: str = "linear",
    ) -> None:
        self.num_train_timesteps = num_train_timesteps
        self.beta_start = beta_start
        self.beta_end = beta_end
        self.beta_schedule = beta_schedule
        self.betas = make_betas(num_train_timesteps, beta_start, beta_end, beta_schedule)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)
        prev = torch.cat([torch.ones(1, dtype=torch.float64), self.alphas_cumprod[:-1]])
        self.alphas_cumprod_prev = prev
        self.posterior_variance = self.betas * (1.0 - prev) / (1.0 - self.alphas_cumprod)
        # Coefficients formed in float64 before any cast: 1 - alpha_bar in float32
        # loses ~3 digits near t = 0 (alpha_bar_0 = 0.9999).
        self._sqrt_ab = self.alphas_cumprod.sqrt()
        self._sqrt_1m_ab = (1.0 - self.alphas_cumprod).sqrt()
        self._eps_coef = self.betas / self._sqrt_1m_ab  # beta_t / sqrt(1 - alpha_bar_t)
        self._inv_sqrt_alpha = self.alphas.rsqrt()
        self._sigma = self.posterior_variance.sqrt()
        self.timesteps = torch.arange(num_train_timesteps - 1, -1, -1, dtype=torch.long)

    # -- configuration ------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """Constructor arguments; ``DDPMScheduler(**s.config)`` rebuilds ``s``."""
        return {
            "num_train_timesteps": self.num_train_timesteps,
            "beta_start": self.beta_start,
            "beta_end": self.beta_end,
            "beta_schedule": self.beta_schedule,
        }

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> "DDPMScheduler":
        unknown = set(config) - {"num_train_timesteps", "beta_start", "beta_end", "beta_schedule"}
        if unknown:
            raise SchedulerError(f"unknown DDPMScheduler config key(s) {sorted(unknown)}")
        return cls(**dict(config))

    def __repr__(self) -> str:
        return f"DDPMScheduler({', '.join(f'{k}={v!r}' for k, v in self.config.items())})"

    # -- reverse process ----------------------------------------------------
    def step(
        self,
        eps: torch.Tensor,
        t: int,
        x_t: torch.Tensor,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One ancestral step x_t -> x_{t-1} ~ p_theta(x_{t-1} | x_t) (Formula 2).

        eps : eps_theta(x_t, t), same shape as x_t. ``noise`` (same shape) may
        be given instead of drawing it from ``generator``; at t = 0 no noise is
        added and the mean is returned.
        """
        check_same_shape(eps=eps, x_t=x_t)
        tt = check_timestep(t, self.num_train_timesteps, allow_tensor=False)
        # 1. Coefficients at t (float64 tables): beta_t / sqrt(1 - alpha_bar_t), 1 / sqrt(alpha_t).
        c_eps = coef(self._eps_coef, tt, x_t)
        c_x = coef(self._inv_sqrt_alpha, tt, x_t)
        # 2. Mean of Formula 2: (x_t - beta_t / sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_t).
        mean = c_x * (x_t - c_eps * eps)
        if int(tt) == 0:
            return mean
        # 3. sigma_t^2: the posterior variance beta~_t (Ho et al. eq. 7).
        sigma = coef(self._sigma, tt, x_t)
        # 4. x_{t-1} = mean + sigma_t z, z ~ N(0, I).
        if noise is None:
            noise = torch.randn(x_t.shape, generator=generator, dtype=x_t.dtype, device=x_t.device)
        else:
            check_same_shape(noise=noise, x_t=x_t)
        return mean + sigma * noise
