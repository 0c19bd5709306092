"""PNG grids of images (R rows x C columns) with optional row and column labels (PIL, default font)."""

from __future__ import annotations

from pathlib import Path

import torch
from PIL import Image, ImageDraw


def save_grid(
    images: torch.Tensor,
    path: str | Path,
    row_labels: list[str] | None = None,
    col_labels: list[str] | None = None,
    pad: int = 2,
    label_w: int = 110,
    label_h: int = 14,
) -> Path:
    """images (R, C, 3, H, W) float [0, 1] or uint8 -> PNG at `path`."""
    if images.dim() != 5 or images.shape[2] != 3:
        raise ValueError(f"images must be (R, C, 3, H, W); got {tuple(images.shape)}")
    R, C, _, H, W = images.shape
    arr = images if images.dtype == torch.uint8 else (images.clamp(0, 1) * 255).round().to(torch.uint8)
    lw = label_w if row_labels else 0
    lh = label_h if col_labels else 0
    canvas = Image.new("RGB", (lw + C * (W + pad) + pad, lh + R * (H + pad) + pad), "white")
    draw = ImageDraw.Draw(canvas)
    for r in range(R):
        for c in range(C):
            tile = Image.fromarray(arr[r, c].permute(1, 2, 0).cpu().numpy())
            canvas.paste(tile, (lw + pad + c * (W + pad), lh + pad + r * (H + pad)))
        if row_labels:
            draw.text((2, lh + pad + r * (H + pad) + H // 2 - 5), row_labels[r][:18], fill="black")
    if col_labels:
        for c in range(C):
            draw.text((lw + pad + c * (W + pad) + 2, 1), col_labels[c][:10], fill="black")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path
