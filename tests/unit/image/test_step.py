"""The fast image training step: its options, the bf16 conv stacks, mid-epoch resume and the throughput harness."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from model.image.configs import get_config
from model.image.cvae import ConditionalImageVAE
from model.image.digits import load_digits_set
from model.image.networks import init_weights, set_conv_precision
from model.image.step import FAST, REFERENCE, StepConfig, measure_throughput
from model.image.train import train


def test_step_config_rejects_bad_values():
    with pytest.raises(ValueError, match="precision"):
        StepConfig(precision="fp16")
    with pytest.raises(ValueError, match="threads"):
        StepConfig(threads=0)


def _model(seed: int = 0) -> ConditionalImageVAE:
    cfg = get_config("image_digits_cuae")
    return init_weights(ConditionalImageVAE(cfg.model), torch.Generator().manual_seed(seed)).eval()


def test_bf16_conv_stacks_stay_close_to_float32_and_return_float32():
    model = _model()
    x, a = torch.rand(4, 3, 64, 64), (torch.rand(4, 40) < 0.5).float()
    with torch.no_grad():
        mu32, _ = model.posterior(x, a)
        img32 = model.decode(mu32, a)
        set_conv_precision(model, torch.bfloat16)
        mu16, _ = model.posterior(x, a)
        img16 = model.decode(mu32, a)
    assert mu16.dtype == torch.float32 and img16.dtype == torch.float32
    assert torch.allclose(img16, img32, atol=0.05)
    assert float((mu16 - mu32).abs().max()) < 0.1 * float(mu32.abs().max()) + 1e-3


def _cfg(**kw):
    c = get_config("image_digits_cuae")
    c.epochs, c.batch_size, c.seed = 1, 8, 3
    return replace(c, **kw)


def test_fast_step_trains_and_hands_back_a_float32_model():
    data = load_digits_set("train", max_samples=32)
    state = train(_cfg(step=replace(FAST, threads=1)), data)
    assert state.epoch == 1 and torch.isfinite(torch.tensor(state.history[-1]["loss"]))
    assert state.model.encoder.conv_dtype is None and state.model.decoder.conv_dtype is None


def test_mid_epoch_resume_matches_an_unbroken_run(tmp_path):
    data, valid = load_digits_set("train", max_samples=32), load_digits_set("valid", max_samples=16)
    kw = {"eval_every_batches": 1, "valid_images": 16}
    full = train(_cfg(**kw), data, valid_set=valid)
    broken = train(_cfg(seconds_budget=0.0, **kw), data, out_dir=tmp_path, valid_set=valid)
    assert broken.epoch == 0 and broken.batch_in_epoch == 1  # stopped after the first batch, mid-epoch
    resumed = train(_cfg(**kw), data, out_dir=tmp_path, resume=True, valid_set=valid)
    assert resumed.epoch == 1 and resumed.history[-1]["batches"] == 4
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), k
    assert resumed.history[-1]["loss"] == pytest.approx(full.history[-1]["loss"], rel=1e-6)
    assert [p["valid_loss"] for p in resumed.curve] == pytest.approx([p["valid_loss"] for p in full.curve], rel=1e-5)


def test_throughput_harness_reports_each_recipe():
    data = load_digits_set("train", max_samples=16)
    res = measure_throughput(
        _model, {"reference": REFERENCE, "fast": replace(FAST, threads=1)}, data.images, data.attrs, 8, 1
    )
    assert set(res) == {"reference", "fast"}
    assert all(r["samples_per_s"] > 0 for r in res.values())
    assert res["fast"]["step"]["precision"] == "bf16"
