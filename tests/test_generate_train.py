"""Training loop: a tiny model learns, resumes exactly after a stop, refuses mismatched state, runs under torchrun."""

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from paramcad.generate import DenoiserConfig, load_checkpoint
from paramcad.generate.checkpoint import CheckpointError
from paramcad.generate.train import TrainConfig, _BatchOrder, _check_resume, _lr_at, load_train_data, train
from paramcad.generate.train_state import STATE_NAME

TINY = DenoiserConfig(width=16, latent_width=32, n_latents=8, latent_layers=1, latent_heads=2, cond_dim=32,
                      cond_hidden=32, cond_heads=2, cond_head_dim=8, time_dim=16)


def _cfg(data, out, **kw) -> TrainConfig:
    base = dict(data=str(data), out=str(out), max_steps=6, batch_size=2, points=128, warmup_steps=2,
                val_every=6, val_parts=2, val_sample_steps=3, checkpoint_every=3, log_every=2,
                cons_start=0, aux_t_max=1000, cons_t_max=1000, cons_every=2, cons_batch=2, model=TINY,
                num_threads=1,
                val_split="test")
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def data_dir(small_dataset):
    root, manifest = small_dataset
    splits = {p["split"] for p in manifest["parts"]}
    assert {"train", "test"} <= splits  # 2 parts a category: no val split, so validate on test
    return root


def test_training_writes_state_history_curves_and_a_loadable_ema_checkpoint(data_dir, tmp_path):
    r = train(_cfg(data_dir, tmp_path / "run"), progress=False)
    assert r.steps == 6 and not r.stopped_early
    hist = json.loads(r.history.read_text())
    rows = [h for h in hist if "loss" in h]
    assert [h["step"] for h in rows] == [2, 4, 6]
    assert all(np.isfinite(h["loss"]) and h["loss"] > 0 for h in rows)
    assert any("cons" in h for h in rows) and any("cd" in h for h in rows)  # all three terms were taken
    val = [h for h in hist if "val_mse" in h]
    assert len(val) == 1 and np.isfinite(val[0]["val_mse"]) and "val_dev_length" in val[0]
    assert (tmp_path / "run" / "curves.png").stat().st_size > 1000
    ck = load_checkpoint(r.checkpoint)
    assert ck.config == TINY and ck.metadata["steps"] == 6 and ck.metadata["final"] is True
    x = torch.randn(1, 64, 3)
    assert torch.isfinite(ck.model(x, 10, None)).all()


def test_tiny_model_loss_decreases(data_dir, tmp_path):
    cfg = _cfg(data_dir, tmp_path / "run", max_steps=60, batch_size=4, lr=3e-3, w_cd=0.0, w_cons=0.0,
               val_every=1000, checkpoint_every=1000, log_every=10)
    hist = [h for h in json.loads(train(cfg, progress=False).history.read_text()) if "mse" in h]
    assert hist[-1]["mse"] < 0.6 * hist[0]["mse"]


def test_resume_after_a_stop_continues_exactly(data_dir, tmp_path):
    straight = train(_cfg(data_dir, tmp_path / "a"), progress=False)
    # stop after the first step (time limit 0 s), then rerun without the limit
    first = train(_cfg(data_dir, tmp_path / "b", time_limit_s=0.0), progress=False)
    assert first.stopped_early and first.steps == 1
    resumed = train(_cfg(data_dir, tmp_path / "b"), progress=False)
    assert resumed.steps == 6
    a, b = load_checkpoint(straight.checkpoint), load_checkpoint(resumed.checkpoint)
    for (k, va), vb in zip(a.model.state_dict().items(), b.model.state_dict().values()):
        torch.testing.assert_close(va, vb, rtol=0, atol=0, msg=k)


def test_resume_with_other_settings_or_a_corrupt_state_is_refused(data_dir, tmp_path):
    out = tmp_path / "run"
    train(_cfg(data_dir, out, max_steps=2), progress=False)
    with pytest.raises(CheckpointError, match="other settings.*lr"):
        train(_cfg(data_dir, out, max_steps=4, lr=5e-4), progress=False)
    with pytest.raises(CheckpointError, match="other settings.*input_perturbation"):
        train(_cfg(data_dir, out, max_steps=4, input_perturbation=0.1), progress=False)
    # an explicitly allowed change is accepted and recorded
    r = train(_cfg(data_dir, out, max_steps=4, lr=5e-4), progress=False, allow_changes={"lr"})
    assert r.steps == 4
    assert {"step": 2, "changed": {"lr": [1e-3, 5e-4]}} in json.loads(r.history.read_text())
    state = out / STATE_NAME
    state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        train(_cfg(data_dir, out, max_steps=6, lr=5e-4), progress=False)


def test_a_run_written_before_a_field_existed_resumes_with_its_default(tmp_path):
    """A state whose config lacks a later field (input_perturbation) was trained with the default."""
    cfg = _cfg(tmp_path, tmp_path / "run")
    old = {k: v for k, v in cfg.to_dict().items() if k != "input_perturbation"}
    assert _check_resume(old, cfg, tmp_path / STATE_NAME) == []
    with pytest.raises(CheckpointError, match="input_perturbation"):
        _check_resume(old, replace(cfg, input_perturbation=0.1), tmp_path / STATE_NAME)


def test_training_with_input_perturbation_runs_and_learns(data_dir, tmp_path):
    cfg = _cfg(data_dir, tmp_path / "run", max_steps=60, batch_size=4, lr=3e-3, w_cd=0.0, w_cons=0.0,
               val_every=1000, checkpoint_every=1000, log_every=10, input_perturbation=0.1)
    r = train(cfg, progress=False)
    hist = [h for h in json.loads(r.history.read_text()) if "mse" in h]
    assert hist[-1]["mse"] < 0.6 * hist[0]["mse"]
    assert load_checkpoint(r.checkpoint).metadata["train_config"]["input_perturbation"] == 0.1


def test_training_with_the_v_weighting_runs_and_is_recorded(data_dir, tmp_path):
    """loss_weighting="v" trains (finite, falling loss on the weighted scale) and the run's
    checkpoint records the setting; the plain eps-MSE is what validation reports."""
    cfg = _cfg(data_dir, tmp_path / "run", max_steps=40, batch_size=4, lr=3e-3, w_cd=0.0, w_cons=0.0,
               val_every=40, checkpoint_every=1000, log_every=10, loss_weighting="v", max_loss_weight=100.0)
    r = train(cfg, progress=False)
    hist = json.loads(r.history.read_text())
    rows = [h for h in hist if "mse" in h]
    assert all(np.isfinite(h["mse"]) for h in rows) and rows[-1]["mse"] < rows[0]["mse"]
    assert any("val_mse" in h and np.isfinite(h["val_mse"]) for h in hist)
    tc = load_checkpoint(r.checkpoint).metadata["train_config"]
    assert tc["loss_weighting"] == "v" and tc["max_loss_weight"] == 100.0


def test_init_from_a_checkpoint_fine_tunes_and_keeps_new_tensors(data_dir, tmp_path):
    """A v1-style (no local block) run initialises a run with local blocks; then training and resume as usual."""
    from paramcad.generate.model import Denoiser
    from paramcad.generate.schedulers import DDPMScheduler
    from paramcad.generate.train import init_from_checkpoint

    src = train(_cfg(data_dir, tmp_path / "v1", max_steps=3, model=replace(TINY, local_blocks=0)), progress=False)
    v1 = load_checkpoint(src.checkpoint).model
    v2cfg = replace(TINY, local_blocks=1, local_k=8)
    # the copy itself: shared tensors from the checkpoint, new ones untouched, the v1 function
    m = Denoiser(v2cfg)
    fresh = {k: v.clone() for k, v in m.state_dict().items()}
    rec = init_from_checkpoint(m, src.checkpoint, DDPMScheduler())
    assert rec["new_tensors"] and all(k.startswith("local.") for k in rec["new_tensors"])
    assert rec["init_steps"] == 3 and rec["loaded_tensors"] == len(v1.state_dict())
    for k, v in m.state_dict().items():
        torch.testing.assert_close(v, v1.state_dict()[k] if k in v1.state_dict() else fresh[k], rtol=0, atol=0)
    x = torch.randn(1, 64, 3)
    with torch.no_grad():
        assert torch.equal(m.eval()(x, 10, None), v1(x, 10, None))
    # a run from it: the init is recorded, the first loss is the fine-tuned model's, and it trains
    cfg = _cfg(data_dir, tmp_path / "v2", model=v2cfg, init_from=str(src.checkpoint))
    r = train(cfg, progress=False)
    hist = json.loads(r.history.read_text())
    assert hist[0]["step"] == 0 and hist[0]["init_from"] == str(src.checkpoint)
    assert hist[0]["new_tensors"] == rec["new_tensors"]
    ck = load_checkpoint(r.checkpoint)
    assert ck.config == v2cfg and ck.metadata["train_config"]["init_from"] == str(src.checkpoint)
    assert ck.metadata["init"] == {"init_from": str(src.checkpoint), "init_steps": 3,
                                   "init_sha256": rec["init_sha256"]}
    assert any(float(v.abs().max()) > 0 for k, v in ck.model.state_dict().items() if k.startswith("local.") and "out" in k)
    # resume: a stopped init_from run continues from its state exactly as an uninterrupted one
    first = train(replace(cfg, out=str(tmp_path / "v2b"), time_limit_s=0.0), progress=False)
    assert first.stopped_early
    resumed = train(replace(cfg, out=str(tmp_path / "v2b")), progress=False)
    b = load_checkpoint(resumed.checkpoint)
    for k, va in ck.model.state_dict().items():
        torch.testing.assert_close(va, b.model.state_dict()[k], rtol=0, atol=0, msg=k)
    assert sum("init_from" in h for h in json.loads(resumed.history.read_text())) == 1


def test_init_from_a_mismatched_checkpoint_is_refused(data_dir, tmp_path):
    from paramcad.generate.model import Denoiser
    from paramcad.generate.schedulers import DDPMScheduler
    from paramcad.generate.train import init_from_checkpoint

    src = train(_cfg(data_dir, tmp_path / "v1", max_steps=1, model=replace(TINY, local_blocks=1)), progress=False)
    with pytest.raises(CheckpointError, match="shape"):
        init_from_checkpoint(Denoiser(replace(TINY, width=24, local_blocks=1)), src.checkpoint, DDPMScheduler())
    with pytest.raises(CheckpointError, match="lacks.*local"):  # the checkpoint has tensors the model has not
        init_from_checkpoint(Denoiser(replace(TINY, local_blocks=0)), src.checkpoint, DDPMScheduler())
    with pytest.raises(CheckpointError, match="coord_scale_mm"):
        init_from_checkpoint(Denoiser(replace(TINY, local_blocks=1, coord_scale_mm=50.0)), src.checkpoint,
                             DDPMScheduler())
    with pytest.raises(CheckpointError, match="noise schedule"):
        init_from_checkpoint(Denoiser(replace(TINY, local_blocks=1)), src.checkpoint, DDPMScheduler(beta_end=0.03))
    with pytest.raises(CheckpointError, match="does not exist"):
        train(_cfg(data_dir, tmp_path / "x", init_from=str(tmp_path / "nowhere")), progress=False)


def test_batch_order_is_a_permutation_per_epoch_and_lr_schedule_shape():
    order = _BatchOrder(5, seed=3)
    epoch0 = order.take(0, 5).tolist()
    assert sorted(epoch0) == [0, 1, 2, 3, 4]
    assert order.take(3, 4).tolist()[:2] == epoch0[3:]
    cfg = TrainConfig(data="d", out="o", max_steps=100, warmup_steps=10, lr=1e-3, lr_min=1e-5)
    lrs = [_lr_at(cfg, s) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:])) and lrs[-1] == pytest.approx(1e-5, rel=0.05)


def test_bad_config_and_missing_split_raise(data_dir):
    from paramcad.errors import DatasetError, SpecError

    with pytest.raises(SpecError, match="batch_size"):
        TrainConfig(data="d", out="o", batch_size=0)
    with pytest.raises(SpecError, match="ema_decay"):
        TrainConfig(data="d", out="o", ema_decay=1.0)
    with pytest.raises(SpecError, match="loss_weighting"):
        TrainConfig(data="d", out="o", loss_weighting="x0")
    with pytest.raises(SpecError, match="max_loss_weight"):
        TrainConfig(data="d", out="o", loss_weighting="v", max_loss_weight=0.5)
    with pytest.raises(DatasetError):
        load_train_data(data_dir / "nope", "train")
    with pytest.raises(SpecError, match="unknown TrainConfig"):
        TrainConfig.from_dict({"data": "d", "out": "o", "bogus": 1})
    assert TrainConfig.from_dict(_cfg(data_dir, "o").to_dict()) == _cfg(data_dir, "o")


def test_torchrun_two_processes_gloo(data_dir, tmp_path):
    cfg = replace(_cfg(data_dir, tmp_path / "ddp", max_steps=4, checkpoint_every=2, val_every=4))
    cfg_file = tmp_path / "cfg.json"
    d = cfg.to_dict()
    d.pop("data"), d.pop("out")
    cfg_file.write_text(json.dumps(d))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "paramcad.cli", "train", "--data", str(data_dir), "--out", str(tmp_path / "ddp"),
           "--config", str(cfg_file), "--quiet"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ck = load_checkpoint(tmp_path / "ddp" / "ema")
    assert ck.metadata["world_size"] == 2 and ck.metadata["steps"] == 4
