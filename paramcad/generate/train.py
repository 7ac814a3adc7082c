"""Training of the conditional denoiser (paper section II.C.2), resumable, on CPU or with DDP.

Loss per step (Formula 9's text, weights configurable):

    L = MSE(eps, eps_theta(x_t, t, c)) + w_cd CD(x0_hat, x0) + w_cons L_cons(x0_hat)

* MSE: the DDPM noise-prediction objective (``losses.denoising_loss``).
* CD: mean-L2 Chamfer distance in model units (mm / coord_scale_mm) between
  the estimate x0_hat = (x_t - sqrt(1 - ab_t) eps_theta) / sqrt(ab_t) and x0.
* L_cons: Formula 8 on the normalised terms, sum_k ((g_k(x0_hat) - g_k(x0)) s_k)^2
  over the parameters the (dropped-out) condition gives, g = ``measure_cloud``.
  The target is g of the clean training cloud at the same point count rather
  than the B-Rep value c: the cloud estimator has its own resolution-dependent
  bias (docs/parameters.md), and the network should learn shapes whose
  measured g matches, not shapes that cancel the estimator's bias.

Both auxiliary terms are taken only where x0_hat means something: CD at
t < ``aux_t_max`` (at t near T, sqrt(ab_t) ~ 0.006 and x0_hat is the noise
amplified 160 times), L_cons, which costs ~20 network passes, at
t < ``cons_t_max``, every ``cons_every`` steps on at most ``cons_batch``
clouds, with weight 0.05 instead of the paper's 0.5 (measured: docs/generate.md).

Affordable on 2 CPU cores: every step sees a fresh random subset of
``points`` of each part's 16,384-point dense cloud (augmentation, and 2-4x
cheaper than the 2,048 of sampling; the network's reductions are softmax
averages over points, so it transfers to other point counts).

Clouds are centred on their bounding-box centre (the model frame); sizes are
kept (one global scale, ``DenoiserConfig.coord_scale_mm``), so size comes from
the condition.

Determinism and resume: every random draw of step k comes from a generator
seeded by (seed, k, rank), and the batch order from per-epoch permutations
seeded by (seed, epoch), so a run resumed from ``state.safetensors`` continues
exactly as if it had not been stopped. Data parallel: launched under
``torchrun`` (env ``WORLD_SIZE`` > 1) it joins a gloo (CPU) or NCCL process
group, wraps the model in DDP and gives each rank its slice of the global
batch; rank 0 validates and writes.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from paramcad.errors import DatasetError, SpecError
from paramcad.generate.checkpoint import CheckpointError, read_checkpoint_config, save_checkpoint
from paramcad.generate.conditioning import Condition, normalise_params
from paramcad.generate.ema import EMA
from paramcad.generate.losses import LOSS_WEIGHTINGS, denoising_loss
from paramcad.generate.model import Denoiser, DenoiserConfig, count_parameters
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler
from paramcad.generate.train_state import STATE_NAME, load_train_state, save_train_state
from paramcad.io.atomic import write_json_atomic
from paramcad.spec.params import CATEGORIES, normalisation_vector

__all__ = ["TrainConfig", "TrainResult", "TrainData", "load_train_data", "train", "centre_clouds", "init_from_checkpoint"]


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run (defaults: the shipped model; see docs/generate.md).

    data, out : dataset directory (``paramcad dataset build``) and run directory.
    max_steps : optimiser steps; the cosine LR schedule ends there.
    batch_size : clouds per step per process. points : points per cloud per step.
    lr, lr_min, warmup_steps : AdamW peak LR, cosine floor, linear warm-up.
    weight_decay, grad_clip, ema_decay : AdamW decay, global grad-norm clip, EMA decay.
    w_cd, w_cons : weights of CD and L_cons (paper: 0.3 and 0.5; L_cons defaults to
        0.05, see docs/generate.md, "Training").
    aux_t_max : CD only at timesteps t < aux_t_max.
    cons_t_max, cons_every, cons_batch : L_cons only at t < cons_t_max, every
        cons_every steps, on at most cons_batch clouds (g of a blurred x0_hat
        at t ~ 200 is off by ~10 normalised units and its gradient is noise).
    cons_start : first step with L_cons (on an untrained network g(x0_hat) is
        meaningless and L_cons ~1e3 would swamp the MSE; it starts once x0_hat
        at low t resembles a part).
    p_drop_* : condition dropout (``Condition.drop``) for classifier-free guidance.
    val_split, val_every, val_parts, val_sample_steps : validation split, cadence and size.
    checkpoint_every : steps between resumable states (and EMA checkpoints).
    log_every : steps averaged into one history row.
    num_threads : torch CPU threads per process (None: leave torch's default).
    time_limit_s : stop (after a checkpoint) once this call has run this long (s).
    init_from : checkpoint folder (``save_checkpoint``) whose weights start a new run
        (fine-tuning); tensors the model has and the checkpoint lacks (e.g. the
        local blocks of a v2 model started from v1) keep their initialisation.
        Used only when the run has no state yet; a resume continues from its state.
    input_perturbation : gamma of DDPM-IP (``losses.denoising_loss``; Ning et al. 2023
        use 0.1); 0 trains plain DDPM (v1).
    loss_weighting, max_loss_weight : per-timestep weights of the eps-MSE
        (``losses.loss_weights``): "eps", the plain mean (the paper), or "v",
        ``min(1 / alpha_bar_t, max_loss_weight)`` normalised to mean 1 (the velocity MSE).
    """

    data: str
    out: str
    max_steps: int = 5500
    batch_size: int = 16
    points: int = 1024
    lr: float = 1e-3
    lr_min: float = 1e-5
    warmup_steps: int = 300
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    w_cd: float = 0.3
    w_cons: float = 0.05  # paper: 0.5; measured to double the eps-MSE with this g (docs/generate.md)
    aux_t_max: int = 250
    cons_t_max: int = 50
    cons_start: int = 1500
    cons_every: int = 8
    cons_batch: int = 4
    p_drop_all: float = 0.1
    p_drop_param: float = 0.3
    p_drop_category: float = 0.3
    p_drop_labels: float = 0.3
    seed: int = 0
    val_split: str = "val"
    val_every: int = 500
    val_parts: int = 12
    val_sample_steps: int = 50
    checkpoint_every: int = 250
    log_every: int = 25
    num_threads: int | None = 1
    time_limit_s: float | None = None
    init_from: str | None = None
    input_perturbation: float = 0.0
    loss_weighting: str = "eps"
    max_loss_weight: float = 1000.0
    model: DenoiserConfig = field(default_factory=DenoiserConfig)

    def __post_init__(self) -> None:
        ints = ("max_steps", "batch_size", "points", "warmup_steps", "aux_t_max", "cons_t_max", "cons_start",
                "cons_every", "cons_batch",
                "val_every", "val_parts", "val_sample_steps", "checkpoint_every", "log_every")
        for name in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if name in ("warmup_steps", "cons_start") else 1):
                raise SpecError(f"TrainConfig.{name} must be a positive int, got {v!r}")
        for name in ("lr", "lr_min", "weight_decay", "grad_clip", "w_cd", "w_cons", "input_perturbation"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise SpecError(f"TrainConfig.{name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.ema_decay < 1:
            raise SpecError(f"TrainConfig.ema_decay must be in (0, 1), got {self.ema_decay!r}")
        for name in ("p_drop_all", "p_drop_param", "p_drop_category", "p_drop_labels"):
            if not 0 <= getattr(self, name) <= 1:
                raise SpecError(f"TrainConfig.{name} must be a probability, got {getattr(self, name)!r}")
        if self.loss_weighting not in LOSS_WEIGHTINGS:
            raise SpecError(f"TrainConfig.loss_weighting must be one of {LOSS_WEIGHTINGS}, got {self.loss_weighting!r}")
        if isinstance(self.max_loss_weight, bool) or not isinstance(self.max_loss_weight, (int, float)) or not (
                1.0 <= self.max_loss_weight < math.inf):
            raise SpecError(f"TrainConfig.max_loss_weight must be a finite number >= 1, got {self.max_loss_weight!r}")
        if self.init_from is not None and (not isinstance(self.init_from, str) or not self.init_from):
            raise SpecError(f"TrainConfig.init_from must be a checkpoint folder path or None, got {self.init_from!r}")
        if not isinstance(self.model, DenoiserConfig):
            raise SpecError(f"TrainConfig.model must be a DenoiserConfig, got {type(self.model).__name__}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        d = dict(d)
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise SpecError(f"unknown TrainConfig field(s) {sorted(unknown)}")
        if isinstance(d.get("model"), dict):
            d["model"] = DenoiserConfig.from_dict(d["model"])
        return cls(**d)


# Fields that may differ between a run and its resumption (they do not change what is learned).
_RESUMABLE_CHANGES = frozenset({"data", "out", "max_steps", "val_split", "val_every", "val_parts", "val_sample_steps",
                                "checkpoint_every", "log_every", "num_threads", "time_limit_s"})


@dataclass(frozen=True)
class TrainData:
    """One split in memory: dense (M, P, 3) float32 mm, centred; params (M, 6) raw; category (M,); labels (M, 50)."""

    ids: tuple[str, ...]
    dense: torch.Tensor
    points: torch.Tensor
    params: torch.Tensor
    category: torch.Tensor
    labels: torch.Tensor

    def __len__(self) -> int:
        return len(self.ids)

    def condition(self, idx: torch.Tensor) -> Condition:
        """The full condition (all six parameters, category, labels) of parts ``idx``."""
        p = self.params[idx]
        return Condition(
            params=normalise_params(p.to(torch.float64)).to(torch.float32),
            param_mask=torch.isfinite(p),
            category=self.category[idx],
            labels=self.labels[idx],
            label_mask=self.labels[idx].sum(dim=1) > 0,
        )


def centre_clouds(x: np.ndarray | torch.Tensor) -> Any:
    """(..., N, 3) clouds minus their bounding-box centres (the model frame)."""
    lo, hi = x.min(-2), x.max(-2)
    if isinstance(x, torch.Tensor):
        return x - (lo.values + hi.values)[..., None, :] / 2
    return x - ((lo + hi) / 2)[..., None, :]


def load_train_data(root: str | Path, split: str) -> TrainData:
    """Read one split of a dataset into memory (centred clouds, raw parameters)."""
    from paramcad.dataset import load

    ds = load(root).split(split)
    if len(ds) == 0:
        raise DatasetError(f"dataset {root} has no parts in split {split!r}")
    recs = list(ds)
    dense = np.stack([r.dense for r in recs]).astype(np.float32)
    points = np.stack([r.points for r in recs]).astype(np.float32)
    centre = (dense.min(1) + dense.max(1)) / 2
    return TrainData(
        ids=tuple(r.id for r in recs),
        dense=torch.from_numpy(dense - centre[:, None]),
        points=torch.from_numpy(points - centre[:, None]),
        params=torch.from_numpy(np.stack([r.params for r in recs]).astype(np.float64)),
        category=torch.tensor([CATEGORIES.index(r.category) for r in recs], dtype=torch.long),
        labels=torch.from_numpy(np.stack([r.labels for r in recs]).astype(np.float32)),
    )


@dataclass(frozen=True)
class TrainResult:
    """Where the run ended: steps done, the EMA checkpoint folder, the history file, wall seconds."""

    steps: int
    checkpoint: Path
    history: Path
    seconds: float
    stopped_early: bool


def _lr_at(cfg: TrainConfig, step: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(cfg.max_steps - cfg.warmup_steps, 1)
    q = min((step - cfg.warmup_steps) / span, 1.0)
    return cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1.0 + math.cos(math.pi * q))


def _step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    return torch.Generator().manual_seed((seed * 1_000_003 + step * 7_919 + rank * 104_729) % (2**63))


class _BatchOrder:
    """Global sample k -> part index: per-epoch permutations seeded by (seed, epoch)."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed = n, seed
        self._cache: dict[int, torch.Tensor] = {}

    def take(self, start: int, count: int) -> torch.Tensor:
        out = []
        for k in range(start, start + count):
            e = k // self.n
            if e not in self._cache:
                self._cache = {e: torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 31 + e))}
            out.append(self._cache[e][k % self.n])
        return torch.stack(out)


def _subsample(dense: torch.Tensor, points: int, g: torch.Generator) -> torch.Tensor:
    """(B, P, 3) -> (B, points, 3): a random subset of each cloud, without replacement."""
    B, P, _ = dense.shape
    if points >= P:
        return dense
    idx = torch.rand(B, P, generator=g).argsort(dim=1)[:, :points]
    return torch.gather(dense, 1, idx[..., None].expand(-1, -1, 3))


def _cons_loss(x0_hat_mm: torch.Tensor, x0_mm: torch.Tensor, cond: Condition) -> torch.Tensor:
    """Formula 8 against g of the clean cloud: (b,) sum over given parameters."""
    from paramcad.measure.cloud import measure_cloud

    g_hat = measure_cloud(x0_hat_mm)
    with torch.no_grad():
        g_ref = measure_cloud(x0_mm)
    s = torch.as_tensor(normalisation_vector(), dtype=g_hat.dtype)
    d = (g_hat - g_ref) * s
    keep = cond.param_mask & torch.isfinite(d)
    return torch.where(keep, d, torch.zeros_like(d)).pow(2).sum(dim=-1)


def init_from_checkpoint(model: Denoiser, path: str | Path, scheduler: DDPMScheduler) -> dict[str, Any]:
    """Copy the weights of the checkpoint folder ``path`` into ``model``; returns a history record.

    Every tensor of the checkpoint must exist in ``model`` with the same shape;
    tensors only ``model`` has keep their values (listed as ``new_tensors``).
    The checkpoint's coordinate scale and noise schedule must equal the run's:
    otherwise the same weights would mean another function. Raises CheckpointError.
    """
    from paramcad.generate.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    src, dst = ck.model.state_dict(), model.state_dict()
    where = f"init_from checkpoint {path}"
    for name in ("coord_scale_mm", "num_train_timesteps"):
        a, b = getattr(ck.config, name), getattr(model.config, name)
        if a != b:
            raise CheckpointError(f"{where} has {name} = {a}, the run's model has {b}")
    keys = ("num_train_timesteps", "beta_start", "beta_end", "beta_schedule")
    if {k: ck.scheduler.config.get(k) for k in keys} != {k: scheduler.config.get(k) for k in keys}:
        raise CheckpointError(f"{where} was trained with the noise schedule {ck.scheduler.config}, "
                              f"the run uses {scheduler.config}")
    extra = sorted(k for k in src if k not in dst)
    if extra:
        raise CheckpointError(f"{where} holds tensor(s) the run's model lacks: {extra[:5]}")
    for k, v in src.items():
        if tuple(v.shape) != tuple(dst[k].shape):
            raise CheckpointError(f"{where}: tensor {k!r} has shape {tuple(v.shape)}, the run's model "
                                  f"needs {tuple(dst[k].shape)}")
    with torch.no_grad():
        for k, v in src.items():
            dst[k].copy_(v)
    return {"init_from": str(path), "init_steps": ck.metadata.get("steps"),
            "init_sha256": read_checkpoint_config(path)["weights"]["sha256"],
            "loaded_tensors": len(src), "new_tensors": sorted(k for k in dst if k not in src)}


def _dist() -> tuple[int, int]:
    """(rank, world) of this process, joining the process group if launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), dist.get_world_size()


def _check_resume(saved: dict[str, Any], cfg: TrainConfig, state_path: Path,
                  allow: frozenset[str] = frozenset()) -> list[str]:
    """Refuse a resume whose settings differ (beyond ``_RESUMABLE_CHANGES`` and ``allow``); returns the allowed changes."""
    now = cfg.to_dict()
    if isinstance(saved.get("model"), dict):  # a config written before a DenoiserConfig field existed
        try:
            saved = {**saved, "model": DenoiserConfig.from_dict(saved["model"]).to_dict()}
        except (SpecError, TypeError):
            pass
    # A field added after the run was written has its default value there.
    saved = {**{f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}, **saved}
    differ = sorted(k for k in now if k not in _RESUMABLE_CHANGES and saved.get(k) != now[k])
    changed = [k for k in differ if k not in allow]
    if changed:
        raise CheckpointError(
            f"{state_path} was written by a run with other settings ({', '.join(changed)}); "
            "resume with the same settings, use a new --out directory, or allow the change explicitly "
            "(train(..., allow_changes=...), --allow-change FIELD)"
        )
    return differ


def train(cfg: TrainConfig, progress: bool = True, allow_changes: frozenset[str] | set[str] = frozenset()) -> TrainResult:
    """Run (or resume) training; returns where it stopped. See the module docstring.

    allow_changes : TrainConfig fields that may differ from the saved run's on
        resume (a deliberate change of recipe mid-run; recorded in the history).
    """
    # Import everything the loop will need now: a long run must not pick up a
    # half-edited module from the working tree hours later.
    import paramcad.generate.sampling  # noqa: F401
    import paramcad.measure.cloud  # noqa: F401
    import paramcad.metrics_torch  # noqa: F401
    from paramcad.generate.validate import validate, write_curves

    t_start = t_process = time.time()  # t_start: the run's clock (continues on resume); t_process: this call's
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    rank, world = _dist()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    state_path, hist_path, ema_dir = out / STATE_NAME, out / "history.json", out / "ema"
    data = load_train_data(cfg.data, "train")
    val = load_train_data(cfg.data, cfg.val_split) if rank == 0 else None
    device = torch.device("cpu")

    torch.manual_seed(cfg.seed)
    model = Denoiser(cfg.model).to(device)
    scheduler = DDPMScheduler()
    init_row = None
    if cfg.init_from is not None and not state_path.exists():
        init_row = {"step": 0, **init_from_checkpoint(model, cfg.init_from, scheduler)}
    ema = EMA(model, cfg.ema_decay)  # after init_from: the average starts at the loaded weights
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, history = 0, ([] if init_row is None else [init_row])
    if state_path.exists():
        st = load_train_state(state_path, model, ema, opt)
        changed = _check_resume(st.config, cfg, state_path, frozenset(allow_changes))
        step = st.step
        if hist_path.exists():
            history = [h for h in json.loads(hist_path.read_text()) if h["step"] <= step]
            # keep the run's clock continuous across the resume (time_s = training wall time)
            t_start -= max((h.get("time_s", 0.0) for h in history), default=0.0)
        if changed:
            history.append({"step": step, "changed": {k: [st.config.get(k), cfg.to_dict()[k]] for k in changed}})
    net: torch.nn.Module = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model)
    order = _BatchOrder(len(data), cfg.seed)
    scale = cfg.model.coord_scale_mm

    def save(final: bool = False) -> None:
        if rank != 0:
            return
        save_train_state(state_path, step, model, ema, opt, cfg.to_dict())
        write_json_atomic(hist_path, history)
        meta = {"steps": step, "seed": cfg.seed, "dataset": str(cfg.data), "train_parts": len(data),
                "train_config": {k: v for k, v in cfg.to_dict().items() if k not in ("data", "out", "model")},
                "frame": "bounding-box centre of the part at the origin, family axes, mm",
                "parameters": count_parameters(model), "final": final,
                "world_size": world, "last": history[-1] if history else {}}
        init = next((h for h in history if "init_from" in h), None)
        if init is not None:  # a fine-tuned model says what it started from
            meta["init"] = {k: init[k] for k in ("init_from", "init_steps", "init_sha256") if k in init}
        save_checkpoint(ema_dir, ema.model, scheduler, metadata=json.loads(json.dumps(meta, default=float)))
        write_curves(history, out / "curves.png")

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=cfg.max_steps, initial=step, desc="train", unit="step", dynamic_ncols=True)
    acc: dict[str, list[float]] = {"loss": [], "mse": [], "cd": [], "cons": []}
    stopped_early = False
    model.train()
    while step < cfg.max_steps:
        g = _step_generator(cfg.seed, step, rank)
        idx = order.take(step * cfg.batch_size * world, cfg.batch_size * world)[rank * cfg.batch_size:
                                                                                 (rank + 1) * cfg.batch_size]
        x0 = _subsample(data.dense[idx], cfg.points, g) / scale
        cond = data.condition(idx).drop(cfg.p_drop_all, cfg.p_drop_param, cfg.p_drop_category,
                                        cfg.p_drop_labels, generator=g)
        for grp in opt.param_groups:
            grp["lr"] = _lr_at(cfg, step)
        o = denoising_loss(net, scheduler, x0, cond, generator=g, input_perturbation=cfg.input_perturbation,
                           weighting=cfg.loss_weighting, max_weight=cfg.max_loss_weight)
        loss, parts = o.loss, {"mse": o.loss.item()}
        aux = o.t < cfg.aux_t_max
        if cfg.w_cd > 0 and bool(aux.any()):
            from paramcad.metrics_torch import chamfer_torch

            cd = chamfer_torch(o.x0_hat[aux], x0[aux]).mean()
            loss = loss + cfg.w_cd * cd
            parts["cd"] = cd.item() * scale
        sel = torch.nonzero((o.t < cfg.cons_t_max) & cond.param_mask.any(dim=1)).flatten()[: cfg.cons_batch]
        if cfg.w_cons > 0 and step >= cfg.cons_start and step % cfg.cons_every == 0 and len(sel):
            lc = _cons_loss(o.x0_hat[sel] * scale, x0[sel] * scale, cond[sel]).mean()
            if bool(torch.isfinite(lc)):
                loss = loss + cfg.w_cons * lc
                parts["cons"] = lc.item()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grads_ok = all(p.grad is None or bool(torch.isfinite(p.grad).all()) for p in model.parameters())
        if grads_ok:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            ema.update(model)
        step += 1
        acc["loss"].append(loss.item())
        for k, v in parts.items():
            acc[k].append(v)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{acc['loss'][-1]:.4f}", lr=f"{_lr_at(cfg, step - 1):.1e}")
        if step % cfg.log_every == 0 or step == cfg.max_steps:
            row: dict[str, Any] = {"step": step, "lr": _lr_at(cfg, step - 1), "time_s": time.time() - t_start}
            row.update({k: float(np.mean(v)) for k, v in acc.items() if v})
            history.append(row)
            acc = {k: [] for k in acc}
        if rank == 0 and val is not None and (step % cfg.val_every == 0 or step == cfg.max_steps):
            history.append({"step": step, **validate(ema.model, val, cfg, DDIMScheduler())})
            model.train()
        timed_out = cfg.time_limit_s is not None and time.time() - t_process > cfg.time_limit_s
        if step % cfg.checkpoint_every == 0 or step == cfg.max_steps or timed_out:
            save(final=step == cfg.max_steps)
        if timed_out and step < cfg.max_steps:
            stopped_early = True
            break
    if bar is not None:
        bar.close()
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    if rank == 0 and not (ema_dir / "config.json").exists():
        save(final=step >= cfg.max_steps)
    return TrainResult(steps=step, checkpoint=ema_dir, history=hist_path, seconds=time.time() - t_process,
                       stopped_early=stopped_early)


def with_overrides(cfg: TrainConfig, **kw: Any) -> TrainConfig:
    """``cfg`` with the non-None keyword arguments replaced (CLI helper)."""
    return replace(cfg, **{k: v for k, v in kw.items() if v is not None})
