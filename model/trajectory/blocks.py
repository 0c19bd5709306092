"""Small network blocks shared by the encoder, heads and decoder (reference-implementation.md section 6.1).

- `BNMLP`: hidden layers `Linear(bias=False) -> BatchNorm1d -> ReLU` (the authors' FlexibleMLP order).
- `Res1d` / `TempCNN`: the LaneGCN/ActorNet temporal CNN. Three residual stages (the 2nd and 3rd with stride 2),
  lateral 1-D convolutions, an FPN merge by linear interpolation back to the input length, and the feature of the
  last time step as output. We interpolate to the exact stage lengths (`size=`) instead of the authors' hand-tuned
  scale factors, which gives the same lengths without per-input constants.

Fast path (`TempCNN.fast = True`, what training switches on): the same maths on the same parameters, laid out
channels-last (R, L, C) so that every kernel-3 convolution is one matmul over the three shifted copies of the input
(an unfold, `_conv3_channels_last`), GroupNorm(1, C) is a LayerNorm over (L, C) followed by the per-channel affine,
and each FPN interpolation is a fixed (L_out, L_in) matrix. On this CPU the short sequences (L = 9-10) make the
oneDNN convolutions and their backward overhead-bound; the matmul form is several times faster. The plain modules
stay the reference: tests check outputs and gradients agree within 1e-5.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import torch
import torch.nn.functional as F
from torch import nn

from model.row_invariant import matmul_rows


class BNMLP(nn.Module):
    """MLP with `Linear(no bias) -> BN -> ReLU` hidden layers and an optional final biased Linear."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], out_dim: int | None = None) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_dim
        for h in hidden:
            layers += [nn.Linear(width, h, bias=False), nn.BatchNorm1d(h), nn.ReLU()]
            width = h
        if out_dim is not None:
            layers.append(nn.Linear(width, out_dim))
            width = out_dim
        self.net = nn.Sequential(*layers)
        self.out_dim = width

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (R, in) -> (R, out)
        return self.net(x)


def _conv3_channels_last(x: torch.Tensor, weight: torch.Tensor, stride: int) -> torch.Tensor:
    """Conv1d(kernel 3, padding 1, no bias) as one matmul.

    x (R, L, C_in), weight (C_out, C_in, 3) -> (R, L_out, C_out).
    """
    R, L, C = x.shape
    L_out = (L - 1) // stride + 1
    padded = F.pad(x, (0, 0, 1, 1))  # (R, L + 2, C)
    span = stride * (L_out - 1) + 1
    cols = torch.cat([padded[:, k : k + span : stride] for k in range(3)], -1)  # (R, L_out, 3 C), tap-major
    return matmul_rows(cols, weight.permute(2, 1, 0).reshape(3 * C, -1))


def _conv1_channels_last(x: torch.Tensor, weight: torch.Tensor, stride: int) -> torch.Tensor:
    """Conv1d(kernel 1, no padding, no bias). x (R, L, C_in), weight (C_out, C_in, 1) -> (R, L_out, C_out)."""
    return matmul_rows(x[:, ::stride], weight[:, :, 0].t())


def _group_norm1_channels_last(x: torch.Tensor, norm: nn.GroupNorm) -> torch.Tensor:
    """GroupNorm(1, C) of (R, C, L) data held as (R, L, C): normalise over (L, C), then the per-channel affine."""
    return F.layer_norm(x, x.shape[1:], eps=norm.eps) * norm.weight + norm.bias


@lru_cache(maxsize=64)
def _linear_interp_matrix(size_in: int, size_out: int) -> torch.Tensor:
    """(size_out, size_in) matrix of F.interpolate(mode="linear", align_corners=False) (PyTorch's index rule)."""
    scale = size_in / size_out
    mat = torch.zeros(size_out, size_in, dtype=torch.float64)
    for i in range(size_out):
        src = max(scale * (i + 0.5) - 0.5, 0.0)
        i0 = int(src)
        i1 = i0 + (1 if i0 < size_in - 1 else 0)
        lam = src - i0
        mat[i, i0] += 1.0 - lam
        mat[i, i1] += lam
    return mat


class Res1d(nn.Module):
    """conv3 -> GN -> ReLU -> conv3 -> GN, plus a (1x1 conv + GN) shortcut when the shape changes, then ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.conv2 = nn.Conv1d(c_out, c_out, 3, padding=1, bias=False)
        self.norm1 = nn.GroupNorm(1, c_out)
        self.norm2 = nn.GroupNorm(1, c_out)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv1d(c_in, c_out, 1, stride=stride, bias=False), nn.GroupNorm(1, c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (R, C_in, L) -> (R, C_out, ceil(L / stride))
        y = F.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return F.relu(y + self.shortcut(x))

    def forward_channels_last(self, x: torch.Tensor) -> torch.Tensor:  # (R, L, C_in) -> (R, L_out, C_out)
        """The same block on channels-last data (the fast path)."""
        stride = self.conv1.stride[0]
        y = F.relu(_group_norm1_channels_last(_conv3_channels_last(x, self.conv1.weight, stride), self.norm1))
        y = _group_norm1_channels_last(_conv3_channels_last(y, self.conv2.weight, 1), self.norm2)
        if isinstance(self.shortcut, nn.Identity):
            return F.relu(y + x)
        conv, norm = self.shortcut[0], self.shortcut[1]
        return F.relu(y + _group_norm1_channels_last(_conv1_channels_last(x, conv.weight, stride), norm))


class TempCNN(nn.Module):
    """Temporal CNN over (R, L, C) sequences -> (R, out_dim) feature of the last step (FPN-merged)."""

    def __init__(self, c_in: int, widths: tuple[int, int, int] = (32, 64, 128), out_dim: int = 128) -> None:
        super().__init__()
        w1, w2, w3 = widths
        self.stage1 = nn.Sequential(Res1d(c_in, w1), Res1d(w1, w1))
        self.stage2 = nn.Sequential(Res1d(w1, w2, stride=2), Res1d(w2, w2))
        self.stage3 = nn.Sequential(Res1d(w2, w3, stride=2), Res1d(w3, w3))
        self.lateral = nn.ModuleList(
            [
                nn.Sequential(nn.Conv1d(w, out_dim, 3, padding=1, bias=False), nn.GroupNorm(1, out_dim), nn.ReLU())
                for w in widths
            ]
        )
        self.merge = Res1d(out_dim, out_dim)
        self.out_dim = out_dim
        self.fast = False  # True: the channels-last matmul path (same maths, same parameters)
        # `forward_fast` compiled (model.trajectory.compiled.compile_fast_path); None: eager
        self.compiled: Callable[[torch.Tensor], torch.Tensor] | None = None

    def forward(self, seq: torch.Tensor) -> torch.Tensor:  # (R, L, C) -> (R, out_dim)
        if self.fast:
            return (self.compiled or self.forward_fast)(seq)
        return self.forward_reference(seq)

    def forward_fast(self, seq: torch.Tensor) -> torch.Tensor:  # (R, L, C) -> (R, out_dim)
        f1 = seq
        for block in self.stage1:
            f1 = block.forward_channels_last(f1)  # (R, L, w1)
        f2 = f1
        for block in self.stage2:
            f2 = block.forward_channels_last(f2)  # (R, ceil(L/2), w2)
        f3 = f2
        for block in self.stage3:
            f3 = block.forward_channels_last(f3)  # (R, ceil(L/4), w3)
        out = self._lateral_fast(2, f3)
        out = self._upsample(out, f2.shape[1]) + self._lateral_fast(1, f2)
        out = self._upsample(out, f1.shape[1]) + self._lateral_fast(0, f1)
        return self.merge.forward_channels_last(out)[:, -1]  # (R, out_dim)

    def _lateral_fast(self, i: int, x: torch.Tensor) -> torch.Tensor:
        conv, norm = self.lateral[i][0], self.lateral[i][1]
        return F.relu(_group_norm1_channels_last(_conv3_channels_last(x, conv.weight, 1), norm))

    @staticmethod
    def _upsample(x: torch.Tensor, size: int) -> torch.Tensor:  # (R, L_in, C) -> (R, size, C)
        # under torch.compile the matrix is traced as constants (dynamo does not trace through lru_cache)
        build = _linear_interp_matrix.__wrapped__ if torch.compiler.is_compiling() else _linear_interp_matrix
        mat = build(x.shape[1], size).to(dtype=x.dtype, device=x.device)
        return torch.matmul(mat, x)

    def forward_reference(self, seq: torch.Tensor) -> torch.Tensor:  # (R, L, C) -> (R, out_dim)
        x = seq.transpose(1, 2)  # (R, C, L)
        f1 = self.stage1(x)  # (R, w1, L)
        f2 = self.stage2(f1)  # (R, w2, ceil(L/2))
        f3 = self.stage3(f2)  # (R, w3, ceil(L/4))
        out = self.lateral[2](f3)
        out = F.interpolate(out, size=f2.shape[-1], mode="linear", align_corners=False) + self.lateral[1](f2)
        out = F.interpolate(out, size=f1.shape[-1], mode="linear", align_corners=False) + self.lateral[0](f1)
        return self.merge(out)[:, :, -1]  # (R, out_dim)
