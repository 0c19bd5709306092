import torch

from model.trajectory.blocks import BNMLP, Res1d, TempCNN


def test_bnmlp_shapes_and_layer_order():
    mlp = BNMLP(10, (16, 8), 3)
    assert mlp(torch.randn(5, 10)).shape == (5, 3)
    kinds = [type(m).__name__ for m in mlp.net]
    assert kinds == ["Linear", "BatchNorm1d", "ReLU", "Linear", "BatchNorm1d", "ReLU", "Linear"]
    assert mlp.net[0].bias is None and mlp.net[-1].bias is not None


def test_res1d_stride_halves_length():
    x = torch.randn(4, 3, 10)
    assert Res1d(3, 8)(x).shape == (4, 8, 10)
    assert Res1d(3, 8, stride=2)(x).shape == (4, 8, 5)


def test_tempcnn_returns_the_last_step_feature_for_any_length():
    net = TempCNN(3, (8, 16, 16), 12).eval()
    for L in (9, 10, 29, 30):
        assert net(torch.randn(2, L, 3)).shape == (2, 12)


def test_tempcnn_rows_are_independent():
    net = TempCNN(2, (8, 8, 8), 8).eval()
    x = torch.randn(3, 10, 2)
    alone = net(x[1:2])
    assert torch.allclose(net(x)[1:2], alone, atol=1e-6)
