"""``paramcad.generate(spec)``: point clouds of a requested part from the shipped model.

One call: the request (``DesignSpec``, a parameter mapping, a design sentence,
or None for unconditional) becomes a ``Condition``; DDIM sampling with the
Formula 10 correction produces the 2,048-point base (paper: N = 2048,
200 steps, eta_c = 1e-3), which ``upsample.resample`` takes to 1,000-25,000
points on the surface; ``measure_cloud`` reports the six parameters of each
result beside the requested ones.

Clouds are in mm, in the model frame: the part's bounding-box centre at the
origin, the family's axes (the dataset's z up).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from paramcad.generate.checkpoint import Checkpoint, load_checkpoint
from paramcad.generate.conditioning import Condition
from paramcad.generate.sampling import SamplingError, sample
from paramcad.generate.schedulers import DDIMScheduler
from paramcad.generate.upsample import MAX_POINTS, MIN_POINTS, resample
from paramcad.spec.params import PARAMETER_NAMES

__all__ = ["Generation", "generate", "CLIP_X0", "CONDITION_T_MAX", "LENGTH_BOX_MARGIN", "PLANE_REFRESH",
           "STRONG_CORRECTION",
           "DEFAULT_CHECKPOINT",
           "load_default_model", "as_design_spec", "sampling_scheduler"]

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "weights" / "denoiser"
BASE_POINTS = 2048
CLIP_X0 = 3.0
"""x0_hat is clamped to +-3 model units (+-300 mm) at every DDIM step: every part
the bounds allow (length <= 500 mm) fits inside, and the few points whose
high-noise estimate lands metres away are pulled back (docs/generate.md)."""
CONDITION_T_MAX = 600
"""The network sees the condition only at timesteps t <= 600 and the null condition above
(ours; the paper conditions every step). On the shipped model the conditional x0_hat is
further from the part than the null one at t >= 850 (x0_hat RMS error 69 against 58 mm at
t = 850, 12 validation parts), and dropping it above 600 lowered every mean |g - c| but
curvature and symmetry at 200 DDIM steps (length 130 -> 105 mm, volume 322 -> 207 cm^3;
docs/generate.md, "A limited condition interval")."""
LENGTH_BOX_MARGIN = 1.05
"""Where the request gives the length L, x0_hat is clamped at every step to the cube
[-1.05 L / 2, 1.05 L / 2]^3 mm about the bounding-box centre (ours; ``sampling.x0_bound``):
the training frame centres each part's box with its length along an axis, and 1.05 holds
831 of the 840 training parts whole (98.9 %; max |coordinate| / (L / 2): 99th percentile
1.058, largest 1.12). The shipped model's clouds are otherwise too large and diffuse
(g length above c on 21 of 24 test parts, by about 100 mm on the three smallest); on 12
validation parts at 200 DDIM steps the box lowered the Chamfer distance to the part
23.2 -> 15.9 mm and |g - c| length 105 -> 10 mm, volume 207 -> 162 cm^3 (docs/generate.md,
"The length box")."""

PLANE_REFRESH: int | None = 10
"""Formula 10's g tracks its mirror plane from one reverse step to the next and searches it in
full every 10 steps (ours; ``sampling.sample``'s ``plane_refresh``, ``measure.cloud.TrackedMeasure``;
None: the search at every step, the paper's g). The search was 45 % of g's forward cost; on 12
validation parts at 200 DDIM steps (v5, eta_c = 1e-3) corrected sampling took 35.9 against 43.2 s
a cloud with the same mean |g - c| within the noise (length 11.79 / 11.79 mm, thickness 1.67 /
1.61 mm, symmetry 0.236 / 0.232, volume 146 / 147 cm^3, local thickness 2.01 / 2.13 mm, tracked /
searched; docs/generate.md, "Tracked mirror plane")."""

STRONG_CORRECTION: Mapping[str, Any] = MappingProxyType({
    "eta_correction": 0.1,
    "correction_weights": (1.0, 0.1, 1.0, 1.0, 1.0, 1.0),
})
"""A stronger Formula 10 than the paper's (ours; ``generate(..., **STRONG_CORRECTION)``, the CLI's
``--strong-correction``): eta_c = 0.1 with the curvature term weighted 0.1. With the paper's
normalisation (s = 100 mm for curvature) the curvature term dominates the gradient although
on generated clouds its residual is at the estimator's floor (0.014 mm^-1 on the test parts'
own clouds): at eta_c = 0.1 with equal weights the step follows it, curvature falls below
the floor and the walls thin (thickness 1.30 -> 1.60 mm). On 12 validation parts at 200
DDIM steps, against the paper's eta_c = 1e-3: thickness 1.30 -> 1.17 mm, local thickness
1.35 -> 0.93 mm, symmetry 0.250 -> 0.170, volume 151 -> 80 cm^3, curvature 0.011 -> 0.013
mm^-1, length 10.8 -> 11.2 mm (docs/generate.md, "Weighted correction"). Not the default:
the issue and the paper fix eta_c = 1e-3. It costs the same."""


@dataclass(frozen=True)
class Generation:
    """The result of ``generate``.

    points : (n, points, 3) float64, mm.
    spec : the request as a ``DesignSpec`` (None: unconditional).
    requested : (6,) raw values in PARAMETER_NAMES order, NaN where not given.
    measured : (n, 6) ``measure_cloud`` of each base cloud (2,048 points).
    l_cons : (n,) Formula 8 on the base clouds (given parameters), or None.
    seconds : wall time of the call.
    checkpoint : the model's folder.
    sampler : the sampling settings of the call (steps, seed, guidance, Formula 10,
        DDIM eta, clamp, condition interval, length box), enough to repeat it.
    """

    points: np.ndarray
    spec: Any
    requested: np.ndarray
    measured: np.ndarray
    l_cons: np.ndarray | None
    seconds: float
    checkpoint: str
    sampler: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def __getitem__(self, i: int) -> np.ndarray:
        return self.points[i]

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        return self.points if dtype is None else self.points.astype(dtype)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary: request, per-sample measured parameters and deviations."""

        def clean(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)

        samples = []
        for i in range(len(self)):
            m = {k: clean(v) for k, v in zip(PARAMETER_NAMES, self.measured[i])}
            dev = {k: clean(abs(self.measured[i, j] - self.requested[j]))
                   for j, k in enumerate(PARAMETER_NAMES) if np.isfinite(self.requested[j])}
            row: dict[str, Any] = {"index": i, "points": int(self.points.shape[1]), "measured": m, "deviation": dev}
            if self.l_cons is not None:
                row["l_cons"] = clean(self.l_cons[i])
            samples.append(row)
        return {
            "request": None if self.spec is None else self.spec.as_dict(),
            "requested": {k: clean(v) for k, v in zip(PARAMETER_NAMES, self.requested) if np.isfinite(v)},
            "samples": samples,
            "seconds": self.seconds,
            "checkpoint": self.checkpoint,
            "sampler": dict(self.sampler),
            "frame": "mm; bounding-box centre at the origin, family axes (z up)",
        }


def sampling_scheduler(ck: Checkpoint) -> DDIMScheduler:
    """A DDIM scheduler over the same noise schedule (T, betas) as the checkpoint's training scheduler."""
    keys = ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule")
    return DDIMScheduler(**{k: v for k, v in ck.scheduler.config.items() if k in keys})


@lru_cache(maxsize=4)
def _cached_checkpoint(path: str) -> Checkpoint:
    return load_checkpoint(path)


def load_default_model(path: str | Path | None = None) -> Checkpoint:
    """The shipped denoiser (``paramcad/weights/denoiser``) or the checkpoint folder ``path``; cached."""
    return _cached_checkpoint(str(Path(path) if path is not None else DEFAULT_CHECKPOINT))


def as_design_spec(spec: Any) -> Any:
    """DesignSpec | ParameterVector | mapping | text | None -> DesignSpec or None."""
    from paramcad.spec import DesignSpec, ParameterVector

    if spec is None or isinstance(spec, DesignSpec):
        return spec
    if isinstance(spec, str):
        return DesignSpec.parse(spec)
    if isinstance(spec, ParameterVector):
        return DesignSpec(spec.category, params=spec)
    if isinstance(spec, Mapping):
        d = dict(spec)
        return DesignSpec(d.pop("category", None), labels=d.pop("labels", ()), **d)
    raise SamplingError(f"spec must be a DesignSpec, ParameterVector, mapping, text or None, got {type(spec).__name__}")


def generate(
    spec: Any = None,
    n: int = 1,
    points: int = BASE_POINTS,
    steps: int = 200,
    seed: int = 0,
    guidance_scale: float = 1.0,
    correction: bool = True,
    eta_correction: float = 1e-3,
    correction_steps: int | None = None,
    checkpoint: str | Path | None = None,
    num_threads: int | None = None,
    clip_x0: float | None = CLIP_X0,
    correction_max_step: float | None = 0.005,
    ddim_eta: float = 0.0,
    condition_t_max: int | None = CONDITION_T_MAX,
    length_box: float | None = LENGTH_BOX_MARGIN,
    correction_weights: Sequence[float] | None = None,
    plane_refresh: int | None = PLANE_REFRESH,
) -> Generation:
    """Generate ``n`` point clouds (mm) of the part ``spec`` asks for.

    spec : DesignSpec, ParameterVector, {name: value, "category": ..., "labels": [...]},
        a design sentence (``DesignSpec.parse``), or None (unconditional).
    points : points per cloud, 1,000-25,000 (2,048 are sampled, then resampled).
    steps : DDIM steps (paper: 200). seed : the noise seed (same seed, same clouds).
    guidance_scale : classifier-free guidance weight (1: plain conditional).
    correction, eta_correction, correction_steps : Formula 10 (paper: every step,
        eta_c = 1e-3); ``correction_steps=k`` corrects only the last k steps.
    checkpoint : a checkpoint folder (default: the shipped model).
    clip_x0 : clamp of x0_hat in model units (``CLIP_X0``; None: no clamp).
    correction_max_step : Formula 10's trust region, model units per point and step
        (``sampling.sample``; 0.005 = 0.5 mm; None: plain Formula 10).
    ddim_eta : DDIM's stochasticity (0: the paper's deterministic DDIM; 1: DDPM-like
        fresh noise every step, which on the shipped models puts far fewer points
        outside the part, docs/generate.md "Known limits").
    condition_t_max : the condition reaches the network only at t <= this
        (``CONDITION_T_MAX``); None: at every step (the paper).
    length_box : where the spec gives the length L, x0_hat is held inside the cube of
        side ``length_box`` x L about the centre at every step (``LENGTH_BOX_MARGIN``;
        None: no box, the paper).
    correction_weights : (6,) weights of the six terms of Formula 10's L_cons
        (PARAMETER_NAMES order; None: all 1, the paper). ``STRONG_CORRECTION`` holds the
        measured stronger setting (eta_c and weights, docs/generate.md).
    plane_refresh : g's mirror plane is tracked between reverse steps and searched in full
        every this many (``PLANE_REFRESH``; None: every step, the paper).
    """
    t0 = time.time()
    for name, v, lo in (("n", n, 1), ("steps", steps, 1), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise SamplingError(f"{name} must be an int >= {lo}, got {v!r}")
    if isinstance(points, bool) or not isinstance(points, int) or not MIN_POINTS <= points <= MAX_POINTS:
        raise SamplingError(f"points must be an int in [{MIN_POINTS}, {MAX_POINTS}], got {points!r}")
    ds = as_design_spec(spec)
    ck = load_default_model(checkpoint)
    ddim = sampling_scheduler(ck)
    cond = None if ds is None else Condition.from_specs([ds]).repeat_interleave(n)
    from paramcad.measure.cloud import measure_cloud

    out = sample(ck.model, ddim, cond, n_points=BASE_POINTS, steps=steps, guidance_scale=guidance_scale,
                 eta_correction=eta_correction, correction=correction, correction_steps=correction_steps,
                 batch_size=None if cond is not None else n, generator=torch.Generator().manual_seed(seed),
                 measure_fn=measure_cloud, num_threads=num_threads, clip_x0=clip_x0,
                 correction_max_step=correction_max_step, eta=ddim_eta, condition_t_max=condition_t_max,
                 length_box=length_box, correction_weights=correction_weights, plane_refresh=plane_refresh)
    base = out.points_mm.detach()
    with torch.no_grad():
        measured = measure_cloud(base.double()).numpy()
    clouds = base.numpy().astype(np.float64)
    if points != BASE_POINTS:
        clouds = np.stack([resample(c, points, seed=seed + i) for i, c in enumerate(clouds)])
    requested = (ds.params.to_array() if ds is not None else np.full(len(PARAMETER_NAMES), np.nan))
    return Generation(
        points=clouds,
        spec=ds,
        requested=np.asarray(requested, dtype=np.float64),
        measured=measured,
        l_cons=None if out.l_cons is None else out.l_cons.detach().numpy(),
        seconds=time.time() - t0,
        checkpoint=str(ck.path),
        sampler={"steps": steps, "seed": seed, "guidance_scale": guidance_scale, "correction": correction,
                 "eta_correction": eta_correction, "correction_steps": correction_steps,
                 "correction_max_step": correction_max_step, "ddim_eta": ddim_eta, "clip_x0": clip_x0,
                 "condition_t_max": condition_t_max, "length_box": length_box,
                 "correction_weights": None if correction_weights is None else [float(w) for w in correction_weights],
                 "plane_refresh": plane_refresh},
    )
