"""Fit the CXP ex-post mixture of a trained bundle (paper Sec. III-B.2; reference-implementation.md section 3).

Collects [posterior; prior] latent pairs on (a subset of) the training split with the model in eval mode (the
authors collect during the last training epoch in train mode; eval mode makes the pairs match what inference sees),
fits a C-component full-covariance Gaussian mixture with the core EM (model.expost.fit_gmm), and rewrites the
bundle with the mixture added. The number of pairs is capped by `inference.cxp_max_pairs` (a seeded subset of
training samples); every sample contributes its K pairs, paired by `inference.cxp_pairing` (model.expost.pair_latents;
`pairing=` / `n_permutations=` override it and are stored in the rewritten bundle's config).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.expost import PAIRINGS, EMConfig, fit_gmm
from model.trajectory.bundle import load_model, save_bundle
from model.trajectory.inference import latent_pairs
from model.trajectory.train import Dataset, training_indices


def collect_pairs(model, ds: Dataset, indices: np.ndarray, seed: int, batch_size: int = 256,
                  progress: bool = False) -> torch.Tensor:
    """(N*K, 2D) float64 pairs for `indices`, in eval mode, with an explicit generator."""
    model.eval()
    gen = torch.Generator().manual_seed(seed)
    chunks = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(indices), desc="collect latent pairs", unit="sample", leave=False)
    for start in range(0, len(indices), batch_size):
        batch = ds.get_batch(indices[start : start + batch_size])
        chunks.append(latent_pairs(model, batch, gen).double())
        if bar is not None:
            bar.update(batch.batch_size)
    if bar is not None:
        bar.close()
    return torch.cat(chunks)


def fit_bundle_mixture(
    bundle: str | Path,
    train_ds: Dataset,
    *,
    seed: int = 0,
    max_samples: int | None = None,
    max_iter: int = 100,
    progress: bool = False,
    on_iter: Callable[[int, float], None] | None = None,
    pairing: str | None = None,
    n_permutations: int | None = None,
) -> dict[str, Any]:
    """Fit and store the mixture of a CXP bundle; returns a summary (pairs, components, log-likelihood history)."""
    model, _, manifest, _ = load_model(bundle, require_mixture=False)
    cfg = model.cfg
    if cfg.inference.method != "cxp":
        raise ValueError(f"{bundle}: variant {cfg.name} does not use CXP inference (nothing to fit)")
    changes = {k: v for k, v in (("cxp_pairing", pairing), ("cxp_permutations", n_permutations)) if v is not None}
    if changes:
        cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, **changes))
        model.cfg = cfg
    if cfg.inference.cxp_pairing not in PAIRINGS:
        raise ValueError(f"inference.cxp_pairing must be one of {PAIRINGS}; got {cfg.inference.cxp_pairing!r}")
    if cfg.inference.cxp_permutations < 1:
        raise ValueError(f"inference.cxp_permutations must be >= 1; got {cfg.inference.cxp_permutations}")
    per_sample = cfg.sampling.num_samples
    cap = max(1, cfg.inference.cxp_max_pairs // per_sample)
    n = min(len(train_ds), cap, max_samples or cap)
    indices = training_indices(len(train_ds), n, seed)
    x = collect_pairs(model, train_ds, indices, seed, progress=progress)
    if x.shape[0] < cfg.inference.cxp_components:
        raise ValueError(f"only {x.shape[0]} latent pairs for {cfg.inference.cxp_components} mixture components")
    em = EMConfig(n_components=cfg.inference.cxp_components, max_iter=max_iter, dtype="float64")
    gmm = fit_gmm(x, em, torch.Generator().manual_seed(seed), progress=on_iter)
    extra = manifest.get("extra", {})
    summary = {
        "pairs": int(x.shape[0]),
        "samples": int(len(indices)),
        "pairing": cfg.inference.cxp_pairing,
        "permutations": int(cfg.inference.cxp_permutations),
        "components": int(gmm.n_components),
        "dim": int(gmm.dim),
        "n_iter": int(gmm.n_iter),
        "converged": bool(gmm.converged),
        "loglik_history": [float(v) for v in gmm.loglik_history],
        "final_loglik": float(gmm.loglik_history[-1]) if gmm.loglik_history else math.nan,
    }
    metrics = {**extra.get("metrics", {}), "cxp_fit": summary}
    save_bundle(bundle, model, cfg, mixture=gmm, data_manifest=extra.get("data_manifest"), metrics=metrics)
    return summary
