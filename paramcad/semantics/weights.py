"""Shipped weights: a safetensors file of arrays plus a JSON config, never pickle.

A weights directory holds ``model.safetensors`` and ``config.json``. The config
records the model kind, the label and parameter names the arrays were trained
for and the shape of every array, so a file from another model, another
dictionary or a truncated download fails with ``FileFormatError`` naming the
file and what did not match.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from paramcad.errors import FileFormatError
from paramcad.spec.labels import LABEL_NAMES
from paramcad.spec.params import PARAMETER_NAMES

__all__ = ["WEIGHTS_ROOT", "save_weights", "load_weights", "WEIGHTS_FILE", "CONFIG_FILE"]

WEIGHTS_ROOT = Path(__file__).resolve().parent.parent / "weights"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


def save_weights(directory: str | Path, arrays: Mapping[str, np.ndarray], config: Mapping[str, Any]) -> Path:
    """Write ``arrays`` (float32) and ``config`` (plus names and shapes) atomically."""
    from safetensors.numpy import save_file

    from paramcad.io.atomic import write_text_atomic

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    arrs = {k: np.ascontiguousarray(np.asarray(v, dtype=np.float32)) for k, v in arrays.items()}
    full = dict(config)
    full.update({"label_names": list(LABEL_NAMES), "parameter_names": list(PARAMETER_NAMES),
                 "shapes": {k: list(v.shape) for k, v in arrs.items()}})
    tmp = d / (WEIGHTS_FILE + ".tmp")
    save_file(arrs, str(tmp), metadata={"kind": str(full.get("kind", ""))})
    tmp.replace(d / WEIGHTS_FILE)
    write_text_atomic(d / CONFIG_FILE, json.dumps(full, indent=2, sort_keys=True) + "\n")
    for name in (WEIGHTS_FILE, CONFIG_FILE):
        (d / name).chmod(0o644)  # package data: readable by every user
    return d


def load_weights(directory: str | Path, kind: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays and config of a weights directory written by :func:`save_weights`.

    Raises FileFormatError when a file is missing, unreadable, of another
    kind, trained for other label/parameter names, or its arrays' shapes
    differ from the config.
    """
    from safetensors.numpy import load_file

    d = Path(directory)
    cfg_path, w_path = d / CONFIG_FILE, d / WEIGHTS_FILE
    for p in (cfg_path, w_path):
        if not p.is_file():
            raise FileFormatError(f"{kind} weights: {p} is missing")
    try:
        config = json.loads(cfg_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{kind} weights: {cfg_path} is not valid JSON: {exc}") from exc
    if not isinstance(config, dict) or config.get("kind") != kind:
        got = config.get("kind") if isinstance(config, dict) else type(config).__name__
        raise FileFormatError(f"{cfg_path}: expected kind {kind!r}, got {got!r}")
    if config.get("label_names") != list(LABEL_NAMES):
        raise FileFormatError(f"{cfg_path}: trained for another label dictionary than paramcad.LABEL_NAMES")
    if config.get("parameter_names") != list(PARAMETER_NAMES):
        raise FileFormatError(f"{cfg_path}: trained for other parameters than paramcad.PARAMETER_NAMES")
    try:
        arrays = load_file(str(w_path))
    except Exception as exc:  # safetensors raises several types for corrupt files
        raise FileFormatError(f"{kind} weights: cannot read {w_path}: {exc}") from exc
    shapes = config.get("shapes", {})
    if set(shapes) != set(arrays):
        raise FileFormatError(f"{w_path}: arrays {sorted(arrays)} do not match the config's {sorted(shapes)}")
    for k, v in arrays.items():
        if list(v.shape) != list(shapes[k]):
            raise FileFormatError(f"{w_path}: array {k!r} has shape {list(v.shape)}, config says {shapes[k]}")
        if not np.isfinite(v).all():
            raise FileFormatError(f"{w_path}: array {k!r} holds non-finite values")
    return arrays, config
