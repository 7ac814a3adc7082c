"""Ground-truth parts from the families, and their files (STEP, STL, PNG, JSON)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.io.atomic import atomic_path, write_json_atomic
from paramcad.spec.params import PARAMETER_NAMES

__all__ = ["FamilyPart", "make_part", "write_part_files", "write_stl"]


@dataclass(frozen=True)
class FamilyPart:
    """A part built from a family: its solid, parameters, measurement and labels."""

    family: str
    category: str
    seed: int | tuple[int, ...]
    params: Any
    solid: Any
    measurement: Any
    labels: tuple[str, ...]
    interfaces: tuple[Any, ...]
    features: Any
    seconds: dict[str, float] = dataclasses.field(default_factory=dict)  # build / measure wall time

    @property
    def name(self) -> str:
        words = (self.seed,) if isinstance(self.seed, int) else self.seed
        return "-".join([self.family, *(f"{w:04d}" for w in words)])

    def metadata(self) -> dict[str, Any]:
        """Flat metadata for STEP named data and JSON reports."""
        m = self.measurement.as_dict()
        return {
            "category": self.category,
            "family": self.family,
            "seed": self.seed if isinstance(self.seed, int) else list(self.seed),
            **{k: float(m[k]) for k in PARAMETER_NAMES},
            "labels": list(self.labels),
            "family_params": dataclasses.asdict(self.params),
            "interfaces": [dataclasses.asdict(i) for i in self.interfaces],
            "features": self.features.as_dict(),
        }


def make_part(family: str, seed: int | tuple[int, ...]) -> FamilyPart:
    """Sample, build, measure and label one part of ``family``.

    seed : an int or a tuple of ints, given to ``np.random.default_rng``; the
    family parameters are a pure function of it.
    """
    from generators import get_family
    from paramcad.measure import measure_solid
    from paramcad.spec.labels import LabelContext, assign_labels

    fam = get_family(family)
    t0 = time.perf_counter()
    params = fam.sample(np.random.default_rng(seed if isinstance(seed, int) else list(seed)))
    solid = fam.build(params)
    t1 = time.perf_counter()
    m = measure_solid(solid)
    t2 = time.perf_counter()
    interfaces = fam.interfaces(params)
    features = fam.features(params)
    ctx = LabelContext(features=features.as_dict(), params=dict(zip(PARAMETER_NAMES, m.to_array().tolist())),
                       extents=tuple(float(e) for e in m.extents), interface_kinds=tuple(i.kind for i in interfaces))
    return FamilyPart(fam.name, fam.category, seed, params, solid, m, assign_labels(ctx), interfaces, features,
                      {"build": t1 - t0, "measure": t2 - t1})


def write_stl(vertices: np.ndarray, faces: np.ndarray, path: str | Path) -> Path:
    """Binary STL of a triangle mesh, written atomically. vertices (V,3) mm, faces (F,3)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    with atomic_path(path, suffix=".stl") as tmp:
        mesh.export(tmp, file_type="stl")
    return Path(path)


def write_part_files(part: FamilyPart, out_dir: str | Path, deflection: float = 0.05) -> dict[str, Path]:
    """Write ``<name>.step`` (AP242 + metadata), ``.stl``, ``.png`` and ``.json``."""
    from paramcad.io.step import write_step
    from paramcad.sampling import tessellate
    from paramcad.viz import plot_mesh

    out = Path(out_dir)
    stem = out / part.name
    meta = part.metadata()
    vertices, faces = tessellate(part.solid, deflection=deflection)
    paths = {
        "step": write_step(part.solid, stem.with_suffix(".step"), name=part.name, metadata=meta),
        "stl": write_stl(vertices, faces, stem.with_suffix(".stl")),
        "png": plot_mesh(vertices, faces, stem.with_suffix(".png"),
                         title=f"{part.name} ({part.category}): L={part.measurement.length:.0f} mm, "
                               f"t={part.measurement.thickness:.1f} mm, V={part.measurement.volume:.0f} cm3"),
    }
    json_path = stem.with_suffix(".json")
    write_json_atomic(json_path, {**meta, "measurement": part.measurement.as_dict()}, default=_to_json)
    paths["json"] = json_path
    return paths


def _to_json(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
