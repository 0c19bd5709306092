"""Batch-invariant float32 matrix products on CPU: every 2-D product runs with at least `MIN_ROWS` rows.

Why: serving must give a target the same answer alone or inside any batch (k-means over decoded sigma points turns
last-bit differences into different clusters). A float32 GEMM computes each output row by the same sequence of
fused multiply-adds whatever the other rows are, except that the BLAS picks other kernels for few rows: on this
machine's MKL, a product with 1 row (a GEMV) and products with fewer than about 16 rows give last-bit differences
from the same rows inside a larger product, while every row count from 64 up gives bit-identical rows
(tests/unit/test_row_invariant.py checks this property of the backend on the shapes the models use). Batched
products (`bmm`, the attention's einsums) run per slice, and the slice shapes of a serving batch do not depend on
how many targets it holds.

So the products whose row count follows the number of targets (the latent heads' MLPs on B rows, a short temporal
CNN stage, a K = 6 decoder's GRU on 6 B rows) are zero-padded to MIN_ROWS rows and the extra rows dropped:
`matmul_rows` / `linear_rows` for the code's own products, `RowInvariantLinear` (swapped in for nn.Linear by
`make_row_invariant`, parameters unchanged) for the modules. The padding is exact arithmetic (extra rows never
mix with real ones) and costs at most MIN_ROWS rows per product; with many rows it is a no-op.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

MIN_ROWS = 64


def pad_rows(x: torch.Tensor, rows: int = MIN_ROWS) -> torch.Tensor:
    """(m, ...) -> (max(m, rows), ...) with zero rows appended."""
    m = x.shape[0]
    if m >= rows:
        return x
    return torch.cat([x, x.new_zeros((rows - m, *x.shape[1:]))])


def _on_padded_rows(x: torch.Tensor, product: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
    """`product` of x (..., K) flattened to rows and padded to at least MIN_ROWS, the real rows reshaped back."""
    flat = x.reshape(-1, x.shape[-1])
    out = product(pad_rows(flat))[: flat.shape[0]]
    return out.reshape(*x.shape[:-1], out.shape[-1])


def matmul_rows(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """x (..., K) @ weight (K, N) -> (..., N), as one 2-D product of at least MIN_ROWS rows."""
    return _on_padded_rows(x, lambda rows: rows @ weight)


def linear_rows(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """F.linear(x, weight, bias) as one 2-D product of at least MIN_ROWS rows."""
    return _on_padded_rows(x, lambda rows: F.linear(rows, weight, bias))


class RowInvariantLinear(nn.Linear):
    """nn.Linear whose product always has at least MIN_ROWS rows (same parameters, same state dict)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear_rows(x, self.weight, self.bias)


def make_row_invariant(model: nn.Module) -> nn.Module:
    """Swap every plain nn.Linear of `model` for RowInvariantLinear in place (weights untouched), and switch on
    the `row_invariant` flag of the modules that have one (their own batch-invariant forms); returns the model."""
    for module in model.modules():
        if type(module) is nn.Linear:
            module.__class__ = RowInvariantLinear
        if hasattr(module, "row_invariant"):
            module.row_invariant = True
    return model
