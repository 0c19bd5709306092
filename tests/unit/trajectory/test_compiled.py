"""The compiled fast path (model.trajectory.compiled) against the plain modules: the whole training forward, loss and
every parameter gradient within 1e-5 (float64, as test_fast_path), on batches of two sizes (the compiled graphs have
a dynamic row count). Compiling takes minutes on two cores, so one model covers every compiled function (three
temporal CNNs and the polyline encoder), and the batches are large enough (24 and 30 targets) that every row-padded
product (model.row_invariant) takes the same branch in both, so each function compiles once."""

import pytest
import torch

from model.data.batch import SampleConfig
from model.trajectory.blocks import TempCNN
from model.trajectory.bundle import init_model
from model.trajectory.compiled import compile_fast_path, compiler_missing, uncompile
from model.trajectory.config import get_variant
from model.trajectory.cvae import set_fast_path
from model.trajectory.encoder import PolylineEncoder
from model.trajectory.losses import compute_loss
from model.trajectory.synthetic import synthetic_batch

pytestmark = pytest.mark.skipif(compiler_missing() is not None, reason="no C++ compiler for torch.compile")

SAMPLE = SampleConfig(max_neighbours=8, max_segments=12)


def _double(batch):
    return type(batch)(**{k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v
                          for k, v in vars(batch).items()})


def _loss_and_grads(model, batch):
    out = model(batch, torch.Generator().manual_seed(0))
    loss, _ = compute_loss(model.cfg, out, batch.fut_xy, batch.fut_mask)
    grads = torch.autograd.grad(loss, list(model.parameters()), allow_unused=True)
    return out.xy.detach(), loss.detach(), grads


def test_compiled_training_step_equals_the_plain_modules():
    model = init_model(get_variant("cuae_k6_compact"), 0).double().train()
    batches = [_double(synthetic_batch(b, torch.Generator().manual_seed(b), SAMPLE, neighbours=5, segments=7))
               for b in (24, 30)]
    set_fast_path(model, False)
    expected = [_loss_and_grads(model, batch) for batch in batches]
    set_fast_path(compile_fast_path(model), True)
    compiled = [m for m in model.modules() if isinstance(m, TempCNN | PolylineEncoder)]
    assert len(compiled) == 4 and all(m.compiled is not None for m in compiled)
    for batch, (xy0, loss0, g0) in zip(batches, expected, strict=True):
        xy1, loss1, g1 = _loss_and_grads(model, batch)
        torch.testing.assert_close(xy1, xy0, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(loss1, loss0, rtol=1e-5, atol=1e-5)
        for a, b in zip(g0, g1, strict=True):
            if a is not None:
                torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5 * max(1.0, float(a.abs().max())))
    uncompile(model)
    assert all(m.compiled is None for m in compiled)


def test_compile_without_a_compiler_says_why(monkeypatch):
    monkeypatch.setenv("PATH", "")
    monkeypatch.delenv("CXX", raising=False)
    model = init_model(get_variant("tiny"), 0)
    with pytest.raises(RuntimeError, match="C\\+\\+ compiler"):
        compile_fast_path(model)
    assert all(getattr(m, "compiled", None) is None for m in model.modules())
