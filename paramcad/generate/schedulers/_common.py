"""What the DDPM and DDIM schedulers share: the beta table and argument checks.

Index convention (same as diffusers): a timestep is an integer index
``t in {0, ..., T-1}``; index ``t`` is the paper's step ``t + 1`` (paper
section II.A.1 counts ``t in {1, ..., T}``). ``alphas_cumprod[t]`` is
``prod_{s<=t} (1 - beta_s)``, written alpha_bar_t below; the paper writes the
same product as alpha_t in Formula 2.

Tables are kept in float64; coefficients are cast to the sample's dtype when
applied, so float32 samples see correctly rounded coefficients.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from paramcad.errors import ParamCadError

__all__ = ["SchedulerError", "make_betas", "BETA_SCHEDULES", "check_timestep", "coef", "check_same_shape",
           "clamp_x0"]

BETA_SCHEDULES: tuple[str, ...] = ("linear", "scaled_linear", "cosine")


class SchedulerError(ParamCadError, ValueError):
    """A scheduler configuration or call argument that cannot be valid."""


def make_betas(num_train_timesteps: int, beta_start: float, beta_end: float, beta_schedule: str) -> torch.Tensor:
    """(T,) float64 betas.

    ``linear``: paper section II.A.1, beta rises linearly from ``beta_start``
    (1e-4) to ``beta_end`` (0.02) over T = 1000 steps (Ho et al. 2020).
    ``scaled_linear``: linear in sqrt(beta). ``cosine``: Nichol & Dhariwal
    2021, eq. 17, betas clipped at 0.999 (``beta_start``/``beta_end`` unused).
    """
    if isinstance(num_train_timesteps, bool) or not isinstance(num_train_timesteps, int):
        raise SchedulerError(f"num_train_timesteps must be an int, got {type(num_train_timesteps).__name__}")
    if num_train_timesteps < 2:
        raise SchedulerError(f"num_train_timesteps must be >= 2, got {num_train_timesteps}")
    if beta_schedule not in BETA_SCHEDULES:
        raise SchedulerError(f"unknown beta_schedule {beta_schedule!r}; expected one of {BETA_SCHEDULES}")
    T = num_train_timesteps
    if beta_schedule == "cosine":
        s = 0.008
        f = [math.cos((i / T + s) / (1 + s) * math.pi / 2) ** 2 for i in range(T + 1)]
        return torch.tensor([min(1 - f[i + 1] / f[i], 0.999) for i in range(T)], dtype=torch.float64)
    for name, v in (("beta_start", beta_start), ("beta_end", beta_end)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v < 1.0):
            raise SchedulerError(f"{name} must be a number in (0, 1), got {v!r}")
    if beta_end < beta_start:
        raise SchedulerError(f"beta_end ({beta_end}) must be >= beta_start ({beta_start})")
    if beta_schedule == "linear":
        return torch.linspace(beta_start, beta_end, T, dtype=torch.float64)
    return torch.linspace(beta_start**0.5, beta_end**0.5, T, dtype=torch.float64) ** 2


def check_timestep(t: Any, num_train_timesteps: int, allow_tensor: bool = True) -> torch.Tensor:
    """Validate ``t`` (int or integer tensor of shape () or (B,)); return a long tensor."""
    if isinstance(t, bool):
        raise SchedulerError("timestep must be an integer, got bool")
    if isinstance(t, int):
        tt = torch.tensor(t, dtype=torch.long)
    elif isinstance(t, torch.Tensor):
        if not allow_tensor and t.ndim != 0:
            raise SchedulerError(f"timestep must be a scalar here, got shape {tuple(t.shape)}")
        if t.dtype.is_floating_point or t.dtype == torch.bool or t.is_complex():
            raise SchedulerError(f"timestep tensor must have an integer dtype, got {t.dtype}")
        if t.ndim > 1:
            raise SchedulerError(f"timestep tensor must have shape () or (B,), got {tuple(t.shape)}")
        tt = t.to(torch.long)
    else:
        raise SchedulerError(f"timestep must be an int or an integer tensor, got {type(t).__name__}")
    if tt.numel() and (int(tt.min()) < 0 or int(tt.max()) >= num_train_timesteps):
        raise SchedulerError(
            f"timestep out of range [0, {num_train_timesteps - 1}]: got min {int(tt.min())}, max {int(tt.max())}"
        )
    return tt


def coef(table: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``table[t]`` broadcast against ``like`` (B, ...): shape (B, 1, ..., 1) or ()."""
    v = table[t.cpu()].to(dtype=like.dtype, device=like.device)
    if v.ndim == 0:
        return v
    if like.ndim == 0 or v.shape[0] != like.shape[0]:
        raise SchedulerError(
            f"timestep batch of size {v.shape[0]} does not match sample batch of shape {tuple(like.shape)}"
        )
    return v.reshape(v.shape[0], *([1] * (like.ndim - 1)))


def check_same_shape(**tensors: torch.Tensor) -> None:
    """All tensors floating point and of one shape; the error names each."""
    shapes = {}
    for name, x in tensors.items():
        if not isinstance(x, torch.Tensor):
            raise SchedulerError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if not x.dtype.is_floating_point:
            raise SchedulerError(f"{name} must be floating point, got {x.dtype}")
        shapes[name] = tuple(x.shape)
    if len(set(shapes.values())) > 1:
        raise SchedulerError("shape mismatch: " + ", ".join(f"{k} {v}" for k, v in shapes.items()))


def clamp_x0(x0: torch.Tensor, bound: float | torch.Tensor) -> torch.Tensor:
    """x0 clamped to [-bound, bound] per coordinate (diffusers' ``clip_sample``).

    bound : a positive number, or a tensor of positive entries (``inf``: no clip)
        broadcastable to x0, e.g. (B, 1, 1) for one bound per sample.
    """
    if isinstance(bound, torch.Tensor):
        if bound.is_complex() or not bool((bound > 0).all()) or bool(torch.isnan(bound).any()):
            raise SchedulerError("clip_x0 tensor entries must be positive (inf: no clip)")
        try:
            torch.broadcast_shapes(bound.shape, x0.shape)
        except RuntimeError:
            raise SchedulerError(f"clip_x0 of shape {tuple(bound.shape)} does not broadcast to "
                                 f"{tuple(x0.shape)}") from None
        b = bound.to(device=x0.device, dtype=x0.dtype)
        return torch.minimum(torch.maximum(x0, -b), b)
    if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not bound > 0:
        raise SchedulerError(f"clip_x0 must be a positive number, a tensor of them, or None, got {bound!r}")
    return x0.clamp(-bound, bound)


class ClosedForms:
    """The closed forms that DDPM and DDIM share (Formula 1 and its inverse).

    Needs ``num_train_timesteps``, ``_sqrt_ab`` = sqrt(alpha_bar) and
    ``_sqrt_1m_ab`` = sqrt(1 - alpha_bar) on the scheduler.
    """

    num_train_timesteps: int
    _sqrt_ab: torch.Tensor
    _sqrt_1m_ab: torch.Tensor

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
        """Sample q(x_t | x_0) (Formula 1, closed form).

        x0, noise : (B, ...) float; t : int or (B,) long.
        x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) noise.
        """
        check_same_shape(x0=x0, noise=noise)
        tt = check_timestep(t, self.num_train_timesteps)
        return coef(self._sqrt_ab, tt, x0) * x0 + coef(self._sqrt_1m_ab, tt, x0) * noise

    def predict_x0(self, eps: torch.Tensor, t: int | torch.Tensor, x_t: torch.Tensor) -> torch.Tensor:
        """x0_hat = (x_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t) (inverse of ``add_noise``; DDIM eq. 12, first term)."""
        check_same_shape(eps=eps, x_t=x_t)
        tt = check_timestep(t, self.num_train_timesteps)
        return (x_t - coef(self._sqrt_1m_ab, tt, x_t) * eps) / coef(self._sqrt_ab, tt, x_t)
