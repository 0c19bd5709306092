"""bfloat16 training products (TrainConfig.precision, set_train_precision): what is lowered, what stays float32.

The lowered forward is not the float32 one (bfloat16 keeps 8 significant bits), so these tests check where the
precision changes and that the result still trains: the outputs the loss reads are float32 and near the float32
forward, the gradients point the same way, eval mode is never lowered, and a run trains and exports float32 weights.
"""

import pytest
import torch
from safetensors.torch import load_file

from model.trajectory.bundle import init_model, load_bundle
from model.trajectory.config import TrainConfig, get_variant
from model.trajectory.cvae import set_fast_path, set_train_precision
from model.trajectory.inference import predict_modes
from model.trajectory.losses import compute_loss
from model.trajectory.synthetic import synthetic_batch
from model.trajectory.train import TrainOptions, train

from .conftest import SMALL, SyntheticSplit


def _model(precision: str, variant: str = "tiny"):
    model = set_fast_path(init_model(get_variant(variant), 0), True)
    return set_train_precision(model, precision).train()


def _forward_and_grads(model, batch):
    out = model(batch, torch.Generator().manual_seed(0))
    loss, _ = compute_loss(model.cfg, out, batch.fut_xy, batch.fut_mask)
    grads = torch.autograd.grad(loss, [p for p in model.parameters() if p.requires_grad], allow_unused=True)
    flat = torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1)
                      for g, p in zip(grads, model.parameters(), strict=True)])
    return out, loss, flat


@pytest.mark.parametrize("variant", ["tiny", "cuae_k6_compact"])
def test_lowered_forward_is_float32_near_the_float32_forward_and_its_gradients_agree(variant):
    batch = synthetic_batch(16, torch.Generator().manual_seed(3), SMALL)
    ref_out, ref_loss, ref_grad = _forward_and_grads(_model("float32", variant), batch)
    low_out, low_loss, low_grad = _forward_and_grads(_model("bfloat16", variant), batch)
    # what the loss reads is float32 (latent heads, unroll and loss are never lowered)
    assert low_out.xy.dtype == low_out.posterior.mu.dtype == low_out.prior.mu.dtype == torch.float32
    assert low_grad.dtype == torch.float32 and torch.isfinite(low_grad).all()
    # bfloat16 rounding of the products moves the decoded metres a little, not the trajectories
    scale = ref_out.xy.abs().max()
    assert (low_out.xy - ref_out.xy).abs().max() < 0.05 * scale
    assert torch.isclose(low_loss, ref_loss, rtol=0.05)
    cosine = torch.nn.functional.cosine_similarity(low_grad, ref_grad, dim=0)
    assert cosine > 0.95, f"gradient direction cosine {float(cosine):.3f}"


def test_eval_mode_is_never_lowered():
    batch = synthetic_batch(8, torch.Generator().manual_seed(4), SMALL)
    ref, low = _model("float32").eval(), _model("bfloat16").eval()
    with torch.no_grad():
        a, b = predict_modes(ref, batch), predict_modes(low, batch)
    assert torch.equal(a.xy, b.xy) and torch.equal(a.prob, b.prob)


def test_the_lowering_can_be_switched_off_again():
    batch = synthetic_batch(8, torch.Generator().manual_seed(5), SMALL)
    ref = _model("float32")
    back = set_train_precision(_model("bfloat16"), "float32")
    a = ref(batch, torch.Generator().manual_seed(0)).xy
    b = back(batch, torch.Generator().manual_seed(0)).xy
    assert torch.equal(a, b)


def test_an_unknown_precision_is_refused_by_name():
    with pytest.raises(ValueError, match="train.precision"):
        TrainConfig(precision="float16")


def test_a_bfloat16_run_trains_and_exports_float32_weights(tmp_path):
    opts = TrainOptions(progress=False, val_samples=16, device="cpu", epochs=3, precision="bfloat16")
    res = train(get_variant("tiny"), SyntheticSplit(64, 0), SyntheticSplit(16, 1), tmp_path, opts)
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < losses[0]
    weights = load_file(res.bundle / "weights.safetensors")
    assert {t.dtype for t in weights.values() if t.is_floating_point()} == {torch.float32}
    assert load_bundle(res.bundle).cfg.train.precision == "bfloat16"  # recorded with the run
    assert res.model is None or res.model.autocast_dtype is None  # the returned model is not lowered
