"""Generate stage: conditional diffusion over point clouds (paper section II.A, II.C).

* ``schedulers``: ``DDPMScheduler`` (Formulas 1-2), ``DDIMScheduler`` (200-step
  deterministic sampling, inversion)
* ``conditioning``: ``Condition``, any subset of the six parameters + category + labels
* ``model``: ``Denoiser`` / ``DenoiserConfig``, a latent point network with the
  conditional attention of Formula 7
* ``sampling``: ``sample`` (DDIM + classifier-free guidance + Formula 10), ``ddim_invert``
* ``upsample``: 2,048 base points -> 1,000-25,000 on the surface
* ``checkpoint``: safetensors + JSON, loaded without pickle
* ``losses``: the noise-prediction objective

* ``generator``: ``generate(spec, n, points, steps, seed)``, the one-call API on
  the shipped model (``paramcad/weights/denoiser``)
* ``train``: ``TrainConfig`` / ``train`` (resumable, DDP under torchrun)

``import paramcad.generate`` imports torch. The module itself is callable:
``paramcad.generate(spec, ...)`` is ``paramcad.generate.generate(spec, ...)``.
"""

import sys
import types

from paramcad.generate.checkpoint import (Checkpoint, CheckpointError, load_checkpoint, read_checkpoint_config,
                                          save_checkpoint)
from paramcad.generate.conditioning import NO_CATEGORY, Condition, denormalise_params, normalise_params
from paramcad.generate.losses import DenoisingLossOutput, denoising_loss
from paramcad.generate.model import Denoiser, DenoiserConfig, count_parameters
from paramcad.generate.sampling import (SampleOutput, SamplingError, consistency_loss, ddim_invert, guided_eps,
                                        sample)
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler, SchedulerError, scheduler_from_dict
from paramcad.generate.upsample import densify, farthest_point_sample, resample, sample_dense
from paramcad.generate.generator import DEFAULT_CHECKPOINT, Generation, generate, load_default_model

__all__ = [
    "DEFAULT_CHECKPOINT",
    "Generation",
    "generate",
    "load_default_model",
    "Checkpoint",
    "CheckpointError",
    "Condition",
    "DDIMScheduler",
    "DDPMScheduler",
    "Denoiser",
    "DenoiserConfig",
    "DenoisingLossOutput",
    "NO_CATEGORY",
    "SampleOutput",
    "SamplingError",
    "SchedulerError",
    "consistency_loss",
    "count_parameters",
    "ddim_invert",
    "denoising_loss",
    "densify",
    "denormalise_params",
    "farthest_point_sample",
    "guided_eps",
    "load_checkpoint",
    "normalise_params",
    "read_checkpoint_config",
    "resample",
    "sample",
    "sample_dense",
    "save_checkpoint",
    "scheduler_from_dict",
]


class _CallableModule(types.ModuleType):
    """``paramcad.generate`` is both this subpackage and the function ``generate``."""

    def __call__(self, *args, **kwargs) -> Generation:
        return generate(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
