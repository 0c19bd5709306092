"""Evaluation of an image bundle: reconstruction FID, sampling FID per inference method, attribute faithfulness.

Protocol (stated in every result): the validation split is cut in two disjoint halves of `n_images` each,
    reference  real images valid[0 : n]           (FID reference set; the paper/UAE use the test split, which the
                                                   shared 13,000-face subset does not have)
    queries    images and attributes valid[n : 2n]
    reconstruction FID  decode(posterior mean) of the query images vs the reference
    sampling FID        one image sampled per query attribute vector (method prior | xp | cxp) vs the reference
    real floor          the query images themselves vs the reference: the FID two real sets of this size reach
                        (small sets bias FID upward; compare models only at the same n)
Faithfulness: an attribute classifier (model.image.classifier) labels the samples; the mean accuracy over the 40
attributes against the queried attributes. Its accuracy on the real query images is the ceiling.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from model.image.bundle import ImagePredictor
from model.image.celeba import ImageSet
from model.image.classifier import AttributeClassifier, faithfulness
from model.image.fid import FeatureFn, compute_features, fid_from_features


@dataclass
class EvalProtocol:
    n_images: int = 250
    batch_size: int = 50
    seed: int = 0

    def split(self, valid: ImageSet) -> tuple[slice, slice]:
        n = min(self.n_images, len(valid) // 2)
        if n < 2:
            raise ValueError(f"validation set of {len(valid)} images is too small for FID (needs >= 4)")
        return slice(0, n), slice(n, 2 * n)


def to_u8(images: torch.Tensor) -> torch.Tensor:
    return (images.clamp(0, 1) * 255).round().to(torch.uint8)


def reconstruct_all(
    pred: ImagePredictor, images_u8: torch.Tensor, attrs: torch.Tensor, batch: int = 100
) -> torch.Tensor:
    """(N, 3, 64, 64) uint8 reconstructions (decoded posterior means)."""
    out = [
        pred.reconstruct(images_u8[i : i + batch].float() / 255.0, attrs[i : i + batch])
        for i in range(0, images_u8.shape[0], batch)
    ]
    return to_u8(torch.cat(out))


def sample_all(pred: ImagePredictor, attrs: torch.Tensor, method: str, seed: int, batch: int = 100) -> torch.Tensor:
    """(N, 3, 64, 64) uint8: one sample per attribute vector; batch i uses seed + i (deterministic)."""
    out = [pred.sample(attrs[i : i + batch], 1, method, seed=seed + i)[:, 0] for i in range(0, attrs.shape[0], batch)]
    return to_u8(torch.cat(out))


def evaluate_predictor(
    pred: ImagePredictor,
    valid: ImageSet,
    features: FeatureFn,
    protocol: EvalProtocol,
    methods: list[str] | None = None,
    classifier: AttributeClassifier | None = None,
    ref_feats: torch.Tensor | None = None,
) -> dict[str, object]:
    """FIDs and faithfulness of one bundle (module docstring for the protocol)."""
    ref, query = protocol.split(valid)
    if ref_feats is None:
        ref_feats = compute_features(valid.images[ref], features, protocol.batch_size)
    q_images, q_attrs = valid.images[query], valid.attrs[query]
    recon = reconstruct_all(pred, q_images, q_attrs)
    result: dict[str, object] = {
        "n_images": int(q_images.shape[0]),
        "fid_recon": fid_from_features(compute_features(recon, features, protocol.batch_size), ref_feats),
        "sampling": {},
    }
    for method in methods or pred.info["methods"]:
        samples = sample_all(pred, q_attrs, method, protocol.seed)
        entry: dict[str, object] = {
            "fid": fid_from_features(compute_features(samples, features, protocol.batch_size), ref_feats)
        }
        if classifier is not None:
            entry["faithfulness"] = faithfulness(classifier, samples, q_attrs)["mean_accuracy"]
        result["sampling"][method] = entry  # type: ignore[index]
    return result
