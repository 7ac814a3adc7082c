"""Checkpoints: bit-exact round trip, no unpickling, every corruption a named CheckpointError."""

import json
import pickle

import pytest
import torch
from safetensors.torch import load_file, save_file

from paramcad.errors import ParamCadError
from paramcad.generate.checkpoint import (CONFIG_NAME, WEIGHTS_NAME, CheckpointError, load_checkpoint,
                                          read_checkpoint_config, save_checkpoint)
from paramcad.generate.conditioning import Condition
from paramcad.generate.model import Denoiser, DenoiserConfig
from paramcad.generate.schedulers import DDIMScheduler, DDPMScheduler

TINY = DenoiserConfig(width=32, latent_width=32, n_latents=8, latent_layers=2, latent_heads=2, cond_dim=32,
                      cond_hidden=32, cond_heads=4, cond_head_dim=8, time_dim=32, coord_scale_mm=150.0)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(seed=0, cfg=TINY):
    torch.manual_seed(seed)
    m = Denoiser(cfg)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return m.eval()


@pytest.fixture
def saved(tmp_path):
    m = _model()
    folder = save_checkpoint(tmp_path / "ckpt", m, DDPMScheduler(beta_end=0.015),
                             metadata={"steps": 1234, "seed": 7, "dataset": "toy", "loss": 0.125})
    return m, folder


def test_round_trip_is_bit_exact(saved):
    m, folder = saved
    assert sorted(p.name for p in folder.iterdir()) == [CONFIG_NAME, WEIGHTS_NAME]  # no temp files left
    ck = load_checkpoint(folder)
    assert ck.config == m.config and ck.coord_scale_mm == 150.0
    assert isinstance(ck.scheduler, DDPMScheduler) and ck.scheduler.config["beta_end"] == 0.015
    assert ck.metadata == {"steps": 1234, "seed": 7, "dataset": "toy", "loss": 0.125}
    assert not ck.model.training
    for k, v in m.state_dict().items():
        assert torch.equal(ck.model.state_dict()[k], v), k
    x = torch.randn(2, 77, 3)
    c = Condition.from_raw([[200.0] + [float("nan")] * 5, [float("nan")] * 6], ["vehicle", None])
    with torch.no_grad():
        assert torch.equal(ck.model(x, torch.tensor([5, 900]), c), m(x, torch.tensor([5, 900]), c))
    cfg = read_checkpoint_config(folder)
    assert cfg["model_config"]["coord_scale_mm"] == 150.0 and cfg["scheduler"]["class"] == "DDPMScheduler"


def test_resave_overwrites_and_ddim_scheduler_round_trips(saved, tmp_path):
    _, folder = saved
    m2 = _model(seed=3)
    save_checkpoint(folder, m2, DDIMScheduler(timestep_spacing="leading"))
    ck = load_checkpoint(folder)
    assert isinstance(ck.scheduler, DDIMScheduler) and ck.scheduler.timestep_spacing == "leading"
    assert torch.equal(ck.model.head.weight, m2.head.weight) and ck.metadata == {}


def test_loading_never_unpickles(saved, monkeypatch):
    _, folder = saved

    def boom(*a, **k):
        raise AssertionError("unpickling attempted")

    monkeypatch.setattr(torch, "load", boom)
    monkeypatch.setattr(pickle, "load", boom)
    monkeypatch.setattr(pickle, "loads", boom)
    monkeypatch.setattr(pickle, "Unpickler", boom)
    load_checkpoint(folder)


def _expect(folder, *fragments):
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(folder)
    msg = str(err.value)
    for f in fragments:
        assert f in msg, msg
    assert isinstance(err.value, ParamCadError)
    return msg


@pytest.mark.parametrize("keep", [0, 7, 100, 0.5, 0.999])
def test_truncated_weights(saved, keep):
    _, folder = saved
    w = folder / WEIGHTS_NAME
    data = w.read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else keep
    w.write_bytes(data[:n])
    _expect(folder, str(w))


def test_truncated_or_bad_config(saved):
    _, folder = saved
    c = folder / CONFIG_NAME
    text = c.read_text()
    c.write_text(text[: len(text) // 2])
    _expect(folder, str(c), "truncated")
    cfg = json.loads(text)
    for key, val, frag in (("format", "other", "format"), ("format_version", 99, "format_version"),
                           ("model_config", {**cfg["model_config"], "width": -1}, "width"),
                           ("model_config", {**cfg["model_config"], "depth": 3}, "depth"),
                           ("scheduler", {"class": "Euler", "config": {}}, "Euler"),
                           ("weights", {**cfg["weights"], "file": "../x.safetensors"}, "plain file name")):
        c.write_text(json.dumps({**cfg, key: val}))
        _expect(folder, str(c), frag)


def test_missing_files(saved, tmp_path):
    _, folder = saved
    _expect(tmp_path / "nope", "does not exist")
    (folder / WEIGHTS_NAME).unlink()
    _expect(folder, WEIGHTS_NAME, "missing")
    (folder / CONFIG_NAME).unlink()
    _expect(folder, CONFIG_NAME, "missing")


def test_missing_and_unexpected_tensor(saved):
    _, folder = saved
    w = folder / WEIGHTS_NAME
    tensors = load_file(str(w))
    gone = dict(tensors)
    del gone["head.weight"]
    save_file(gone, str(w))
    _expect(folder, str(w), "head.weight", "lack")
    save_file({**tensors, "extra.bias": torch.zeros(3)}, str(w))
    _expect(folder, str(w), "extra.bias", "unexpected")


def test_shape_mismatch_names_tensor(saved, tmp_path):
    m, folder = saved
    other = save_checkpoint(tmp_path / "wide", _model(cfg=DenoiserConfig(**{**TINY.to_dict(), "width": 48})),
                            DDPMScheduler())
    # weights of a wider model under this config
    (folder / WEIGHTS_NAME).write_bytes((other / WEIGHTS_NAME).read_bytes())
    msg = _expect(folder, str(folder / WEIGHTS_NAME), "has shape", CONFIG_NAME)
    assert "'" in msg  # the tensor name is quoted


def test_config_weights_mismatch_same_shapes(saved, tmp_path):
    _, folder = saved
    other = save_checkpoint(tmp_path / "other", _model(seed=9), DDPMScheduler())
    (folder / WEIGHTS_NAME).write_bytes((other / WEIGHTS_NAME).read_bytes())
    _expect(folder, "sha256", "different saves", str(folder / WEIGHTS_NAME))


def test_flipped_byte_in_data_is_caught(saved):
    _, folder = saved
    w = folder / WEIGHTS_NAME
    data = bytearray(w.read_bytes())
    data[-5] ^= 0x01
    w.write_bytes(bytes(data))
    _expect(folder, "sha256")


def test_non_finite_and_non_float_tensors(saved):
    _, folder = saved
    w = folder / WEIGHTS_NAME
    tensors = load_file(str(w))
    bad = {**tensors, "head.bias": torch.full_like(tensors["head.bias"], float("nan"))}
    save_file(bad, str(w))
    _expect(folder, "head.bias", "non-finite")
    save_file({**tensors, "head.bias": torch.zeros(3, dtype=torch.int32)}, str(w))
    _expect(folder, "head.bias", "dtype")


def test_save_rejects_bad_arguments(tmp_path):
    m = _model()
    with pytest.raises(CheckpointError, match="JSON"):
        save_checkpoint(tmp_path / "c", m, DDPMScheduler(), metadata={"when": object()})
    with pytest.raises(CheckpointError, match="JSON"):
        save_checkpoint(tmp_path / "c", m, DDPMScheduler(), metadata={"loss": float("nan")})
    assert not (tmp_path / "c").exists()
    with pytest.raises(CheckpointError):
        save_checkpoint(tmp_path / "c", torch.nn.Linear(2, 2), DDPMScheduler())  # type: ignore[arg-type]
    with pytest.raises(CheckpointError):
        save_checkpoint(tmp_path / "c", m, object())  # type: ignore[arg-type]
