"""Denoiser checkpoints: safetensors weights + a JSON config, loaded without pickle.

A checkpoint is a folder with two files:

* ``config.json``: format tag and version, the ``DenoiserConfig`` (which holds
  the coordinate scale, mm per model unit), the training scheduler
  (``{"class": ..., "config": {...}}``), free-form JSON training metadata,
  and the weights file's name, SHA-256 and tensor shapes.
* ``model.safetensors``: the state dict, float32.

Loading reads the JSON with ``json`` and the tensors with ``safetensors``
only; nothing is unpickled (no ``torch.load``). Every way a checkpoint can be
wrong raises ``CheckpointError`` naming the file and, where there is one, the
tensor: missing or malformed files, a truncated weights file, a missing,
unexpected, mis-shaped, non-float or non-finite tensor, and weights that are
not the ones the config was written with (SHA-256).

Both files are written atomically (temp file + rename), weights first, so an
interrupted save leaves either the old checkpoint, or new weights beside the
old config, which the SHA-256 check then reports instead of loading.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch

from paramcad.errors import ParamCadError
from paramcad.generate.model import Denoiser, DenoiserConfig
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler, scheduler_from_dict
from paramcad.io.atomic import atomic_path, write_json_atomic

__all__ = [
    "CheckpointError",
    "Checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "read_checkpoint_config",
    "CONFIG_NAME",
    "WEIGHTS_NAME",
    "FORMAT",
    "FORMAT_VERSION",
]

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
FORMAT = "paramcad.generate.denoiser"
FORMAT_VERSION = 1


class CheckpointError(ParamCadError, ValueError):
    """A checkpoint that is missing, truncated, corrupted or inconsistent."""


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (in eval mode), its training scheduler, metadata."""

    model: Denoiser
    scheduler: DDPMScheduler | DDIMScheduler
    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def config(self) -> DenoiserConfig:
        return self.model.config

    @property
    def coord_scale_mm(self) -> float:
        """Millimetres per model-space unit."""
        return self.model.config.coord_scale_mm


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(
    path: str | os.PathLike[str],
    model: Denoiser,
    scheduler: DDPMScheduler | DDIMScheduler,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``model`` + ``scheduler`` config + ``metadata`` to the folder ``path``; returns it.

    metadata : JSON-serialisable training facts (steps, seed, dataset, losses...).
    """
    from safetensors.torch import save_file

    folder = Path(path)
    if not isinstance(model, Denoiser):
        raise CheckpointError(f"can only save a Denoiser, got {type(model).__name__}")
    if not isinstance(scheduler, (DDPMScheduler, DDIMScheduler)):
        raise CheckpointError(f"scheduler must be a DDPMScheduler or DDIMScheduler, got {type(scheduler).__name__}")
    meta = dict(metadata or {})
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint metadata for {folder} is not JSON-serialisable: {e}") from e
    tensors = {k: v.detach().to("cpu", torch.float32).contiguous().clone() for k, v in model.state_dict().items()}
    folder.mkdir(parents=True, exist_ok=True)
    weights = folder / WEIGHTS_NAME
    with atomic_path(weights) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
        digest = _sha256(tmp)
    config = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_class": "Denoiser",
        "model_config": model.config.to_dict(),
        "scheduler": {"class": type(scheduler).__name__, "config": scheduler.config},
        "metadata": meta,
        "weights": {
            "file": WEIGHTS_NAME,
            "sha256": digest,
            "tensors": {k: list(v.shape) for k, v in tensors.items()},
        },
    }
    write_json_atomic(folder / CONFIG_NAME, config)
    return folder


def read_checkpoint_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The parsed, checked ``config.json`` of the checkpoint folder ``path``."""
    folder = Path(path)
    cfg_path = folder / CONFIG_NAME
    if not folder.is_dir():
        raise CheckpointError(f"checkpoint folder {folder} does not exist")
    if not cfg_path.is_file():
        raise CheckpointError(f"checkpoint config {cfg_path} is missing")
    try:
        cfg = json.loads(cfg_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint config {cfg_path} is truncated or not JSON: {e}") from e
    if not isinstance(cfg, dict):
        raise CheckpointError(f"checkpoint config {cfg_path} must hold a JSON object")
    if cfg.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint config {cfg_path} has format {cfg.get('format')!r}, expected {FORMAT!r}")
    if cfg.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint config {cfg_path} has format_version {cfg.get('format_version')!r}; "
            f"this paramcad reads version {FORMAT_VERSION}"
        )
    for key in ("model_config", "scheduler", "weights"):
        if not isinstance(cfg.get(key), dict):
            raise CheckpointError(f"checkpoint config {cfg_path} lacks the object {key!r}")
    w = cfg["weights"]
    if not isinstance(w.get("file"), str) or not isinstance(w.get("sha256"), str):
        raise CheckpointError(f"checkpoint config {cfg_path}: 'weights' must name a file and its sha256")
    if Path(w["file"]).name != w["file"]:
        raise CheckpointError(f"checkpoint config {cfg_path}: weights file {w['file']!r} must be a plain file name")
    if not isinstance(cfg.get("metadata", {}), dict):
        raise CheckpointError(f"checkpoint config {cfg_path}: 'metadata' must be an object")
    return cfg


def load_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> Checkpoint:
    """Load a checkpoint folder written by ``save_checkpoint`` (safetensors + JSON, no pickle)."""
    from safetensors.torch import load as load_safetensors

    folder = Path(path)
    cfg = read_checkpoint_config(folder)
    cfg_path = folder / CONFIG_NAME
    # 1. Model and scheduler from the config.
    try:
        model_config = DenoiserConfig.from_dict(cfg["model_config"])
    except (ParamCadError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint config {cfg_path}: bad model_config: {e}") from e
    try:
        scheduler = scheduler_from_dict(cfg["scheduler"])
    except (ParamCadError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint config {cfg_path}: bad scheduler: {e}") from e
    model = Denoiser(model_config)
    # 2. Tensors, parsed by safetensors from the raw bytes.
    weights = folder / cfg["weights"]["file"]
    if not weights.is_file():
        raise CheckpointError(f"checkpoint weights {weights} are missing")
    data = weights.read_bytes()
    try:
        tensors = load_safetensors(data)
    except Exception as e:  # safetensors raises SafetensorError and others on bad bytes
        raise CheckpointError(
            f"checkpoint weights {weights} are truncated or not a safetensors file ({len(data)} bytes): {e}"
        ) from e
    # 3. Every tensor the model needs, with its shape, and nothing else.
    expected = model.state_dict()
    missing = [k for k in expected if k not in tensors]
    if missing:
        raise CheckpointError(f"checkpoint weights {weights} lack tensor(s) {missing}")
    unexpected = [k for k in tensors if k not in expected]
    if unexpected:
        raise CheckpointError(f"checkpoint weights {weights} hold unexpected tensor(s) {unexpected}")
    for k, ref in expected.items():
        got = tensors[k]
        if tuple(got.shape) != tuple(ref.shape):
            raise CheckpointError(
                f"checkpoint weights {weights}: tensor {k!r} has shape {tuple(got.shape)}, but the config "
                f"{cfg_path} builds {tuple(ref.shape)}"
            )
        if not got.dtype.is_floating_point:
            raise CheckpointError(f"checkpoint weights {weights}: tensor {k!r} has dtype {got.dtype}, expected float")
        if not bool(torch.isfinite(got).all()):
            raise CheckpointError(f"checkpoint weights {weights}: tensor {k!r} holds non-finite values")
    # 4. The weights are the ones this config was written with.
    digest = hashlib.sha256(data).hexdigest()
    if digest != cfg["weights"]["sha256"]:
        raise CheckpointError(
            f"checkpoint weights {weights} (sha256 {digest[:12]}...) do not match config {cfg_path} "
            f"(sha256 {cfg['weights']['sha256'][:12]}...): config and weights come from different saves"
        )
    model.load_state_dict({k: tensors[k].to(ref.dtype) for k, ref in expected.items()}, strict=True)
    model.to(map_location).eval()
    return Checkpoint(model=model, scheduler=scheduler, metadata=dict(cfg.get("metadata", {})), path=folder)

