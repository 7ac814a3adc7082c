"""On-disk format of the open dataset, and ``load``.

A dataset directory holds ``parts/<id>.safetensors`` (arrays, plus the part's
JSON metadata in the safetensors header), ``build.json`` (the settings, written
first, checked on resume) and ``manifest.json`` (written last: parts, splits,
label frequencies, timings). Safetensors keeps the bytes deterministic and
never unpickles.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence, overload

import numpy as np

from paramcad.errors import DatasetError

__all__ = ["PartRecord", "Dataset", "load", "read_part", "ARRAY_KEYS", "SPLITS"]

ARRAY_KEYS = ("points", "normals", "dense", "dense_normals", "params", "labels")
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class PartRecord:
    """One part of the dataset.

    points, normals : (n, 3) float32, mm / unit outward normals (n = 2,048 by default).
    dense, dense_normals : (m, 3) float32, m >= 16,384.
    params : (6,) float64, the measured six parameters (PARAMETER_NAMES order).
    labels : (50,) uint8, multi-hot in dictionary order.
    meta : everything else (family parameters, features, interfaces, measurement extras).
    """

    id: str
    category: str
    family: str
    split: str
    points: np.ndarray
    normals: np.ndarray
    dense: np.ndarray
    dense_normals: np.ndarray
    params: np.ndarray
    labels: np.ndarray
    meta: dict[str, Any]

    @property
    def family_params(self) -> dict[str, Any]:
        return self.meta["family_params"]

    @property
    def label_names(self) -> tuple[str, ...]:
        return tuple(self.meta["labels"])


def read_part(path: str | Path) -> PartRecord:
    """Read one part file; a truncated or foreign file raises DatasetError."""
    from safetensors import safe_open

    path = Path(path)
    try:
        with safe_open(str(path), framework="np") as fh:
            meta = json.loads((fh.metadata() or {})["meta"])
            arrays = {k: fh.get_tensor(k) for k in ARRAY_KEYS}
    except Exception as exc:  # safetensors raises several types for corrupt files
        raise DatasetError(f"cannot read dataset part {path}: {exc}") from exc
    return PartRecord(
        id=meta["id"], category=meta["category"], family=meta["family"], split=meta["split"],
        meta=meta, **arrays,
    )


class Dataset(Sequence[PartRecord]):
    """The parts of a built dataset directory; arrays are read on access."""

    def __init__(self, root: str | Path, entries: list[dict[str, Any]], manifest: dict[str, Any]) -> None:
        self.root = Path(root)
        self._entries = entries
        self.manifest = manifest

    def __len__(self) -> int:
        return len(self._entries)

    @overload
    def __getitem__(self, i: int) -> PartRecord: ...
    @overload
    def __getitem__(self, i: slice) -> list[PartRecord]: ...
    def __getitem__(self, i: int | slice) -> PartRecord | list[PartRecord]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return read_part(self.root / "parts" / f"{self._entries[i]['id']}.safetensors")

    def __iter__(self) -> Iterator[PartRecord]:
        for i in range(len(self)):
            yield self[i]

    @property
    def ids(self) -> list[str]:
        return [e["id"] for e in self._entries]

    def split(self, name: str) -> "Dataset":
        """The parts of one split ("train", "val" or "test")."""
        if name not in SPLITS:
            raise DatasetError(f"unknown split {name!r}; expected one of {SPLITS}")
        return Dataset(self.root, [e for e in self._entries if e["split"] == name], self.manifest)

    def where(self, **match: str) -> "Dataset":
        """Parts whose entry fields equal ``match`` (e.g. category="vehicle")."""
        return Dataset(self.root, [e for e in self._entries if all(e[k] == v for k, v in match.items())], self.manifest)

    def stacked(self, key: str = "points") -> np.ndarray:
        """(len, ...) array of one array field over all parts."""
        return np.stack([getattr(r, key) for r in self])


def load(root: str | Path) -> Dataset:
    """Open a dataset directory built by ``paramcad dataset build``."""
    root = Path(root)
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        hint = " (the build did not finish: rerun it to resume)" if (root / "build.json").is_file() else ""
        raise DatasetError(f"{root} is not a built dataset: no manifest.json{hint}")
    try:
        manifest = json.loads(manifest_path.read_text())
        entries = manifest["parts"]
    except (json.JSONDecodeError, KeyError) as exc:
        raise DatasetError(f"malformed manifest {manifest_path}: {exc}") from exc
    missing = [e["id"] for e in entries if not (root / "parts" / f"{e['id']}.safetensors").is_file()]
    if missing:
        raise DatasetError(f"{root}: {len(missing)} part file(s) missing, e.g. {missing[0]}")
    return Dataset(root, entries, manifest)
