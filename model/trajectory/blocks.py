"""Small network blocks shared by the encoder, heads and decoder (reference-implementation.md section 6.1).

- `BNMLP`: hidden layers `Linear(bias=False) -> BatchNorm1d -> ReLU` (the authors' FlexibleMLP order).
- `Res1d` / `TempCNN`: the LaneGCN/ActorNet temporal CNN. Three residual stages (the 2nd and 3rd with stride 2),
  lateral 1-D convolutions, an FPN merge by linear interpolation back to the input length, and the feature of the
  last time step as output. We interpolate to the exact stage lengths (`size=`) instead of the authors' hand-tuned
  scale factors, which gives the same lengths without per-input constants.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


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

    def forward(self, seq: torch.Tensor) -> torch.Tensor:  # (R, L, C) -> (R, out_dim)
        x = seq.transpose(1, 2)  # (R, C, L)
        f1 = self.stage1(x)  # (R, w1, L)
        f2 = self.stage2(f1)  # (R, w2, ceil(L/2))
        f3 = self.stage3(f2)  # (R, w3, ceil(L/4))
        out = self.lateral[2](f3)
        out = F.interpolate(out, size=f2.shape[-1], mode="linear", align_corners=False) + self.lateral[1](f2)
        out = F.interpolate(out, size=f1.shape[-1], mode="linear", align_corners=False) + self.lateral[0](f1)
        return self.merge(out)[:, :, -1]  # (R, out_dim)
