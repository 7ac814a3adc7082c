"""Build the open dataset from the part families: parallel, deterministic, resumable.

Every part is a pure function of (seed, category, index): its family, family
parameters, point samples and labels do not depend on the worker count or on
the order in which parts finish. Each part file is written atomically, so a
killed build resumes by skipping the parts already on disk.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Literal

import numpy as np

from paramcad.dataset.records import SPLITS, read_part
from paramcad.errors import DatasetError
from paramcad.io.atomic import atomic_path, write_json_atomic
from paramcad.spec.labels import LABEL_NAMES
from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES

__all__ = ["BuildConfig", "PartTask", "plan_parts", "build_part", "build_dataset", "stratified_split"]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class BuildConfig:
    """Settings of a dataset build (all of them go into build.json).

    per_category : parts per category (paper: ~400, 1,200 in all).
    points : base cloud size (paper: 2,048). dense_points : dense cloud (>= 16,384).
    deflection : linear tessellation deflection, mm; sampled points lie on the
        tessellation, within this distance of the true surface.
    split : train / val / test shares, stratified by category (paper: 70/15/15).
    step : also write each part's ground-truth STEP under steps/.
    """

    per_category: int = 400
    points: int = 2048
    dense_points: int = 16384
    seed: int = 0
    deflection: float = 0.02
    angular_deflection: float = 0.2
    split: tuple[float, float, float] = (0.70, 0.15, 0.15)
    step: bool = False

    def __post_init__(self) -> None:
        if self.per_category < 1:
            raise DatasetError(f"per_category must be >= 1, got {self.per_category}")
        if self.points < 16 or self.dense_points < self.points:
            raise DatasetError(f"need 16 <= points <= dense_points, got {self.points}, {self.dense_points}")
        if abs(sum(self.split) - 1.0) > 1e-9 or min(self.split) < 0:
            raise DatasetError(f"split shares must be >= 0 and sum to 1, got {self.split}")

    def identity(self) -> dict[str, Any]:
        """Settings that decide the bytes of the parts (step is an extra)."""
        d = dataclasses.asdict(self)
        d.pop("step")
        d["split"] = list(d["split"])
        d["format_version"] = FORMAT_VERSION
        return d


@dataclass(frozen=True)
class PartTask:
    """One part to build: where it comes from and where it goes."""

    id: str
    category: str
    family: str
    index: int
    split: str
    seed_words: tuple[int, ...]


def stratified_split(n: int, shares: tuple[float, float, float], rng: np.random.Generator) -> list[str]:
    """Split labels for n items of one stratum: a seeded permutation cut by shares."""
    n_train = int(round(shares[0] * n))
    n_val = int(round(shares[1] * n))
    order = rng.permutation(n)
    out = [""] * n
    for rank, i in enumerate(order):
        out[i] = SPLITS[0] if rank < n_train else SPLITS[1] if rank < n_train + n_val else SPLITS[2]
    return out


def plan_parts(config: BuildConfig) -> list[PartTask]:
    """Every part of the build, in a fixed order: categories, then index."""
    from generators import families_for

    tasks: list[PartTask] = []
    for c, category in enumerate(CATEGORIES):
        fams = families_for(category)
        splits = stratified_split(config.per_category, config.split, np.random.default_rng([config.seed, c, 999]))
        for j in range(config.per_category):
            fam = fams[j % len(fams)]
            tasks.append(PartTask(f"{category}-{j:04d}", category, fam.name, j, splits[j], (config.seed, c, j)))
    return tasks


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(x).items()}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def build_part(task: PartTask, config: BuildConfig, out_dir: str) -> dict[str, Any]:
    """Build, sample, measure and label one part; write it atomically.

    Returns a small summary (id, split, labels, seconds) for the manifest.
    """
    from safetensors.numpy import save_file

    from paramcad.parts import make_part
    from paramcad.sampling import sample_surface, tessellate
    from paramcad.spec.labels import labels_to_vector

    t0 = time.perf_counter()
    part = make_part(task.family, (*task.seed_words, 0))
    t_part = time.perf_counter()
    vertices, faces = tessellate(part.solid, deflection=config.deflection, angular=config.angular_deflection)
    rng = np.random.default_rng([*task.seed_words, 1])
    dense, dense_normals, _ = sample_surface(vertices, faces, config.dense_points, rng)
    points, normals, _ = sample_surface(vertices, faces, config.points, rng)
    t_sample = time.perf_counter()
    m = part.measurement
    meta = {
        "id": task.id, "category": task.category, "family": task.family, "split": task.split,
        "index": task.index, "seed_words": list(task.seed_words),
        "family_params": _jsonable(part.params), "features": _jsonable(part.features),
        "interfaces": _jsonable(list(part.interfaces)), "measurement": _jsonable(m.as_dict()),
        "labels": list(part.labels), "deflection": config.deflection,
    }
    arrays = {
        "points": points.astype(np.float32), "normals": normals.astype(np.float32),
        "dense": dense.astype(np.float32), "dense_normals": dense_normals.astype(np.float32),
        "params": m.to_array().astype(np.float64), "labels": labels_to_vector(part.labels),
    }
    parts = Path(out_dir) / "parts"
    with atomic_path(parts / f"{task.id}.safetensors") as tmp:
        save_file(arrays, str(tmp), metadata={"meta": json.dumps(meta, sort_keys=True)})
    if config.step:
        from paramcad.io.step import write_step

        write_step(part.solid, Path(out_dir) / "steps" / f"{task.id}.step", name=task.id, metadata=part.metadata())
    t_end = time.perf_counter()
    return {
        "id": task.id, "category": task.category, "family": task.family, "split": task.split,
        "labels": list(part.labels),
        "seconds": {**part.seconds, "sample": t_sample - t_part, "total": t_end - t0},
    }


def _summary_from_file(path: Path) -> dict[str, Any]:
    rec = read_part(path)
    return {"id": rec.id, "category": rec.category, "family": rec.family, "split": rec.split,
            "labels": list(rec.label_names), "seconds": None}


def _run_tasks(tasks: list[PartTask], config: BuildConfig, out_dir: str, workers: int,
               backend: Literal["process", "dask"], scheduler: str | None) -> Iterator[dict[str, Any]]:
    if not tasks:
        return
    if backend == "dask":
        try:
            from dask.distributed import Client, LocalCluster, as_completed
        except ImportError as exc:
            raise DatasetError("backend 'dask' needs the optional extra: pip install 'paramcad[dask]'") from exc
        cluster = None if scheduler else LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                      dashboard_address=None)
        client = Client(scheduler or cluster)
        try:
            futures = client.map(build_part, tasks, config=config, out_dir=out_dir, pure=False)
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return
    if workers <= 1:
        for t in tasks:
            yield build_part(t, config, out_dir)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed as cf_completed

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_worker_init) as pool:
        futures = [pool.submit(build_part, t, config, out_dir) for t in tasks]
        for fut in cf_completed(futures):
            yield fut.result()


def _worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def build_dataset(out_dir: str | Path, config: BuildConfig = BuildConfig(), workers: int | None = None,
                  backend: Literal["process", "dask"] = "process", scheduler: str | None = None,
                  progress: bool = True, limit: int | None = None) -> dict[str, Any]:
    """Build (or resume) a dataset under ``out_dir``; returns the manifest.

    workers : processes (default: all cores). backend : "process" (local pool)
    or "dask" (a LocalCluster, or the cluster at ``scheduler``).
    limit : build at most this many missing parts, then stop (for tests and
    staged builds); the manifest is only written once every part exists.
    """
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    build_json = out / "build.json"
    if build_json.is_file():
        previous = json.loads(build_json.read_text())
        if previous != config.identity():
            raise DatasetError(
                f"{out} holds a build with other settings ({previous}); use another directory or the same settings"
            )
    else:
        write_json_atomic(build_json, config.identity())
    tasks = plan_parts(config)
    parts_dir = out / "parts"
    done = {p.stem for p in parts_dir.glob("*.safetensors")} if parts_dir.is_dir() else set()
    todo = [t for t in tasks if t.id not in done]
    if limit is not None:
        todo = todo[:limit]
    workers = max(1, workers or os.cpu_count() or 1)
    t0 = time.perf_counter()
    fresh: dict[str, dict[str, Any]] = {}
    bar = tqdm(total=len(tasks), initial=len(done), desc="dataset", unit="part", disable=not progress)
    for summary in _run_tasks(todo, config, str(out), workers, backend, scheduler):
        fresh[summary["id"]] = summary
        bar.update(1)
    bar.close()
    wall = time.perf_counter() - t0
    missing = [t.id for t in tasks if t.id not in fresh and not (parts_dir / f"{t.id}.safetensors").is_file()]
    if missing:
        return {"complete": False, "built_now": len(fresh), "missing": len(missing)}
    summaries = [fresh.get(t.id) or _summary_from_file(parts_dir / f"{t.id}.safetensors") for t in tasks]
    manifest = _manifest(config, summaries)
    write_json_atomic(out / "timings.json", _timings(summaries, wall, workers, backend))
    write_json_atomic(out / "manifest.json", manifest)
    return manifest


def _manifest(config: BuildConfig, summaries: list[dict[str, Any]]) -> dict[str, Any]:
    freq = Counter(n for s in summaries for n in s["labels"])
    return {
        "format_version": FORMAT_VERSION,
        "config": config.identity(),
        "parameter_names": list(PARAMETER_NAMES),
        "label_names": list(LABEL_NAMES),
        "parts": [{k: s[k] for k in ("id", "category", "family", "split")} for s in summaries],
        "counts": {
            "total": len(summaries),
            "by_split": dict(Counter(s["split"] for s in summaries)),
            "by_family": dict(Counter(s["family"] for s in summaries)),
        },
        "label_frequency": {n: int(freq.get(n, 0)) for n in LABEL_NAMES},
    }


def _timings(summaries: list[dict[str, Any]], wall: float, workers: int, backend: str) -> dict[str, Any]:
    """Timing of the last (possibly resumed) run: kept out of the manifest so
    that the manifest's bytes depend only on the settings."""
    timed = [s["seconds"] for s in summaries if s["seconds"]]
    stage_mean = {k: float(np.mean([t[k] for t in timed])) for k in ("build", "measure", "sample", "total")} if timed else {}
    return {"wall_seconds": wall, "workers": workers, "backend": backend, "parts_built": len(timed),
            "mean_seconds_per_part": stage_mean}
