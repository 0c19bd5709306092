"""Attribute classifier for the faithfulness of samples: does an image drawn for attributes a show a?

A small CNN (4 x [Conv k3 s2 -> BN -> LeakyReLU], widths 16..128, then Linear -> 40 logits) trained with
binary cross-entropy on the training split. `faithfulness` scores images sampled for given attribute vectors:
the accuracy of the classifier's prediction against the requested attributes, per attribute, and its mean over the
40 attributes. The classifier's own accuracy on real validation images is the ceiling to compare against; the
majority-class rate of each attribute is the floor.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from model.image.networks import init_weights


@dataclass
class ClassifierConfig:
    channels: tuple[int, ...] = (16, 32, 64, 128)
    epochs: int = 3
    batch_size: int = 64
    lr: float = 1e-3
    seconds_budget: float | None = None
    seed: int = 0


class AttributeClassifier(nn.Module):
    """(B, 3, 64, 64) [0, 1] -> (B, 40) logits."""

    def __init__(self, cfg: ClassifierConfig, n_attrs: int = 40) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.BatchNorm2d(c), nn.LeakyReLU()]
            c_in = c
        self.conv = nn.Sequential(*layers)
        self.head = nn.Linear(c_in, n_attrs)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(images).mean(dim=(2, 3)))


def train_classifier(images_u8: torch.Tensor, attrs: torch.Tensor, cfg: ClassifierConfig) -> AttributeClassifier:
    """Train on (N, 3, 64, 64) uint8 images and (N, 40) {0, 1} attributes; deterministic for cfg.seed."""
    gen = torch.Generator().manual_seed(cfg.seed)
    model = init_weights(AttributeClassifier(cfg, attrs.shape[1]), gen)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    N = images_u8.shape[0]
    start = time.perf_counter()
    model.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(N, generator=gen)
        for b in range(N // cfg.batch_size):
            idx = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            x = images_u8[idx].float() / 255.0
            flip = torch.rand(x.shape[0], generator=gen) < 0.5  # horizontal flips: attributes are symmetric
            x = torch.where(flip[:, None, None, None], x.flip(-1), x)
            loss = F.binary_cross_entropy_with_logits(model(x), attrs[idx].float())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if cfg.seconds_budget is not None and time.perf_counter() - start > cfg.seconds_budget:
                return model.eval()
    return model.eval()


@torch.no_grad()
def predict(model: AttributeClassifier, images: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """(N, 3, 64, 64) uint8 or float [0, 1] -> (N, 40) {0, 1} predictions."""
    model.eval()
    out = []
    for i in range(0, images.shape[0], batch_size):
        x = images[i : i + batch_size]
        x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
        out.append((model(x) > 0).float())
    return torch.cat(out)


@torch.no_grad()
def faithfulness(model: AttributeClassifier, images: torch.Tensor, attrs: torch.Tensor) -> dict[str, object]:
    """Accuracy of the classifier's attributes of `images` (N, 3, 64, 64) against the requested `attrs` (N, 40)."""
    if images.shape[0] != attrs.shape[0]:
        raise ValueError(f"{images.shape[0]} images for {attrs.shape[0]} attribute vectors")
    per_attr = (predict(model, images) == attrs.float()).float().mean(0)  # (40,)
    return {"mean_accuracy": float(per_attr.mean()), "per_attribute": [round(float(v), 4) for v in per_attr]}
