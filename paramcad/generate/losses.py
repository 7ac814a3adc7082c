"""The denoising training objective (the "standard DDPM noise prediction MSE" of Formula 9's text).

Paper section II.C.2: training combines the noise-prediction MSE with a Chamfer
term (weight 0.3) and the consistency loss (weight 0.5); those two need the
x0 estimate and the measurement and belong to the training loop
(``paramcad.generate.train``). This module gives the diffusion part and the
x0 estimate they are computed on.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from paramcad.errors import PointCloudError
from paramcad.generate.conditioning import Condition
from paramcad.generate.model import Denoiser
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler

__all__ = ["DenoisingLossOutput", "denoising_loss"]


@dataclass
class DenoisingLossOutput:
    """loss : scalar eps-MSE; t : (B,) timesteps; x0_hat : (B, N, 3) model-space estimate."""

    loss: torch.Tensor
    t: torch.Tensor
    x0_hat: torch.Tensor


def denoising_loss(
    model: Denoiser,
    scheduler: DDPMScheduler | DDIMScheduler,
    x0: torch.Tensor,
    cond: Condition | None = None,
    generator: torch.Generator | None = None,
    t: torch.Tensor | None = None,
    input_perturbation: float = 0.0,
) -> DenoisingLossOutput:
    """E_{t, eps} || eps - eps_theta(sqrt(ab_t) x0 + sqrt(1 - ab_t) eps, t, c) ||^2 (Ho et al. eq. 14).

    x0 : (B, N, 3) clean clouds in model space (mm / coord_scale_mm).
    cond : the (already dropped-out, see ``Condition.drop``) conditions.
    t : optional (B,) timesteps; default uniform over 0..T-1 from ``generator``.
    input_perturbation : gamma of DDPM-IP (Ning et al. 2023, "Input Perturbation
        Reduces Exposure Bias in Diffusion Models", eq. 9): the network sees
        x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) (eps + gamma xi), xi ~ N(0, I), and
        still predicts eps, so it learns to pull back x_t that lie a little off
        the training distribution, as the sampler's own x_t do. 0: plain DDPM.
    """
    if isinstance(input_perturbation, bool) or not isinstance(input_perturbation, (int, float)) or not (
            0 <= input_perturbation < float("inf")):
        raise PointCloudError(f"input_perturbation must be a finite number >= 0, got {input_perturbation!r}")
    if not isinstance(x0, torch.Tensor) or x0.ndim != 3 or x0.shape[-1] != 3:
        raise PointCloudError(f"x0 must be a (B, N, 3) tensor, got {getattr(x0, 'shape', type(x0).__name__)}")
    B = x0.shape[0]
    if t is None:
        t = torch.randint(0, scheduler.num_train_timesteps, (B,), generator=generator).to(x0.device)
    noise = torch.randn(x0.shape, generator=generator).to(x0.device, x0.dtype)
    if input_perturbation > 0:
        xi = torch.randn(x0.shape, generator=generator).to(x0.device, x0.dtype)
        x_t = scheduler.add_noise(x0, noise + input_perturbation * xi, t)
    else:
        x_t = scheduler.add_noise(x0, noise, t)
    eps = model(x_t, t, cond)
    loss = torch.mean((eps - noise) ** 2)
    return DenoisingLossOutput(loss=loss, t=t, x0_hat=scheduler.predict_x0(eps, t, x_t))
