"""The shipped label classifier: loading, and 50 label probabilities for a cloud.

``classify_points(points)`` -> (50,) probabilities in dictionary order
(``paramcad.LABEL_NAMES``). The structured geometric vector is computed once
from the cloud (at most 2,048 points); the PointNet++ encoder sees
``points``-point random subsets (the training augmentation), ``votes`` of
them with fixed seeds, and the probabilities are averaged.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.errors import FileFormatError, PointCloudError
from paramcad.semantics.features import FEATURE_NAMES, FeatureConfig, primitive_features
from paramcad.semantics.weights import WEIGHTS_ROOT, load_weights

__all__ = ["CLASSIFIER_KIND", "DEFAULT_CLASSIFIER_DIR", "Classifier", "load_classifier", "classify",
           "classify_points", "model_arrays"]

CLASSIFIER_KIND = "paramcad.semantics.classifier"
DEFAULT_CLASSIFIER_DIR = WEIGHTS_ROOT / "classifier"


def model_arrays(model: Any) -> dict[str, np.ndarray]:
    """state_dict of a LabelClassifier as float32 numpy arrays."""
    return {k: v.detach().cpu().numpy().astype(np.float32).copy() for k, v in model.state_dict().items()}


class Classifier:
    """A loaded LabelClassifier with its feature settings."""

    def __init__(self, model: Any, feature_config: FeatureConfig, points: int, config: dict[str, Any]) -> None:
        self.model, self.feature_config, self.points, self.config = model, feature_config, points, config

    def predict(self, clouds: list[np.ndarray], features: np.ndarray | None = None, votes: int = 4,
                seed: int = 0) -> np.ndarray:
        """(B, 50) probabilities for B clouds ((n_i, 3) mm each); ``features`` (B, F) if precomputed."""
        import torch

        if features is None:
            features = np.stack([primitive_features(c, self.feature_config) for c in clouds])
        rng = np.random.default_rng(seed)
        out = np.zeros((len(clouds), int(self.config["model"]["n_labels"])))
        with torch.no_grad():
            for _ in range(votes):
                xs = np.stack([c[rng.choice(len(c), self.points, replace=len(c) < self.points)] for c in clouds])
                logits = self.model(torch.as_tensor(xs, dtype=torch.float32),
                                    torch.as_tensor(features, dtype=torch.float32))
                out += torch.sigmoid(logits).double().numpy()
        return out / votes


def _build(arrays: dict[str, np.ndarray], config: dict[str, Any], where: str) -> Classifier:
    import torch

    from paramcad.semantics.pointnet2 import LabelClassifier, PointNet2Config

    if config.get("feature_names") != list(FEATURE_NAMES):
        raise FileFormatError(f"{where}: trained on another structured vector than features.FEATURE_NAMES")
    try:
        mc = PointNet2Config.from_dict(dict(config["model"]))
        fc = FeatureConfig(**config["feature_config"])
        model = LabelClassifier(mc)
        model.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in arrays.items()}, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise FileFormatError(f"{where}: weights do not fit the model in its config: {exc}") from exc
    model.eval()
    return Classifier(model, fc, int(config.get("points", 1024)), config)


def load_classifier(directory: str | Path | None = None) -> Classifier:
    """The classifier in ``directory`` (default: the shipped one); FileFormatError if bad."""
    if directory is None:
        return _default()
    d = Path(directory)
    return _build(*load_weights(d, CLASSIFIER_KIND), where=str(d))


@functools.lru_cache(maxsize=1)
def _default() -> Classifier:
    return _build(*load_weights(DEFAULT_CLASSIFIER_DIR, CLASSIFIER_KIND), where=str(DEFAULT_CLASSIFIER_DIR))


def classify(points: Any, weights: str | Path | None = None, votes: int = 4) -> np.ndarray:
    """(50,) label probabilities of one cloud (n, 3) mm, in ``paramcad.LABEL_NAMES`` order.

    weights : a classifier weights directory (default: the shipped one).
    votes : random 1,024-point subsets whose probabilities are averaged.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 64 or not np.isfinite(p).all():
        raise PointCloudError(f"points: expected at least 64 finite (n, 3) points, got shape {p.shape}")
    return load_classifier(weights).predict([p], votes=votes)[0]


classify_points = classify  # the name the CLI and tests use beside ``paramcad.classify``

