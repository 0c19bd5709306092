import torch

from model.trajectory.heads import GaussianHead, GMMHead


def test_gaussian_head_shapes():
    head = GaussianHead(10, (16, 16), 4).eval()
    d = head(torch.randn(3, 10))
    assert d.mu.shape == (3, 1, 4) and d.logvar.shape == (3, 1, 4) and d.log_w.shape == (3, 1)
    assert torch.equal(d.log_w, torch.zeros(3, 1))


def test_gmm_head_weights_are_normalised_and_components_distinct():
    head = GMMHead(10, (16, 16), 4, 3).eval()
    d = head(torch.randn(5, 10))
    assert d.mu.shape == (5, 3, 4) and d.components == 3
    assert torch.allclose(d.log_w.exp().sum(-1), torch.ones(5), atol=1e-6)
    assert not torch.allclose(d.mu[:, 0], d.mu[:, 1])
