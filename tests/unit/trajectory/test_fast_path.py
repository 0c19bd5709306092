"""The fast training path (channels-last matmul CNN, folded GAT scores, arg-max pool, loop-free bicycle unroll)
against the plain modules it replaces: outputs and gradients within 1e-5 on random batches.

Gradients are compared in float64, where they show the maths (the two paths agree to ~1e-12): in float32 both
paths carry rounding noise of their own in gradients that cancel to ~0 (e.g. a bias in front of a GroupNorm), and
comparing noise with noise says nothing. Outputs are compared in float32 too."""

import pytest
import torch

from model.data.batch import SampleConfig
from model.kinematics import rollout, rollout_parallel
from model.trajectory.blocks import TempCNN
from model.trajectory.bundle import init_model
from model.trajectory.config import get_variant
from model.trajectory.cvae import set_fast_path
from model.trajectory.decoder import gru_step
from model.trajectory.encoder import StarGAT
from model.trajectory.losses import compute_loss
from model.trajectory.synthetic import synthetic_batch

TOL = dict(rtol=1e-5, atol=1e-5)


def _both(module, fn):
    """fn(module) with the fast flag off, then on -> two results."""
    out = []
    for fast in (False, True):
        set_fast_path(module, fast)
        out.append(fn(module))
    return out


@pytest.mark.parametrize("length", [10, 9, 5, 2, 1])
def test_temporal_cnn_outputs_and_gradients(length):
    torch.manual_seed(0)
    cnn = TempCNN(3, (16, 32, 64), 64).double()
    x = torch.randn(37, length, 3, dtype=torch.float64, requires_grad=True)

    def run(m):
        y = m(x)
        return (y.detach(), *torch.autograd.grad(y.square().sum(), [x, *m.parameters()]))

    ref, fast = _both(cnn, run)
    for a, b in zip(ref, fast, strict=True):
        torch.testing.assert_close(b, a, **TOL)


def test_star_gat_outputs_and_gradients():
    torch.manual_seed(1)
    gat = StarGAT(24, 6, 4, concat=True).double()
    centre = torch.randn(11, 24, dtype=torch.float64, requires_grad=True)
    outer = torch.randn(11, 9, 24, dtype=torch.float64, requires_grad=True)
    mask = torch.rand(11, 9) > 0.3
    mask[:, 0] = True

    def run(m):
        c, o = m(centre, outer, mask)
        loss = c.square().sum() + (o.square() * mask[..., None]).sum()
        return (c.detach(), o.detach(), *torch.autograd.grad(loss, [centre, outer, *m.parameters()]))

    ref, fast = _both(gat, run)
    for a, b in zip(ref, fast, strict=True):
        torch.testing.assert_close(b, a, **TOL)


def test_parallel_rollout_equals_the_step_loop():
    g = torch.Generator().manual_seed(2)
    actions = (torch.randn(64, 30, 2, generator=g) * torch.tensor([3.0, 0.3])).double().requires_grad_()
    v0, length = (torch.rand(64, generator=g) * 20).double(), (3 + 2 * torch.rand(64, generator=g)).double()
    ref, par = rollout(actions, v0, length), rollout_parallel(actions, v0, length)
    for a, b in zip(ref, par, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-12, atol=1e-12)
    ga = torch.autograd.grad(sum(t.square().sum() for t in ref), actions)[0]
    gb = torch.autograd.grad(sum(t.square().sum() for t in par), actions)[0]
    torch.testing.assert_close(gb, ga, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("layers", [1, 2])
def test_gru_step_equals_nn_gru_in_outputs_and_gradients(layers):
    """The decoder's looped GRU as plain products (the zero first state's product skipped) against nn.GRU."""
    torch.manual_seed(3)
    for dtype in (torch.float32, torch.float64):
        gru = torch.nn.GRU(24, 24, num_layers=layers, batch_first=True).to(dtype)
        x0 = torch.randn(70, 24, dtype=dtype, requires_grad=True)
        outs = []
        for fast in (False, True):
            x, hidden = x0, None
            for _ in range(3):  # looped on its own output, the hidden state carried
                if fast:
                    hidden = gru_step(gru, x, hidden)
                    x = hidden[-1]
                else:
                    out, hidden = gru(x[:, None], hidden)
                    x = out[:, 0]
            outs.append((x.detach(), *torch.autograd.grad(x.square().sum(), [x0, *gru.parameters()])))
        ref, fast = outs
        # ATen's GRU cell, operation for operation: float32 differs only where the BLAS blocks a product otherwise
        tol = dict(rtol=1e-6, atol=1e-6) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(fast[0], ref[0], **tol)
        if dtype == torch.float64:
            for a, b in zip(ref[1:], fast[1:], strict=True):
                torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("variant", ["cvae_k6_compact", "cuae_clusters_compact", "gmm_cuae_compact", "tiny"])
def test_whole_model_loss_and_gradients(variant):
    """The training forward, loss and every parameter gradient of whole models (float64 to see the maths)."""
    model = init_model(get_variant(variant), 0).double().train()
    batch = synthetic_batch(6, torch.Generator().manual_seed(3), SampleConfig(max_neighbours=8, max_segments=12))
    batch = type(batch)(**{k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v
                           for k, v in vars(batch).items()})

    def run(m):
        out = m(batch, torch.Generator().manual_seed(0))
        loss, _ = compute_loss(m.cfg, out, batch.fut_xy, batch.fut_mask)
        grads = torch.autograd.grad(loss, list(m.parameters()), allow_unused=True)
        return out.xy.detach(), loss.detach(), grads

    (xy0, loss0, g0), (xy1, loss1, g1) = _both(model, run)
    torch.testing.assert_close(xy1, xy0, **TOL)
    torch.testing.assert_close(loss1, loss0, **TOL)
    for a, b in zip(g0, g1, strict=True):
        if a is not None:
            torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5 * max(1.0, float(a.abs().max())))


def test_float32_outputs_agree():
    torch.manual_seed(4)
    cnn = TempCNN(3, (16, 32, 64), 64)
    x = torch.randn(50, 10, 3)
    ref, fast = _both(cnn, lambda m: m(x))
    torch.testing.assert_close(fast, ref, **TOL)
    model = init_model(get_variant("cuae_k6_compact"), 0).eval()
    batch = synthetic_batch(5, torch.Generator().manual_seed(5), SampleConfig(max_neighbours=8, max_segments=12))
    ref, fast = _both(model, lambda m: m.condition(batch))
    torch.testing.assert_close(fast, ref, **TOL)
