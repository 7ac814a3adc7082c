"""Noise schedulers, one algorithm a file: DDPM (training, ancestral sampling) and DDIM."""

from paramcad.generate.schedulers._common import BETA_SCHEDULES, SchedulerError, clamp_x0
from paramcad.generate.schedulers.ddim import TIMESTEP_SPACINGS, DDIMScheduler
from paramcad.generate.schedulers.ddpm import DDPMScheduler

__all__ = ["BETA_SCHEDULES", "TIMESTEP_SPACINGS", "SchedulerError", "DDPMScheduler", "DDIMScheduler",
           "clamp_x0", "scheduler_from_dict"]

_CLASSES = {"DDPMScheduler": DDPMScheduler, "DDIMScheduler": DDIMScheduler}


def scheduler_from_dict(d: dict) -> "DDPMScheduler | DDIMScheduler":
    """Rebuild a scheduler from ``{"class": name, "config": {...}}`` (checkpoint form)."""
    if not isinstance(d, dict) or "class" not in d or "config" not in d:
        raise SchedulerError(f"scheduler entry must be {{'class': ..., 'config': {{...}}}}, got {d!r}")
    cls = _CLASSES.get(d["class"])
    if cls is None:
        raise SchedulerError(f"unknown scheduler class {d['class']!r}; expected one of {sorted(_CLASSES)}")
    return cls.from_config(d["config"])
