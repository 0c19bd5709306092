"""Image bundles: a trained conditional image model plus its XP/CXP mixtures, and the predictor the service uses.

Bundle layout (model.checkpoint, domain "image"): config.json = {"model": CVAEConfig, "attribute_names": [40],
"expost": ExPostConfig, "name", "version", "dataset": {...}}, weights.safetensors, and optionally the fitted mixtures
xp.safetensors + xp.json and cxp.safetensors + cxp.json (model.expost.save_mixture). Loading refuses a wrong domain,
version, hash, config or weights shape with a BundleError naming the file.

`ImagePredictor.sample` draws from the latent prior ("prior"), the XP mixture ("xp") or the CXP mixture conditioned
on the attributes ("cxp"); method None picks the bundle's default (cxp when present). Deterministic for a seed.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from model.checkpoint import BundleError, check_state_dict, load_bundle_files, save_bundle_files
from model.expost import FittedGMM, load_mixture, save_mixture
from model.image.celeba import CELEBA_ATTRIBUTES
from model.image.cvae import ConditionalImageVAE, CVAEConfig, std_of
from model.image.networks import NetConfig, init_weights
from model.image.xp import ExPostConfig, collect_encodings, condition_point, fit_cxp, fit_xp, sample_cxp, sample_xp
from model.sampling import sample_random, sample_sigma

DOMAIN = "image"
METHODS = ("prior", "xp", "cxp")
MAX_SAMPLES = 256


@dataclass
class ImagePredictor:
    """Serves samples and reconstructions of one image bundle (thread-compatible: no state changes after load)."""

    model: ConditionalImageVAE
    attribute_names: list[str]
    info: dict[str, Any]
    expost_cfg: ExPostConfig = field(default_factory=ExPostConfig)
    xp: FittedGMM | None = None
    cxp: FittedGMM | None = None
    device: str = "cpu"

    def _check_attrs(self, attrs: torch.Tensor) -> torch.Tensor:
        attrs = torch.as_tensor(attrs, dtype=torch.float32)
        n = len(self.attribute_names)
        if attrs.dim() != 2 or attrs.shape[1] != n:
            raise ValueError(f"attrs must have shape (B, {n}); got {tuple(attrs.shape)}")
        if attrs.shape[0] < 1:
            raise ValueError("attrs must hold at least one attribute vector (B >= 1)")
        if not torch.all((attrs == 0) | (attrs == 1)):
            bad = torch.nonzero((attrs != 0) & (attrs != 1))[0].tolist()
            raise ValueError(f"attrs must be 0 or 1; attrs[{bad[0]}][{bad[1]}] ({self.attribute_names[bad[1]]}) is not")
        return attrs

    def _method(self, method: str | None) -> str:
        if method is None:
            return self.info["default_method"]
        if method not in self.info["methods"]:
            raise ValueError(f"method must be one of {self.info['methods']} for this bundle; got {method!r}")
        return method

    @torch.no_grad()
    def _latents(self, attrs: torch.Tensor, n: int, method: str, gen: torch.Generator) -> torch.Tensor:
        B = attrs.shape[0]
        if method == "xp":
            assert self.xp is not None
            return sample_xp(self.xp, B, n, gen)
        if method == "cxp":
            assert self.cxp is not None
            cond = condition_point(self.model, self.cxp, attrs, self.expost_cfg.cond_point)
            return sample_cxp(self.cxp, cond, n, gen)
        mu_p, logvar_p = self.model.prior_params(attrs)
        if self.model.cfg.sampling == "random":
            return sample_random(mu_p, std_of(logvar_p), n, gen)
        return sample_sigma(mu_p, std_of(logvar_p), n, "random", lam=self.model.cfg.lam, generator=gen)

    @torch.no_grad()
    def sample(self, attrs: torch.Tensor, num_samples: int, method: str | None = None, seed: int = 0) -> torch.Tensor:
        """attrs (B, 40) in {0, 1} -> images (B, n, 3, 64, 64) in [0, 1], deterministic for a given seed."""
        attrs = self._check_attrs(attrs)
        method = self._method(method)
        limit = MAX_SAMPLES
        if self.model.cfg.sampling == "unscented" and method == "prior":
            limit = min(limit, 2 * self.model.latent_dim + 1)
        if not 1 <= int(num_samples) <= limit:
            raise ValueError(f"num_samples must be in [1, {limit}] for method {method!r}; got {num_samples}")
        gen = torch.Generator().manual_seed(int(seed))
        z = self._latents(attrs, int(num_samples), method, gen)  # (B, n, D) on CPU
        n = z.shape[1]
        a = attrs.unsqueeze(1).expand(-1, n, -1)
        return self.model.decode(z.to(self.device), a.to(self.device)).clamp(0, 1).cpu()

    @torch.no_grad()
    def reconstruct(self, images: torch.Tensor, attrs: torch.Tensor) -> torch.Tensor:
        """images (B, 3, 64, 64) in [0, 1] -> decode(posterior mean) (B, 3, 64, 64) (the mean sigma point)."""
        attrs = self._check_attrs(attrs)
        images = torch.as_tensor(images, dtype=torch.float32)
        if images.dim() != 4 or tuple(images.shape[1:]) != (3, 64, 64) or images.shape[0] != attrs.shape[0]:
            raise ValueError(f"images must have shape ({attrs.shape[0]}, 3, 64, 64); got {tuple(images.shape)}")
        if images.min() < 0 or images.max() > 1 or not torch.isfinite(images).all():
            raise ValueError("images must be finite and in [0, 1]")
        mu_q, _ = self.model.posterior(images.to(self.device), attrs.to(self.device))
        return self.model.decode(mu_q, attrs.to(self.device)).clamp(0, 1).cpu()


def save_image_bundle(
    out_dir: str | Path,
    model: ConditionalImageVAE,
    *,
    name: str,
    attribute_names: list[str],
    expost_cfg: ExPostConfig,
    xp: FittedGMM | None = None,
    cxp: FittedGMM | None = None,
    dataset: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    version: str = "1",
) -> Path:
    """Write an image bundle directory (atomic; see the module docstring for the layout)."""
    if len(attribute_names) != model.cfg.net.n_attrs:
        raise ValueError(f"{len(attribute_names)} attribute names for a model over {model.cfg.net.n_attrs}")
    config = {
        "name": name,
        "version": version,
        "model": model.cfg.to_dict(),
        "attribute_names": list(attribute_names),
        "expost": expost_cfg.to_dict(),
        "dataset": dataset or {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        files: dict[str, Path] = {}
        for key, gmm in (("xp", xp), ("cxp", cxp)):
            if gmm is None:
                continue
            save_mixture(Path(tmp) / key, gmm, {"kind": key, "latent_dim": model.latent_dim})
            for p in Path(tmp).glob(f"{key}.*"):
                files[p.name] = p
        state = {k: v for k, v in model.state_dict().items()}
        return save_bundle_files(
            out_dir, domain=DOMAIN, name=name, config=config, state_dict=state, extra_files=files, extra=extra
        )


def load_image_bundle(path: str | Path, device: str = "cpu") -> ImagePredictor:
    """Load and check an image bundle; raises model.checkpoint.BundleError on any mismatch."""
    files = load_bundle_files(path, domain=DOMAIN)
    where = Path(path) / "config.json"
    cfg = files.config
    try:
        model_cfg = CVAEConfig.from_dict(dict(cfg["model"]))
        expost_cfg = ExPostConfig(**cfg.get("expost", {}))
        names = list(cfg["attribute_names"])
    except (KeyError, TypeError, ValueError) as exc:
        raise BundleError(f"{where}: invalid image model config: {exc}") from exc
    if len(names) != model_cfg.net.n_attrs:
        raise BundleError(f"{where}: {len(names)} attribute names but the model takes {model_cfg.net.n_attrs}")
    model = ConditionalImageVAE(model_cfg)
    check_state_dict(model, files.state_dict, str(Path(path) / "weights.safetensors"))
    model.eval().to(device)
    mixtures: dict[str, FittedGMM] = {}
    for key, dim in (("xp", model_cfg.net.latent_dim), ("cxp", 2 * model_cfg.net.latent_dim)):
        if f"{key}.json" not in files.manifest.get("files", {}):
            continue
        try:
            gmm, _meta = load_mixture(Path(path) / key)
        except (OSError, ValueError, KeyError) as exc:
            raise BundleError(f"{Path(path) / key}.*: cannot load the {key} mixture: {exc}") from exc
        if gmm.means.shape[-1] != dim:
            raise BundleError(f"{Path(path) / key}.safetensors: mixture dim {gmm.means.shape[-1]}, expected {dim}")
        mixtures[key] = gmm
    methods = ["prior"] + [m for m in ("xp", "cxp") if m in mixtures]
    info = {
        "name": files.manifest.get("name", cfg.get("name", "")),
        "version": str(cfg.get("version", "")),
        "bundle_hash": files.bundle_hash,
        "latent_method": model_cfg.sampling,
        "methods": methods,
        "default_method": "cxp" if "cxp" in mixtures else "prior",
        "dataset": cfg.get("dataset", {}),
    }
    return ImagePredictor(model, names, info, expost_cfg, mixtures.get("xp"), mixtures.get("cxp"), device)


def _fit_mixtures(model, images_u8, attrs, expost_cfg, seed):
    gen = torch.Generator().manual_seed(seed + 1)
    z_post, z_prior = collect_encodings(model, images_u8, attrs, expost_cfg, gen)
    return fit_xp(z_post, expost_cfg, gen), fit_cxp(z_post, z_prior, expost_cfg, gen)


def make_random_image_bundle(out_dir: str | Path, seed: int = 0) -> Path:
    """An untrained, deterministic, tiny image bundle (all three methods) for fast service tests.

    Weights come from a seeded init; the XP/CXP mixtures (C=2) are fitted on the encodings of 64 seeded noise
    images, so every method works. Never a model of anything: for plumbing tests only.
    """
    gen = torch.Generator().manual_seed(seed)
    cfg = CVAEConfig(net=NetConfig(latent_dim=8, width=0.0625), sampling="unscented")
    model = _seeded_model(cfg, seed)
    images = (torch.rand(64, 3, 64, 64, generator=gen) * 255).to(torch.uint8)
    attrs = (torch.rand(64, 40, generator=gen) > 0.5).float()
    expost_cfg = ExPostConfig(n_components=2, max_iter=20, samples_per_image=2)
    xp, cxp = _fit_mixtures(model, images, attrs, expost_cfg, seed)
    return save_image_bundle(
        out_dir, model, name="image-random", attribute_names=list(CELEBA_ATTRIBUTES), expost_cfg=expost_cfg,
        xp=xp, cxp=cxp, dataset={"name": "none (untrained)"}, extra={"trained": False, "seed": seed},
    )


def _seeded_model(cfg: CVAEConfig, seed: int) -> ConditionalImageVAE:
    """Build a model whose init depends only on `seed` (explicit generator, no global RNG)."""
    model = ConditionalImageVAE(cfg)
    init_weights(model, torch.Generator().manual_seed(seed))
    return model.eval()


def describe(path: str | Path) -> str:
    """One-line JSON summary of a bundle (for logs)."""
    p = load_image_bundle(path)
    return json.dumps({k: p.info[k] for k in ("name", "version", "bundle_hash", "latent_method", "methods")})
