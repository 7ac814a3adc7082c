"""Conditional DDIM sampling with classifier-free guidance and the Formula 10 correction.

Paper section II.A.2 (DDIM, 200 steps, sigma_t = 0) and II.C.2 (Formulas 8
and 10). One reverse step, t -> t_prev:

1. eps = eps_u + w (eps_c - eps_u)   (classifier-free guidance; w = 1 skips eps_u)
2. x0_hat = (x_t - sqrt(1 - ab_t) eps) / sqrt(ab_t)          (DDIM eq. 12)
   x_{t-1} = sqrt(ab_prev) x0_hat + sqrt(1 - ab_prev) eps
3. Formula 10: x'_{t-1} = x_{t-1} - eta_c grad_{x_{t-1}} L_cons(x0_hat(x_{t-1})),
   L_cons = sum over the GIVEN parameters k of ((g_k(x0_hat) - c_k) s_k)^2
   (Formula 8, s = NORMALISATION, g = the differentiable measurement, in mm).

The gradient of step 3 needs d x0_hat / d x_{t-1}. Two ways are offered
(``correction_grad``):

* ``"x0"`` (default, no extra network call): grad_{x_{t-1}} L =
  sqrt(ab_prev) grad_{x0} L at the x0_hat of step 2, i.e. the Jacobian is
  taken as sqrt(ab_prev) I. That is the exact posterior-mean Jacobian for
  data ~ N(mu, I) and tends to the exact one (I) as t -> 0; it never
  amplifies the correction at high noise the way treating eps as frozen
  (Jacobian 1 / sqrt(ab_prev)) would. Each step thus moves x_{t-1} by
  eta_c * sqrt(ab_prev) * grad_{x0} L.
* ``"model"``: autograd through the denoiser, x0_hat(x_{t-1}) =
  predict_x0(eps_theta(x_{t-1}, t_prev), t_prev, x_{t-1}); about 3x the cost.

Non-finite gradients (a measurement undefined on a very noisy estimate) are
set to zero for that step rather than poisoning the sample.

Coordinates: the model works in model space, x_model = x_mm / coord_scale_mm
(``model.config.coord_scale_mm``, one global scale saved in the checkpoint);
``g`` is applied to x0_hat * coord_scale_mm, and samples are returned in mm.
With the paper's eta_c = 1e-3 and this normalisation the correction is small
(a length 50 mm off gives dL/dlength = 4e-4 per mm, so the extreme points
move at most ~4e-3 mm a step); pass a
larger ``eta_correction`` to strengthen it and ``correction=False`` to
measure its effect (``SampleOutput.l_cons``, ``l_cons_trace``). Too large a
step overshoots and diverges (plain gradient descent on a quadratic); on the
toy test, eta = 0.1 converged and eta = 10 diverged.

Term weights (``correction_weights``, ours): L_cons = sum_k (w_k (g_k - c_k) s_k)^2, w = 1
by default (Formula 8). With s = NORMALISATION the curvature term (s = 100 mm) dominates the
gradient while its residual on generated clouds is at the estimator's floor; the measured
weighting of ``generator.STRONG_CORRECTION`` lowers it (docs/generate.md, "Weighted correction").

Length box (``length_box``, ours; on in ``generate``): where the request gives the
length L, x0_hat is clamped at every step to the cube [-m L / 2, m L / 2]^3 (mm), m the
margin, and eps re-derived from it, the same operation as ``clip_x0`` with a bound per
sample. The training frame centres every part's bounding box at the origin with its
length along an axis, so a part of length L lies in that cube (m = 1.05 holds 831 of
the 840 training parts whole; the rest stick out by at most 12 %): the clamp projects the
estimate onto shapes of the requested size, a hard form of the constraint Formula 10
steers towards (projected sampling, Christopher et al. 2024). docs/generate.md has the
measured effect.

Cost: ``measure_cloud`` takes ~0.1-0.2 s forward + 0.05 s backward at 2,048
points on one thread, ~10x the network; ``correction_steps=k`` corrects only
the last k steps, where x0_hat is sharp enough for the measurement to mean
something. The default g (``measure_cloud``) computes only the terms L_cons uses
(given somewhere in the batch, weight > 0; ``measure_cloud``'s ``which``), with the
mirror plane tracked between steps where ``plane_refresh`` is set
(``measure.cloud.TrackedMeasure``): length alone costs ~0.03 s a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch

from paramcad.errors import ParamCadError
from paramcad.generate.conditioning import Condition, denormalise_params
from paramcad.generate.schedulers import DDIMScheduler, clamp_x0
from paramcad.spec.params import PARAMETER_NAMES, normalisation_vector

__all__ = [
    "SamplingError",
    "SampleOutput",
    "MeasureFn",
    "sample",
    "ddim_invert",
    "guided_eps",
    "consistency_loss",
    "check_correction_weights",
    "default_measure_fn",
    "x0_bound",
    "CORRECTION_GRADS",
    "EpsModel",
]

MeasureFn = Callable[[torch.Tensor], torch.Tensor]
"""(B, N, 3) points in mm -> (B, 6) parameters in PARAMETER_NAMES order, raw units, differentiable."""

CORRECTION_GRADS: tuple[str, ...] = ("x0", "model")


class SamplingError(ParamCadError, ValueError):
    """Bad sampling arguments, or a measurement that is unavailable or malformed."""


@dataclass
class SampleOutput:
    """points_mm : (B, N, 3) float32, mm.
    l_cons : (B,) Formula 8 on the returned points (given parameters only), or
        None when no parameter is given or no measurement is available.
    l_cons_trace : (k, B) L_cons of the estimate x0_hat at reverse steps, before
        that step's correction: every step with ``return_trace``, else the k
        corrected steps; None when nothing was measured.
    """

    points_mm: torch.Tensor
    l_cons: torch.Tensor | None = None
    l_cons_trace: torch.Tensor | None = None


def default_measure_fn() -> MeasureFn:
    """``paramcad.measure.cloud.measure_cloud``, imported on first use."""
    try:
        from paramcad.measure.cloud import measure_cloud  # type: ignore[import-not-found]
    except ImportError as e:
        raise SamplingError(
            "the differentiable measurement paramcad.measure.cloud.measure_cloud is not available "
            f"({e}); pass measure_fn=... or correction=False"
        ) from e
    return measure_cloud


def consistency_loss(points_mm: torch.Tensor, cond: Condition, measure_fn: MeasureFn,
                     weights: torch.Tensor | None = None) -> torch.Tensor:
    """Formula 8 per sample: sum_k mask_k (w_k (g_k(X) - c_k) * s_k)^2 -> (B,).

    points_mm : (B, N, 3) mm; ``cond.params`` already holds c_k * s_k.
    weights : optional (6,) w_k >= 0 on the normalised residuals (None: all 1, the paper).
    Terms where the measurement is non-finite are left out; clouds with
    non-finite coordinates (a diverged early estimate) are not measured and
    get NaN, so they carry no gradient.
    """
    B = points_mm.shape[0]
    finite = torch.isfinite(points_mm).flatten(1).all(dim=1)
    if not bool(finite.all()):
        out = torch.full((B,), float("nan"), dtype=points_mm.dtype, device=points_mm.device)
        if bool(finite.any()):
            out = out.index_put((finite.nonzero().flatten(),),
                                consistency_loss(points_mm[finite], cond[finite], measure_fn, weights))
        return out
    g = measure_fn(points_mm)
    if not isinstance(g, torch.Tensor) or g.shape != (B, 6):
        shape = tuple(g.shape) if isinstance(g, torch.Tensor) else type(g).__name__
        raise SamplingError(f"measure_fn must return a (B, 6) = ({B}, 6) tensor, got {shape}")
    s = torch.as_tensor(normalisation_vector(), dtype=g.dtype, device=g.device)
    diff = g * s - cond.params.to(g.dtype)
    keep = cond.param_mask & torch.isfinite(diff)
    diff = torch.where(keep, diff, torch.zeros_like(diff))
    if weights is not None:
        diff = diff * weights.to(dtype=diff.dtype, device=diff.device)
    return (diff**2).sum(dim=-1)


def check_correction_weights(weights: Sequence[float] | None) -> torch.Tensor | None:
    """``correction_weights`` as a (6,) float64 tensor (None stays None); SamplingError if
    it is not six finite numbers >= 0, or all of them 0."""
    if weights is None:
        return None
    if isinstance(weights, (str, bytes)):  # "111111" would read as six ones
        raise SamplingError(f"correction_weights must be 6 numbers (PARAMETER_NAMES order), got {weights!r}")
    try:
        w = torch.as_tensor([float(v) for v in weights], dtype=torch.float64)
    except (TypeError, ValueError) as e:
        raise SamplingError(f"correction_weights must be 6 numbers (PARAMETER_NAMES order), got {weights!r}") from e
    if w.shape != (6,) or not bool(torch.isfinite(w).all()) or bool((w < 0).any()) or not bool((w > 0).any()):
        raise SamplingError("correction_weights must be 6 finite numbers >= 0, not all 0 "
                            f"(PARAMETER_NAMES order), got {weights!r}")
    return w


def guided_eps(
    model: "EpsModel", x: torch.Tensor, t: int, cond: Condition | None, guidance_scale: float
) -> torch.Tensor:
    """eps_u + w (eps_c - eps_u) (Ho & Salimans 2022); one batched call; w = 1 gives eps_c."""
    if cond is None or guidance_scale == 1.0:
        return model(x, t, cond)
    both = model(torch.cat([x, x], dim=0), t, Condition.cat([cond, cond.null_like()]))
    eps_c, eps_u = both.chunk(2, dim=0)
    return eps_u + guidance_scale * (eps_c - eps_u)


EpsModel = Callable[..., torch.Tensor]
"""eps_theta(x_t (B, N, 3), t: int, cond: Condition | None) -> (B, N, 3); a ``Denoiser`` or any callable."""


def _check_common(model: EpsModel, scheduler: DDIMScheduler, cond: Condition | None, guidance_scale: float) -> None:
    if not callable(model):
        raise SamplingError(f"model must be a Denoiser or a callable eps model, got {type(model).__name__}")
    if not isinstance(scheduler, DDIMScheduler):
        raise SamplingError(f"scheduler must be a DDIMScheduler, got {type(scheduler).__name__}")
    cfg = getattr(model, "config", None)
    T = getattr(cfg, "num_train_timesteps", None)
    if T is not None and scheduler.num_train_timesteps != T:
        raise SamplingError(f"scheduler has {scheduler.num_train_timesteps} train timesteps, the model {T}")
    if cond is not None and not isinstance(cond, Condition):
        raise SamplingError(f"cond must be a Condition or None, got {type(cond).__name__}")
    if isinstance(guidance_scale, bool) or not isinstance(guidance_scale, (int, float)) or guidance_scale < 0:
        raise SamplingError(f"guidance_scale must be a number >= 0, got {guidance_scale!r}")


def _device(model: EpsModel) -> torch.device:
    if isinstance(model, torch.nn.Module):
        for p in model.parameters():
            return p.device
    return torch.device("cpu")


def _coord_scale(model: EpsModel, coord_scale_mm: float | None) -> float:
    if coord_scale_mm is None:
        coord_scale_mm = getattr(getattr(model, "config", None), "coord_scale_mm", None)
    if coord_scale_mm is None:
        raise SamplingError("coord_scale_mm is needed for a model without config.coord_scale_mm")
    if isinstance(coord_scale_mm, bool) or not isinstance(coord_scale_mm, (int, float)) or not coord_scale_mm > 0:
        raise SamplingError(f"coord_scale_mm must be a positive number, got {coord_scale_mm!r}")
    return float(coord_scale_mm)


class _EvalMode:
    """Put an nn.Module in eval mode for the block; restore its mode after."""

    def __init__(self, model: EpsModel) -> None:
        self.model = model if isinstance(model, torch.nn.Module) else None
        self.was_training = False

    def __enter__(self) -> None:
        if self.model is not None:
            self.was_training = self.model.training
            self.model.eval()

    def __exit__(self, *exc: object) -> None:
        if self.model is not None:
            self.model.train(self.was_training)


def sample(
    model: EpsModel,
    scheduler: DDIMScheduler,
    cond: Condition | None = None,
    n_points: int = 2048,
    steps: int = 200,
    guidance_scale: float = 1.0,
    eta_correction: float = 1e-3,
    correction: bool = True,
    generator: torch.Generator | None = None,
    measure_fn: MeasureFn | None = None,
    correction_grad: str = "x0",
    batch_size: int | None = None,
    x_T: torch.Tensor | None = None,
    eta: float = 0.0,
    return_trace: bool = False,
    coord_scale_mm: float | None = None,
    correction_steps: int | None = None,
    num_threads: int | None = None,
    clip_x0: float | None = None,
    correction_max_step: float | None = 0.005,
    condition_t_max: int | None = None,
    length_box: float | None = None,
    correction_weights: Sequence[float] | None = None,
    plane_refresh: int | None = None,
) -> SampleOutput:
    """Generate point clouds for ``cond`` (B requests) by DDIM with guidance and Formula 10.

    n_points : points per cloud (the paper's N = 2048).
    steps : DDIM steps (paper: 200). eta : DDIM's own noise (paper: 0).
    guidance_scale : classifier-free guidance weight w; 1 = plain conditional
        (one network call a step), > 1 doubles the cost.
    eta_correction : Formula 10's step size (paper: 1e-3), in model units.
    correction : apply Formula 10 (needs a given parameter; skipped otherwise).
    measure_fn : g(.), (B, N, 3) mm -> (B, 6); default ``measure_cloud``.
    correction_grad : "x0" or "model" (see the module docstring).
    batch_size : number of clouds when ``cond`` is None (default 1).
    x_T : optional (B, N, 3) start noise in model space (e.g. from ``ddim_invert``).
    coord_scale_mm : mm per model unit; default ``model.config.coord_scale_mm``.
    return_trace : also record L_cons(x0_hat) at every step without correcting.
    correction_steps : apply Formula 10 only at the last k reverse steps (None:
        every step, the paper). ``measure_cloud`` costs ~0.2 s forward + 0.03 s
        backward at 2,048 points on one thread, so every-step correction costs
        ~46 s for 200 steps against ~2.5 s for the network.
    correction_max_step : trust region of Formula 10: no point moves more than
        this (model units; 0.005 = 0.5 mm at 100 mm a unit) in one correction.
        The gradient of g is up to ~500 per point on noisy estimates (curvature
        and thickness of a rough cloud), so the plain step with eta = 1e-3 moved
        some points 50 mm and diverged; where the step is small it is Formula 10
        unchanged. None: no cap.
    clip_x0 : clamp x0_hat to [-clip_x0, clip_x0] model units at every step
        (``DDIMScheduler.step``); None (default) does not clip.
    condition_t_max : the network sees ``cond`` only at timesteps t <= condition_t_max and
        the null condition above (a limited interval, as Kynkaenniemi et al. 2024 do for
        guidance); None: at every step (the paper). Formula 10 still uses ``cond`` at
        every step. ``generate`` passes ``CONDITION_T_MAX`` (docs/generate.md).
    length_box : margin m of the length box (module docstring): where ``cond`` gives the
        length L, x0_hat is clamped to [-m L / 2, m L / 2] mm per coordinate at every step
        (with ``clip_x0``, the tighter bound holds). None (default): no box. ``generate``
        passes ``LENGTH_BOX_MARGIN``.
    correction_weights : (6,) weights w_k >= 0 of the normalised residuals in Formula 10's
        L_cons, PARAMETER_NAMES order (``consistency_loss``); None: all 1 (Formula 8, the
        paper). ``l_cons`` of the result stays the unweighted Formula 8.
    plane_refresh : g's mirror plane is tracked from one reverse step to the next and searched
        in full every ``plane_refresh`` steps (``measure.cloud.TrackedMeasure``; ours, for speed);
        None: the full search at every step (the paper's g). Only for the default g
        (``measure_fn`` None or ``measure_cloud``); ``l_cons`` of the result is always the full g.
    num_threads : torch CPU threads for this call (restored after); None keeps
        the current setting (on a loaded 2-core machine 1 was often faster than 2).
    ``l_cons`` of the result is computed when a measurement was used (correction
    or trace) or ``measure_fn`` was given.
    """
    if num_threads is not None:
        if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
            raise SamplingError(f"num_threads must be None or a positive int, got {num_threads!r}")
        before = torch.get_num_threads()
        torch.set_num_threads(num_threads)
        try:
            return sample(model, scheduler, cond, n_points, steps, guidance_scale, eta_correction, correction,
                          generator, measure_fn, correction_grad, batch_size, x_T, eta, return_trace,
                          coord_scale_mm, correction_steps, None, clip_x0, correction_max_step, condition_t_max,
                          length_box, correction_weights, plane_refresh)
        finally:
            torch.set_num_threads(before)
    _check_common(model, scheduler, cond, guidance_scale)
    if correction_grad not in CORRECTION_GRADS:
        raise SamplingError(f"correction_grad must be one of {CORRECTION_GRADS}, got {correction_grad!r}")
    if isinstance(eta_correction, bool) or not isinstance(eta_correction, (int, float)) or eta_correction < 0:
        raise SamplingError(f"eta_correction must be a number >= 0, got {eta_correction!r}")
    if correction_max_step is not None and (isinstance(correction_max_step, bool) or not isinstance(
            correction_max_step, (int, float)) or not correction_max_step > 0):
        raise SamplingError(f"correction_max_step must be a positive number or None, got {correction_max_step!r}")
    weights = check_correction_weights(correction_weights)
    if plane_refresh is not None and (isinstance(plane_refresh, bool) or not isinstance(plane_refresh, int)
                                      or plane_refresh < 1):
        raise SamplingError(f"plane_refresh must be None or an int >= 1, got {plane_refresh!r}")
    B = cond.batch_size if cond is not None else (1 if batch_size is None else batch_size)
    if cond is not None and batch_size is not None and batch_size != B:
        raise SamplingError(f"batch_size {batch_size} does not match the condition batch {B}")
    if isinstance(n_points, bool) or not isinstance(n_points, int) or n_points < 1:
        raise SamplingError(f"n_points must be a positive int, got {n_points!r}")
    if correction_steps is not None and (isinstance(correction_steps, bool) or not isinstance(correction_steps, int)
                                         or correction_steps < 0):
        raise SamplingError(f"correction_steps must be None or an int >= 0, got {correction_steps!r}")
    if condition_t_max is not None and (isinstance(condition_t_max, bool) or not isinstance(condition_t_max, int)
                                        or condition_t_max < 0):
        raise SamplingError(f"condition_t_max must be None or an int >= 0, got {condition_t_max!r}")
    device = _device(model)
    scale = _coord_scale(model, coord_scale_mm)
    bound = x0_bound(cond, scale, clip_x0, length_box)
    if isinstance(bound, torch.Tensor):
        bound = bound.to(device)
    if x_T is None:
        x = torch.randn(B, n_points, 3, generator=generator).to(device)
    else:
        if x_T.shape != (B, n_points, 3):
            raise SamplingError(f"x_T must have shape ({B}, {n_points}, 3), got {tuple(x_T.shape)}")
        x = x_T.to(device=device, dtype=torch.float32).clone()
    if cond is not None:
        cond = cond.to(device)

    has_params = cond is not None and bool(cond.param_mask.any())
    do_correct = correction and has_params and eta_correction > 0
    mfn: MeasureFn | None = measure_fn
    if mfn is None and has_params and (do_correct or return_trace):
        mfn = default_measure_fn()
    want_trace = has_params and mfn is not None and (do_correct or return_trace)
    step_fn = mfn  # g inside the loop
    if want_trace:
        from paramcad.measure.cloud import TrackedMeasure, measure_cloud  # type: ignore[import-not-found]

        if plane_refresh is not None and mfn is not measure_cloud:
            raise SamplingError("plane_refresh tracks the mirror plane of the default g (measure_cloud); "
                                "it does not apply to a custom measure_fn")
        if mfn is measure_cloud:
            # the default g computes only the terms L_cons uses: those given (and weighted) somewhere in the batch
            assert cond is not None
            given = cond.param_mask.any(dim=0)
            used = given if weights is None else given & (weights > 0).to(given.device)
            if not bool(used.any()):  # every given term weighted 0: L_cons is 0 either way
                used = given
            step_fn = TrackedMeasure(refresh=1 if plane_refresh is None else plane_refresh,
                                     which=[n for n, u in zip(PARAMETER_NAMES, used.tolist()) if u])

    scheduler.set_timesteps(steps)
    n_steps = len(scheduler.timesteps)
    first_corrected = 0 if correction_steps is None else max(n_steps - correction_steps, 0)
    trace: list[torch.Tensor] = []

    def net_cond(t: int) -> Condition | None:
        """The condition the network sees at timestep t (``condition_t_max``; None: the null one)."""
        return cond if condition_t_max is None or t <= condition_t_max else None

    with _EvalMode(model):
        for i, t in enumerate(int(v) for v in scheduler.timesteps):
            t_prev = scheduler.prev_timestep(t)
            # 1. Guided noise estimate.
            with torch.no_grad():
                eps = guided_eps(model, x, t, net_cond(t), guidance_scale)
                # 2. DDIM step (eq. 12, eta = 0 by default).
                x0_hat = scheduler.predict_x0(eps, t, x)
                if bound is not None:
                    x0_hat = clamp_x0(x0_hat, bound)
                x_prev = scheduler.step(eps, t, x, eta=eta, generator=generator, clip_x0=bound)
            if not want_trace:
                x = x_prev
                continue
            assert cond is not None and step_fn is not None
            # 3. Formula 10.
            if not do_correct or i < first_corrected:
                if return_trace:
                    with torch.no_grad():
                        trace.append(consistency_loss(x0_hat * scale, cond, step_fn, weights).detach())
                x = x_prev
                continue
            if correction_grad == "x0":
                x0 = x0_hat.detach().requires_grad_(True)
                loss = consistency_loss(x0 * scale, cond, step_fn, weights)
                (grad,) = torch.autograd.grad(loss.sum(), x0, allow_unused=True)
                factor = scheduler.alpha_bar(t_prev) ** 0.5
            else:
                xp = x_prev.detach().requires_grad_(True)
                if t_prev >= 0:
                    x0p = scheduler.predict_x0(guided_eps(model, xp, t_prev, net_cond(t_prev), guidance_scale),
                                               t_prev, xp)
                else:
                    x0p = xp
                loss = consistency_loss(x0p * scale, cond, step_fn, weights)
                (grad,) = torch.autograd.grad(loss.sum(), xp, allow_unused=True)
                factor = 1.0
            trace.append(loss.detach())
            if grad is not None:
                grad = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)
                delta = eta_correction * factor * grad
                if correction_max_step is not None:
                    norm = delta.norm(dim=-1, keepdim=True)
                    delta = delta * (correction_max_step / norm.clamp_min(1e-30)).clamp(max=1.0)
                x_prev = x_prev - delta
            x = x_prev.detach()

    points_mm = x * scale
    l_cons = None
    if has_params and mfn is not None:
        assert cond is not None
        with torch.no_grad():
            l_cons = consistency_loss(points_mm, cond, mfn)
    return SampleOutput(
        points_mm=points_mm.detach(),
        l_cons=l_cons,
        l_cons_trace=torch.stack(trace) if trace else None,
    )


def x0_bound(cond: Condition | None, coord_scale_mm: float, clip_x0: float | None = None,
             length_box: float | None = None) -> float | torch.Tensor | None:
    """The clamp of x0_hat in model units: ``clip_x0`` alone, or with the length box (B, 1, 1).

    cond : the request (its length, mm, where given); coord_scale_mm : mm per model unit.
    length_box : margin m; each sample whose request gives the length L gets the bound
        min(clip_x0, m L / 2 / coord_scale_mm), the others clip_x0 (inf where None).
    Returns None when nothing is clamped.
    """
    if clip_x0 is not None and (isinstance(clip_x0, bool) or not isinstance(clip_x0, (int, float))
                                or not clip_x0 > 0):
        raise SamplingError(f"clip_x0 must be a positive number or None, got {clip_x0!r}")
    if length_box is None:
        return clip_x0
    if isinstance(length_box, bool) or not isinstance(length_box, (int, float)) or not length_box > 0:
        raise SamplingError(f"length_box must be a positive margin or None, got {length_box!r}")
    if cond is None or not bool(cond.param_mask[:, 0].any()):
        return clip_x0
    length_mm = denormalise_params(cond.params)[:, 0].double()
    half = torch.where(cond.param_mask[:, 0], length_box * length_mm / 2 / coord_scale_mm,
                       torch.full_like(length_mm, math.inf))
    if clip_x0 is not None:
        half = half.clamp(max=float(clip_x0))
    if not bool((half > 0).all()):
        raise SamplingError(f"the length box needs positive requested lengths, got {length_mm.tolist()} mm")
    return half.to(torch.float32).view(-1, 1, 1)


@torch.no_grad()
def ddim_invert(
    model: EpsModel,
    scheduler: DDIMScheduler,
    x0: torch.Tensor,
    cond: Condition | None = None,
    steps: int = 200,
    guidance_scale: float = 1.0,
    fixed_point_iters: int = 0,
) -> torch.Tensor:
    """DDIM inversion: clean points (B, N, 3), model space -> x_T, model space.

    Each step maps x_{t_prev} to x_t with eps evaluated at x_{t_prev}; with
    ``fixed_point_iters`` = k > 0 it then iterates x_t <- invert(eps(x_t, t))
    k times, converging to the exact inverse of the DDIM step (k extra network
    calls a step). ``sample(..., x_T=ddim_invert(...), correction=False)``
    with the same steps, condition and guidance returns ``x0`` up to the
    inversion's error (stated in tests/test_generate_schedulers.py and
    tests/test_generate_sampling.py).
    """
    _check_common(model, scheduler, cond, guidance_scale)
    if not isinstance(x0, torch.Tensor) or x0.ndim != 3 or x0.shape[-1] != 3:
        raise SamplingError(f"x0 must be a (B, N, 3) tensor, got {getattr(x0, 'shape', type(x0).__name__)}")
    if isinstance(fixed_point_iters, bool) or not isinstance(fixed_point_iters, int) or fixed_point_iters < 0:
        raise SamplingError(f"fixed_point_iters must be an int >= 0, got {fixed_point_iters!r}")
    scheduler.set_timesteps(steps)
    x = x0.to(_device(model), torch.float32)
    with _EvalMode(model):
        for t in (int(v) for v in scheduler.inversion_timesteps):
            x_prev = x
            x = scheduler.invert(guided_eps(model, x_prev, t, cond, guidance_scale), t, x_prev)
            for _ in range(fixed_point_iters):
                x = scheduler.invert(guided_eps(model, x, t, cond, guidance_scale), t, x_prev)
    return x
