"""DDIM: deterministic (eta = 0) sampling on a subsequence of timesteps, and inversion.

Song, Meng & Ermon, "Denoising Diffusion Implicit Models", ICLR 2021, eq. 12
and 16. Paper section II.A.2 samples with DDIM in 200 steps and sigma_t = 0.
Same beta table and index convention as ``DDPMScheduler`` (see ``_common``):
a model trained with DDPM's ``add_noise`` is sampled with this scheduler.

Timestep spacing (``set_timesteps``), for n inference steps over T:

* ``"trailing"`` (default): t_i = round((n - i) T / n) - 1, i = 0..n-1, so the
  first step is t = T - 1, where training put the noisiest inputs (Lin et al.
  2024, "Common diffusion noise schedules and sample steps are flawed"). The
  last step is then t = T / n - 1, and the sample is x0_hat there: t = 4
  (noise sqrt(1 - alpha_bar) = 0.026) at 200 steps, t = 49 (0.17) at 20 steps.
* ``"leading"``: t_i = (n - 1 - i) * (T // n) (the original DDIM code).
* ``"linspace"``: round(linspace(T - 1, 0, n)).

The level after the last timestep is "t = -1", the clean data, with
alpha_bar_{-1} = 1 when ``set_alpha_to_one`` (else alpha_bar_0).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from paramcad.generate.schedulers._common import (
    ClosedForms,
    SchedulerError,
    check_same_shape,
    check_timestep,
    clamp_x0,
    make_betas,
)

__all__ = ["DDIMScheduler", "TIMESTEP_SPACINGS"]

TIMESTEP_SPACINGS: tuple[str, ...] = ("trailing", "leading", "linspace")
_CONFIG_KEYS = ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule", "timestep_spacing",
                "set_alpha_to_one")


class DDIMScheduler(ClosedForms):
    """DDIM with the paper's defaults; call ``set_timesteps`` before ``step``/``invert``.

    ``timesteps`` : (n,) long, descending (sampling order).
    ``inversion_timesteps`` : the same, ascending (inversion order).
    """

    def __init__(
        self,
        num_train_timesteps: int = 1000,
        beta_start: float = 1e-4,
        beta_end: float = 0.02,
        beta_schedule: str = "linear",
        timestep_spacing: str = "trailing",
        set_alpha_to_one: bool = True,
    ) -> None:
        if timestep_spacing not in TIMESTEP_SPACINGS:
            raise SchedulerError(f"unknown timestep_spacing {timestep_spacing!r}; expected one of {TIMESTEP_SPACINGS}")
        if not isinstance(set_alpha_to_one, bool):
            raise SchedulerError(f"set_alpha_to_one must be a bool, got {type(set_alpha_to_one).__name__}")
        self.num_train_timesteps = num_train_timesteps
        self.beta_start = beta_start
        self.beta_end = beta_end
        self.beta_schedule = beta_schedule
        self.timestep_spacing = timestep_spacing
        self.set_alpha_to_one = set_alpha_to_one
        self.betas = make_betas(num_train_timesteps, beta_start, beta_end, beta_schedule)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)
        self.final_alpha_cumprod = 1.0 if set_alpha_to_one else float(self.alphas_cumprod[0])
        # float64 before any cast: 1 - alpha_bar in float32 loses ~3 digits near t = 0
        self._sqrt_ab = self.alphas_cumprod.sqrt()
        self._sqrt_1m_ab = (1.0 - self.alphas_cumprod).sqrt()
        self.num_inference_steps: int | None = None
        self.timesteps = torch.empty(0, dtype=torch.long)
        self._prev: dict[int, int] = {}

    # -- configuration ------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """Constructor arguments; ``DDIMScheduler(**s.config)`` rebuilds ``s``."""
        return {k: getattr(self, k) for k in _CONFIG_KEYS}

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> "DDIMScheduler":
        unknown = set(config) - set(_CONFIG_KEYS)
        if unknown:
            raise SchedulerError(f"unknown DDIMScheduler config key(s) {sorted(unknown)}")
        return cls(**dict(config))

    def __repr__(self) -> str:
        return f"DDIMScheduler({', '.join(f'{k}={v!r}' for k, v in self.config.items())})"

    # -- timesteps ----------------------------------------------------------
    def set_timesteps(self, num_inference_steps: int = 200) -> torch.Tensor:
        """Choose ``num_inference_steps`` (1..T) timesteps; returns them, descending."""
        n = num_inference_steps
        T = self.num_train_timesteps
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise SchedulerError(f"num_inference_steps must be an int, got {type(n).__name__}")
        n = int(n)
        if not 1 <= n <= T:
            raise SchedulerError(f"num_inference_steps must be in [1, {T}], got {n}")
        if self.timestep_spacing == "trailing":
            ts = np.round(np.arange(n, 0, -1, dtype=np.float64) * T / n).astype(np.int64) - 1
        elif self.timestep_spacing == "leading":
            ts = np.arange(n - 1, -1, -1, dtype=np.int64) * (T // n)
        else:
            ts = np.round(np.linspace(T - 1, 0, n)).astype(np.int64)
        if len(np.unique(ts)) != n or ts.min() < 0 or ts.max() > T - 1:  # cannot happen for 1 <= n <= T
            raise SchedulerError(f"internal: timesteps {ts} are not {n} distinct indices in [0, {T - 1}]")
        self.num_inference_steps = n
        self.timesteps = torch.from_numpy(ts.copy())
        lst = [int(x) for x in ts]
        self._prev = {t: (lst[i + 1] if i + 1 < n else -1) for i, t in enumerate(lst)}
        return self.timesteps

    @property
    def inversion_timesteps(self) -> torch.Tensor:
        return self.timesteps.flip(0)

    def prev_timestep(self, t: int) -> int:
        """The timestep after ``t`` in sampling order (-1 after the last one)."""
        if not self._prev:
            raise SchedulerError("call set_timesteps(num_inference_steps) before stepping")
        tt = int(check_timestep(t, self.num_train_timesteps, allow_tensor=False))
        if tt not in self._prev:
            raise SchedulerError(
                f"timestep {tt} is not in the {self.num_inference_steps}-step schedule "
                f"({self.timestep_spacing} spacing); use one of scheduler.timesteps"
            )
        return self._prev[tt]

    def alpha_bar(self, t: int) -> float:
        """alpha_bar_t as a Python float; t = -1 gives the final (clean) level."""
        if t == -1:
            return self.final_alpha_cumprod
        return float(self.alphas_cumprod[int(check_timestep(t, self.num_train_timesteps, allow_tensor=False))])

    # -- reverse and inverse steps -------------------------------------------
    def step(
        self,
        eps: torch.Tensor,
        t: int,
        x_t: torch.Tensor,
        eta: float = 0.0,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        clip_x0: float | torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One DDIM step x_t -> x_{t_prev}; deterministic for ``eta = 0`` (the paper's setting).

        eps : eps_theta(x_t, t), same shape as x_t.
        clip_x0 : if given, x0_hat is clamped to [-clip_x0, clip_x0] (model units)
            and eps re-derived from it (``clip_sample`` of diffusers): a point
            whose estimate at high noise lands far outside any part is pulled
            back instead of being carried out of the training distribution.
            A tensor (broadcastable to x_t, e.g. (B, 1, 1)) gives each sample
            its own bound (``sampling.x0_bound``); ``inf`` entries do not clip.
        """
        check_same_shape(eps=eps, x_t=x_t)
        if not (isinstance(eta, (int, float)) and 0.0 <= eta <= 1.0) or isinstance(eta, bool):
            raise SchedulerError(f"eta must be a number in [0, 1], got {eta!r}")
        # 1. The previous timestep in the schedule.
        t_prev = self.prev_timestep(t)
        # 2. alpha_bar_t and alpha_bar_{t_prev}.
        ab = torch.tensor(self.alpha_bar(t), dtype=torch.float64)
        ab_prev = torch.tensor(self.alpha_bar(t_prev), dtype=torch.float64)
        # 3. Predicted x_0 (eq. 12, "predicted x_0").
        x0 = (x_t - (1.0 - ab).sqrt().to(x_t.dtype) * eps) / ab.sqrt().to(x_t.dtype)
        if clip_x0 is not None:
            x0 = clamp_x0(x0, clip_x0)
            eps = (x_t - ab.sqrt().to(x_t.dtype) * x0) / (1.0 - ab).sqrt().to(x_t.dtype)
        # 4. sigma_t (eq. 16); 0 for eta = 0.
        sigma = eta * ((1.0 - ab_prev) / (1.0 - ab) * (1.0 - ab / ab_prev)).clamp_min(0.0).sqrt()
        # 5. Direction pointing to x_t (eq. 12, second term).
        direction = (1.0 - ab_prev - sigma**2).clamp_min(0.0).sqrt().to(x_t.dtype) * eps
        # 6. x_{t_prev} = sqrt(alpha_bar_prev) x0_hat + direction + sigma_t z.
        out = ab_prev.sqrt().to(x_t.dtype) * x0 + direction
        if eta > 0.0:
            if noise is None:
                noise = torch.randn(x_t.shape, generator=generator, dtype=x_t.dtype, device=x_t.device)
            else:
                check_same_shape(noise=noise, x_t=x_t)
            out = out + sigma.to(x_t.dtype) * noise
        return out

    def invert(self, eps: torch.Tensor, t: int, x_prev: torch.Tensor) -> torch.Tensor:
        """One DDIM inversion step x_{t_prev} -> x_t (eq. 12 run backwards, eta = 0).

        ``t`` is the target timestep (one of ``timesteps``); ``x_prev`` lies at
        the level ``prev_timestep(t)`` (the data itself for the lowest t), and
        ``eps`` is the model's estimate there, usually eps_theta(x_prev, t):
        the usual approximation eps(x_t, t) ~ eps(x_prev, t), exact in the
        limit of many steps. Iterate over ``inversion_timesteps``.
        """
        check_same_shape(eps=eps, x_prev=x_prev)
        # 1. The level we start from.
        t_prev = self.prev_timestep(t)
        ab = torch.tensor(self.alpha_bar(t), dtype=torch.float64)
        ab_prev = torch.tensor(self.alpha_bar(t_prev), dtype=torch.float64)
        # 2. x0_hat from the lower level.
        x0 = (x_prev - (1.0 - ab_prev).sqrt().to(x_prev.dtype) * eps) / ab_prev.sqrt().to(x_prev.dtype)
        # 3. Re-noise deterministically to level t.
        return ab.sqrt().to(x_prev.dtype) * x0 + (1.0 - ab).sqrt().to(x_prev.dtype) * eps
