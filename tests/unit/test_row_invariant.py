"""model.row_invariant: the BLAS property it relies on, the padded products, the module swap."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from model.row_invariant import MIN_ROWS, RowInvariantLinear, linear_rows, make_row_invariant, matmul_rows, pad_rows

SHAPES = [(11, 128), (32, 64), (96, 32), (128, 128), (256, 768), (384, 128)]  # (in, out) of the models' products


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("k,n", SHAPES)
def test_the_backend_gives_the_same_rows_for_every_row_count_from_min_rows(k, n):
    """The property the serving precision relies on: from MIN_ROWS rows up, a row of a float32 product does not
    depend on how many rows the product has. If this fails on a new machine, float32 serving is not batch-invariant
    there: serve with --precision float64."""
    g = torch.Generator().manual_seed(k * n)
    x, w = torch.randn(300, k, generator=g), torch.randn(k, n, generator=g)
    full = x @ w
    for m in (MIN_ROWS, MIN_ROWS + 1, 100, 257):
        assert torch.equal((x[:m] @ w)[:MIN_ROWS], full[:MIN_ROWS]), m


@pytest.mark.parametrize("m", [1, 3, 17])
def test_padded_products_equal_the_same_rows_in_a_large_product(m):
    g = torch.Generator().manual_seed(m)
    x, w, b = torch.randn(200, 128, generator=g), torch.randn(64, 128, generator=g), torch.randn(64, generator=g)
    assert torch.equal(linear_rows(x[:m], w, b), F.linear(x, w, b)[:m])
    assert torch.equal(matmul_rows(x[:m], w.t()), (x @ w.t())[:m])
    torch.testing.assert_close(linear_rows(x[:m], w, b), F.linear(x[:m], w, b))  # the same maths
    lead = x[:6].view(2, 3, 128)  # leading dims are flattened into rows and restored
    assert linear_rows(lead, w, b).shape == (2, 3, 64)


def test_pad_rows_appends_zero_rows_only_when_short():
    x = torch.ones(3, 2)
    padded = pad_rows(x, 5)
    assert padded.shape == (5, 2) and torch.equal(padded[:3], x) and not bool(padded[3:].any())
    big = torch.ones(80, 2)
    assert pad_rows(big) is big


def test_make_row_invariant_swaps_linears_and_keeps_the_weights():
    class Block(nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(4, 3)
            self.attn = nn.MultiheadAttention(4, 2)  # its out_proj is a Linear subclass: left alone
            self.row_invariant = False

    model = Block()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    x = torch.randn(2, 4, generator=torch.Generator().manual_seed(0))
    expected = model.lin(x)
    make_row_invariant(model)
    assert type(model.lin) is RowInvariantLinear and model.row_invariant
    assert type(model.attn.out_proj) is not RowInvariantLinear
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    torch.testing.assert_close(model.lin(x), expected)
