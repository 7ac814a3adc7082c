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

__all__ = ["DenoisingLossOutput", "denoising_loss", "loss_weights", "LOSS_WEIGHTINGS"]

LOSS_WEIGHTINGS = ("eps", "v")
"""``"eps"``: the plain noise-prediction MSE (Ho et al. 2020, eq. 14; the paper).
``"v"``: the same MSE weighted by ``1 / alpha_bar_t`` (= ``1 + 1 / SNR_t``), which is the
MSE of the velocity ``v = sqrt(ab) eps - sqrt(1 - ab) x0`` of Salimans & Ho 2022
("Progressive distillation", sec. 4) written for an eps-network:
``v_hat - v = (eps_hat - eps) / sqrt(ab)``. It keeps the weight that x0 errors have
at high noise, where the plain MSE hardly sees them. Measured and not shipped
(docs/generate.md, "A limited condition interval")."""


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
    weighting: str = "eps",
    max_weight: float = 1000.0,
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
    weighting, max_weight : per-timestep weights of the MSE (:data:`LOSS_WEIGHTINGS`,
        :func:`loss_weights`); "eps" (default) is the plain mean.
    """
    if isinstance(input_perturbation, bool) or not isinstance(input_perturbation, (int, float)) or not (
            0 <= input_perturbation < float("inf")):
        raise PointCloudError(f"input_perturbation must be a finite number >= 0, got {input_perturbation!r}")
    if weighting not in LOSS_WEIGHTINGS:
        raise PointCloudError(f"weighting must be one of {LOSS_WEIGHTINGS}, got {weighting!r}")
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
    err = ((eps - noise) ** 2).mean(dim=(1, 2))
    if weighting == "eps":
        loss = err.mean()
    else:
        w = loss_weights(scheduler, weighting, max_weight).to(x0.device, err.dtype)
        loss = (w[t] * err).mean()
    return DenoisingLossOutput(loss=loss, t=t, x0_hat=scheduler.predict_x0(eps, t, x_t))


def loss_weights(scheduler: DDPMScheduler | DDIMScheduler, weighting: str = "v",
                 max_weight: float = 1000.0) -> torch.Tensor:
    """(T,) float64 weights of the eps-MSE per timestep, mean 1 over t = 0..T-1.

    "eps": all 1. "v": ``min(1 / alpha_bar_t, max_weight)``, divided by its mean so that
    a uniform draw of t keeps the loss on the plain MSE's scale (the learning rate and
    the gradient clip mean the same). ``max_weight`` caps the last timesteps, where
    ``1 / alpha_bar`` reaches ~2e4 (T = 1000, linear beta 1e-4 -> 0.02).
    """
    if weighting not in LOSS_WEIGHTINGS:
        raise PointCloudError(f"weighting must be one of {LOSS_WEIGHTINGS}, got {weighting!r}")
    if isinstance(max_weight, bool) or not isinstance(max_weight, (int, float)) or not 1.0 <= max_weight < float("inf"):
        raise PointCloudError(f"max_weight must be a finite number >= 1, got {max_weight!r}")
    ab = scheduler.alphas_cumprod.to(torch.float64)
    if weighting == "eps":
        return torch.ones_like(ab)
    w = torch.clamp(1.0 / ab, max=float(max_weight))
    return w / w.mean()
