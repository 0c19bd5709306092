"""Attribute classifier for the faithfulness of samples: does an image drawn for attributes a show a?

A small CNN (4 x [Conv k3 s2 -> BN -> LeakyReLU], widths 16..128, then Linear -> 40 logits) trained with
binary cross-entropy on the training split; with `balance_classes` each attribute's positives are weighted by
its negative/positive ratio (BCE pos_weight), so the logit threshold 0 sits near the balanced operating point.
`faithfulness` scores images sampled for given attribute vectors against the requested attributes, per attribute:
    accuracy            plain agreement (a classifier that always says "no" scores about 0.80 on CelebA's mean)
    balanced_accuracy   (TPR + TNR) / 2 at logit 0: 0.5 for a constant answer, 1.0 for perfect
    auc                 ROC AUC of the logit between images requested with and without the attribute (ties count
                        half), threshold-free; None where only one class was requested
and their means. The classifier's own scores on real validation images (their true attributes) are the ceiling.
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
    balance_classes: bool = False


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
    pos_weight = None
    if cfg.balance_classes:
        pos = attrs.float().mean(0).clamp(1.0 / N, 1.0 - 1.0 / N)
        pos_weight = (1.0 - pos) / pos  # (40,)
    start = time.perf_counter()
    model.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(N, generator=gen)
        for b in range(N // cfg.batch_size):
            idx = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            x = images_u8[idx].float() / 255.0
            flip = torch.rand(x.shape[0], generator=gen) < 0.5  # horizontal flips: attributes are symmetric
            x = torch.where(flip[:, None, None, None], x.flip(-1), x)
            loss = F.binary_cross_entropy_with_logits(model(x), attrs[idx].float(), pos_weight=pos_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if cfg.seconds_budget is not None and time.perf_counter() - start > cfg.seconds_budget:
                return model.eval()
    return model.eval()


@torch.no_grad()
def logits_of(model: AttributeClassifier, images: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """(N, 3, 64, 64) uint8 or float [0, 1] -> (N, 40) float logits."""
    model.eval()
    out = []
    for i in range(0, images.shape[0], batch_size):
        x = images[i : i + batch_size]
        x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
        out.append(model(x))
    return torch.cat(out)


@torch.no_grad()
def predict(model: AttributeClassifier, images: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """(N, 3, 64, 64) uint8 or float [0, 1] -> (N, 40) {0, 1} predictions."""
    return (logits_of(model, images, batch_size) > 0).float()


def balanced_accuracy(predicted: torch.Tensor, requested: torch.Tensor) -> list[float | None]:
    """Per column (TPR + TNR) / 2 of {0,1} predictions (N, A) against {0,1} requests (N, A); None where a column
    requests only one class (the rate of the missing class is undefined)."""
    out: list[float | None] = []
    for j in range(requested.shape[1]):
        want, got = requested[:, j] > 0.5, predicted[:, j] > 0.5
        if bool(want.all()) or not bool(want.any()):
            out.append(None)
            continue
        tpr = got[want].float().mean()
        tnr = (~got[~want]).float().mean()
        out.append(float((tpr + tnr) / 2))
    return out


def auc(scores: torch.Tensor, requested: torch.Tensor) -> list[float | None]:
    """Per column ROC AUC of `scores` (N, A) separating requested 1 from requested 0 (Mann-Whitney, ties half)."""
    out: list[float | None] = []
    for j in range(requested.shape[1]):
        want = requested[:, j] > 0.5
        pos, neg = scores[want, j].double(), scores[~want, j].double()
        if pos.numel() == 0 or neg.numel() == 0:
            out.append(None)
            continue
        neg_sorted = torch.sort(neg).values
        below = torch.searchsorted(neg_sorted, pos, right=False).double()  # negatives strictly below
        not_above = torch.searchsorted(neg_sorted, pos, right=True).double()  # negatives below or tied
        out.append(float(((below + not_above) / 2).sum() / (pos.numel() * neg.numel())))
    return out


def _mean(values: list[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(sum(kept) / len(kept)) if kept else None


@torch.no_grad()
def faithfulness(
    model: AttributeClassifier,
    images: torch.Tensor,
    attrs: torch.Tensor,
    names: list[str] | None = None,
    report: list[str] | None = None,
) -> dict[str, object]:
    """Classifier scores of `images` (N, 3, 64, 64) against the requested `attrs` (N, 40) (module docstring).

    Returns mean_accuracy, mean_balanced_accuracy, mean_auc (means over the attributes where defined),
    per_attribute (accuracy list, in attribute order) and, with `names`, `attributes`: name -> {accuracy,
    balanced_accuracy, auc, n_requested} for the names in `report` (all when None)."""
    if images.shape[0] != attrs.shape[0]:
        raise ValueError(f"{images.shape[0]} images for {attrs.shape[0]} attribute vectors")
    logits = logits_of(model, images)
    requested = attrs.float()
    predicted = (logits > 0).float()
    acc = (predicted == requested).float().mean(0)  # (40,)
    bal = balanced_accuracy(predicted, requested)
    roc = auc(logits, requested)
    result: dict[str, object] = {
        "mean_accuracy": float(acc.mean()),
        "mean_balanced_accuracy": _mean(bal),
        "mean_auc": _mean(roc),
        "per_attribute": [round(float(v), 4) for v in acc],
    }
    if names is not None:
        if len(names) != attrs.shape[1]:
            raise ValueError(f"{len(names)} attribute names for {attrs.shape[1]} attribute columns")
        unknown = [n for n in (report or []) if n not in names]
        if unknown:
            raise ValueError(f"unknown attributes {unknown}")
        result["attributes"] = {
            n: {
                "accuracy": round(float(acc[j]), 4),
                "balanced_accuracy": None if bal[j] is None else round(bal[j], 4),
                "auc": None if roc[j] is None else round(roc[j], 4),
                "n_requested": int(requested[:, j].sum()),
            }
            for j, n in enumerate(names)
            if report is None or n in report
        }
    return result
