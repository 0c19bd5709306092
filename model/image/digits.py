"""A small image set that ships inside a package (scikit-learn's `load_digits`), so every image path runs anywhere.

1,797 handwritten digits (8x8, ink 0..16) are upscaled to 64x64 (bilinear) and coloured; each gets a synthetic
40-d binary attribute vector derived from its label and features, standing in for CelebA's 40 attributes:
    0-9    one-hot digit label                          ("digit_0" .. "digit_9")
    10-25  ink of each 2x2 block of the 8x8 grid above that block's median over the set  ("ink_block_RC")
    26-33  ink of each of the 8 rows above that row's median                             ("ink_row_R")
    34-36  foreground colour bits R, G, B (all-zero maps to white)                      ("fg_red" ..)
    37-39  background colour bits R, G, B (background intensity 0.35 per set bit)      ("bg_red" ..)
The colours are drawn once from a fixed-seed numpy Generator (seed 0), so the set is identical everywhere.
Splits: "train" = the first 1,500 images, "valid" = the remaining 297.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from model.image.celeba import ImageSet

N_TRAIN = 1500
DIGIT_ATTRIBUTES = (
    [f"digit_{d}" for d in range(10)]
    + [f"ink_block_{r}{c}" for r in range(4) for c in range(4)]
    + [f"ink_row_{r}" for r in range(8)]
    + ["fg_red", "fg_green", "fg_blue", "bg_red", "bg_green", "bg_blue"]
)
BG_LEVEL = 0.35


def _attributes(ink: np.ndarray, labels: np.ndarray, colour_bits: np.ndarray) -> np.ndarray:
    """ink (N,8,8) float, labels (N,), colour_bits (N,6) -> (N,40) float32 in {0,1}."""
    n = ink.shape[0]
    onehot = np.eye(10, dtype=np.float32)[labels]
    blocks = ink.reshape(n, 4, 2, 4, 2).sum(axis=(2, 4)).reshape(n, 16)
    rows = ink.sum(axis=2)
    block_bits = (blocks > np.median(blocks, axis=0)).astype(np.float32)
    row_bits = (rows > np.median(rows, axis=0)).astype(np.float32)
    return np.concatenate([onehot, block_bits, row_bits, colour_bits.astype(np.float32)], axis=1)


def load_digits_set(split: str = "train", max_samples: int | None = None) -> ImageSet:
    """The coloured 64x64 digits as an ImageSet (images uint8 (N,3,64,64), attrs float (N,40))."""
    from sklearn.datasets import load_digits

    if split not in ("train", "valid", "all"):
        raise ValueError(f"split must be 'train', 'valid' or 'all'; got {split!r}")
    data = load_digits()
    ink = data.images.astype(np.float32) / 16.0  # (N, 8, 8) in [0, 1]
    labels = data.target.astype(np.int64)
    rng = np.random.default_rng(0)
    colour_bits = rng.integers(0, 2, size=(ink.shape[0], 6))
    attrs = _attributes(ink, labels, colour_bits)
    fg = colour_bits[:, :3].astype(np.float32)
    fg[fg.sum(1) == 0] = 1.0
    bg = colour_bits[:, 3:].astype(np.float32) * BG_LEVEL
    big = F.interpolate(torch.from_numpy(ink)[:, None], size=(64, 64), mode="bilinear", align_corners=False)
    big = big.clamp(0, 1)  # (N, 1, 64, 64)
    img = torch.from_numpy(bg)[:, :, None, None] * (1 - big) + torch.from_numpy(fg)[:, :, None, None] * big
    images = (img * 255).round().to(torch.uint8)
    sl = {"train": slice(0, N_TRAIN), "valid": slice(N_TRAIN, None), "all": slice(None)}[split]
    images, attrs_t = images[sl], torch.from_numpy(attrs)[sl]
    if max_samples is not None:
        images, attrs_t = images[:max_samples], attrs_t[:max_samples]
    ids = [f"digits-{i}" for i in range(len(images))]
    meta = {"name": "sklearn-digits-64", "split": split, "n": len(images)}
    return ImageSet(images.contiguous(), attrs_t.contiguous(), list(DIGIT_ATTRIBUTES), ids, meta)
