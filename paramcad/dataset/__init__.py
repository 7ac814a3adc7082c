"""The open dataset: build it from the part families, load it for training."""

from paramcad.dataset.build import BuildConfig, build_dataset, plan_parts
from paramcad.dataset.records import Dataset, PartRecord, load, read_part

__all__ = ["BuildConfig", "Dataset", "PartRecord", "build_dataset", "load", "plan_parts", "read_part"]
