"""Resumable training state: one safetensors file, written atomically.

``state.safetensors`` holds the model weights (``model.*``), the EMA weights
(``ema.*``) and the AdamW moments (``opt.<i>.<name>``), with a JSON header
(``paramcad_train_state``) carrying the step, the EMA update count, the
optimiser's param groups and the training config the run was started with.
Writing it is one atomic rename, so a kill leaves either the previous state or
the new one; loading never unpickles and checks every tensor.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from paramcad.generate.checkpoint import CheckpointError
from paramcad.generate.ema import EMA
from paramcad.io.atomic import atomic_path

__all__ = ["TrainState", "save_train_state", "load_train_state", "STATE_NAME"]

STATE_NAME = "state.safetensors"
_FORMAT = "paramcad.generate.train_state"


@dataclass(frozen=True)
class TrainState:
    """What ``load_train_state`` restored: the step to continue from and the saved run config."""

    step: int
    config: dict[str, Any]
    extra: dict[str, Any]


def save_train_state(
    path: str | Path,
    step: int,
    model: torch.nn.Module,
    ema: EMA,
    optimizer: torch.optim.Optimizer,
    config: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write the state after ``step`` optimiser steps to ``path`` (atomic)."""
    from safetensors.torch import save_file

    tensors: dict[str, torch.Tensor] = {}
    for k, v in model.state_dict().items():
        tensors[f"model.{k}"] = v.detach().cpu().contiguous().clone()
    for k, v in ema.model.state_dict().items():
        tensors[f"ema.{k}"] = v.detach().cpu().contiguous().clone()
    osd = optimizer.state_dict()
    for i, st in osd["state"].items():
        for name, v in st.items():
            t = v if isinstance(v, torch.Tensor) else torch.tensor(float(v))
            tensors[f"opt.{i}.{name}"] = t.detach().cpu().to(torch.float32 if name == "step" else t.dtype).contiguous().clone()
    header = {
        "format": _FORMAT,
        "step": int(step),
        "ema_updates": int(ema.updates),
        "param_groups": osd["param_groups"],
        "config": config,
        "extra": extra or {},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"paramcad_train_state": json.dumps(header, allow_nan=False)})
    return path


def load_train_state(
    path: str | Path, model: torch.nn.Module, ema: EMA, optimizer: torch.optim.Optimizer
) -> TrainState:
    """Restore ``model``, ``ema`` and ``optimizer`` in place from ``path``; raise CheckpointError if it is bad."""
    from safetensors import safe_open

    path = Path(path)
    try:
        with safe_open(str(path), framework="pt") as fh:
            header = json.loads((fh.metadata() or {})["paramcad_train_state"])
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    except Exception as e:  # safetensors raises several types on bad bytes; KeyError / JSON on a foreign file
        raise CheckpointError(f"training state {path} is truncated or not a paramcad training state: {e}") from e
    if header.get("format") != _FORMAT:
        raise CheckpointError(f"training state {path} has format {header.get('format')!r}, expected {_FORMAT!r}")

    def restore(prefix: str, module: torch.nn.Module) -> None:
        want = module.state_dict()
        got = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        if set(got) != set(want):
            missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
            raise CheckpointError(f"training state {path}: {prefix}* tensors do not match the model "
                                  f"(missing {missing[:3]}, unexpected {extra[:3]})")
        for k, v in want.items():
            if tuple(got[k].shape) != tuple(v.shape):
                raise CheckpointError(f"training state {path}: tensor {prefix}{k} has shape "
                                      f"{tuple(got[k].shape)}, the model needs {tuple(v.shape)}")
            if got[k].is_floating_point() and not bool(torch.isfinite(got[k]).all()):
                raise CheckpointError(f"training state {path}: tensor {prefix}{k} holds non-finite values")
        module.load_state_dict(got, strict=True)

    restore("model.", model)
    restore("ema.", ema.model)
    ema.updates = int(header["ema_updates"])
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, i, name = k.split(".", 2)
            state.setdefault(int(i), {})[name] = v
    try:
        optimizer.load_state_dict({"state": state, "param_groups": header["param_groups"]})
    except (ValueError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"training state {path}: optimiser state does not fit this model: {e}") from e
    return TrainState(step=int(header["step"]), config=dict(header["config"]), extra=dict(header.get("extra", {})))
