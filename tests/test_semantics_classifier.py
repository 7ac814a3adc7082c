"""PointNet++ pieces against slow references, training/resume, weight files, the shipped model."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from paramcad.errors import FileFormatError, PointCloudError  # noqa: E402
from paramcad.semantics.classifier import DEFAULT_CLASSIFIER_DIR, classify_points, load_classifier  # noqa: E402
from paramcad.semantics.pointnet2 import (LabelClassifier, PointNet2Config, ball_query,  # noqa: E402
                                          farthest_point_sample)
from paramcad.semantics.train_classifier import ClassifierTrainConfig, TrainData, train_classifier  # noqa: E402
from paramcad.spec.labels import LABEL_NAMES  # noqa: E402

TINY = PointNet2Config(sa1=(16, 0.4, 8, (16,)), sa2=(8, 0.8, 8, (16,)), global_mlp=(32,), feature_hidden=8,
                       head=(16, 16), n_labels=50)


def _fps_reference(x: np.ndarray, k: int) -> list[int]:
    chosen = [0]
    d = np.full(len(x), np.inf)
    for _ in range(k - 1):
        d = np.minimum(d, ((x - x[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_slow_reference() -> None:
    x = np.random.default_rng(0).normal(size=(2, 200, 3))
    got = farthest_point_sample(torch.tensor(x), 20).numpy()
    for b in range(2):
        assert got[b].tolist() == _fps_reference(x[b], 20)


def test_ball_query_neighbours_inside_radius() -> None:
    rng = np.random.default_rng(1)
    x = torch.tensor(rng.random((1, 300, 3)))
    centres = x[:, :10]
    idx = ball_query(x, centres, 0.2, 16)[0].numpy()
    for s in range(10):
        d = np.linalg.norm(x[0].numpy()[idx[s]] - centres[0, s].numpy(), axis=1)
        assert (d <= 0.2 + 1e-12).all()
        inside = np.flatnonzero(np.linalg.norm(x[0].numpy() - centres[0, s].numpy(), axis=1) <= 0.2)
        assert len(set(idx[s])) == min(16, len(inside))  # every found slot is a distinct in-range point


def _toy(n: int, seed: int) -> TrainData:
    """Spheres (label 0 on) and flat squares (label 1 on); size in the structured vector."""
    rng = np.random.default_rng(seed)
    clouds, labels, feats = [], [], []
    for i in range(n):
        y = np.zeros(50, dtype=np.float32)
        if i % 2 == 0:
            v = rng.normal(size=(256, 3))
            c = 50 * v / np.linalg.norm(v, axis=1, keepdims=True)
            y[0] = 1
        else:
            c = np.column_stack([rng.uniform(-50, 50, (256, 2)), rng.normal(0, 0.5, 256)])
            y[1] = 1
        clouds.append(c.astype(np.float32))
        labels.append(y)
        feats.append(rng.normal(size=4).astype(np.float32))
    return TrainData(np.stack(clouds), np.stack(feats), np.stack(labels), tuple(map(str, range(n))))


def test_training_learns_and_resumes_exactly(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    data = _toy(16, 0)
    cfg = ClassifierTrainConfig(points=128, batch=8, steps=150, eval_every=50, save_every=50, lr=5e-3)
    full, curves = train_classifier(data, data, cfg, model_config=TINY, progress=False,
                                    state_dir=tmp_path / "a", out_dir=tmp_path / "w")
    assert curves["val_loss"][-1] < curves["val_loss"][0]
    full.eval()
    with torch.no_grad():
        logits = full(torch.from_numpy(data.clouds[:, :128]), torch.from_numpy(data.features))
    assert ((logits[:, :2] >= 0).numpy() == (data.labels[:, :2] > 0)).mean() >= 0.9  # sphere vs square
    half = ClassifierTrainConfig(points=128, batch=8, steps=150, eval_every=50, save_every=50, lr=5e-3,
                                 max_minutes=0.0)  # stops after its first step, state saved
    train_classifier(data, data, half, model_config=TINY, progress=False, state_dir=tmp_path / "b")
    assert json.loads((tmp_path / "b" / "state.json").read_text())["step"] == 1
    resumed, _ = train_classifier(data, data, cfg, model_config=TINY, progress=False, state_dir=tmp_path / "b")
    a, b = full.state_dict(), resumed.state_dict()
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    clf = load_classifier(tmp_path / "w")
    assert isinstance(clf.model, LabelClassifier)


def test_bad_classifier_files_raise(tmp_path: Path) -> None:
    d = tmp_path / "c"
    shutil.copytree(DEFAULT_CLASSIFIER_DIR, d)
    cfg = json.loads((d / "config.json").read_text())
    cfg["model"]["head"] = [64, 64]  # another architecture than the arrays
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(FileFormatError, match="do not fit"):
        load_classifier(d)
    shutil.copy(DEFAULT_CLASSIFIER_DIR / "config.json", d / "config.json")
    data = (d / "model.safetensors").read_bytes()
    (d / "model.safetensors").write_bytes(data[: len(data) // 2])  # truncated download
    with pytest.raises(FileFormatError):
        load_classifier(d)


def test_classify_rejects_bad_clouds() -> None:
    with pytest.raises(PointCloudError):
        classify_points(np.zeros((10, 3)))
    with pytest.raises(PointCloudError):
        classify_points(np.full((500, 3), np.nan))


def test_shipped_classifier_on_an_unseen_family_part() -> None:
    """A motor can built from a seed outside the dataset: its sure labels come out."""
    from paramcad.parts import make_part
    from paramcad.sampling import sample_surface, tessellate

    part = make_part("motor_can", 987654)
    vertices, faces = tessellate(part.solid)[:2]
    points, _, _ = sample_surface(vertices, faces, 2048, np.random.default_rng(0))
    probs = classify_points(points)
    assert probs.shape == (50,) and ((probs >= 0) & (probs <= 1)).all()
    truth = set(part.labels)
    pred = {n for n, p in zip(LABEL_NAMES, probs) if p >= 0.5}
    agree = np.mean([(n in pred) == (n in truth) for n in LABEL_NAMES])
    assert agree >= 0.85, (sorted(pred ^ truth), agree)
    for name in ("revolved form", "hollow shell"):  # what every motor can is
        assert name in truth and probs[LABEL_NAMES.index(name)] > 0.5


def test_paramcad_classify_is_lazy_and_the_cli_prints_labels(tmp_path: Path) -> None:
    import subprocess
    import sys

    code = "import sys, paramcad; assert 'torch' not in sys.modules; f = paramcad.classify; print(f.__module__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "paramcad.semantics.classifier"
    from paramcad.io import write_point_cloud

    rng = np.random.default_rng(0)
    v = rng.normal(size=(2048, 3))
    path = write_point_cloud(tmp_path / "ball.ply", 60 * v / np.linalg.norm(v, axis=1, keepdims=True))
    res = subprocess.run([sys.executable, "-m", "paramcad.cli", "classify", str(path), "--all"],
                         capture_output=True, text=True, check=True)
    probs = json.loads(res.stdout)
    assert list(probs) == list(LABEL_NAMES) and all(0 <= p <= 1 for p in probs.values())
