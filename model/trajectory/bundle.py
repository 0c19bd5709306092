"""Trajectory bundles: save/load a trained CVAE (+ CXP mixture) as one directory (model.checkpoint layout).

Files: manifest.json (hashes, versions, domain "trajectory", variant, training-data manifest, metrics),
config.json (the ModelConfig as JSON), weights.safetensors, normalisation.json (the input convention: agent-centric
t0 frame, SI units, no feature scaling, as the authors), and for CXP variants mixture.* written by model.expost.
`load_bundle` refuses a bundle whose config does not parse, whose weights do not fit the config, whose
normalisation differs, or whose CXP mixture is missing, with a `BundleError` naming the file.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import torch

from model.checkpoint import (
    CODE_VERSION,
    BundleError,
    check_state_dict,
    load_bundle_files,
    save_bundle_files,
)
from model.expost import load_mixture, save_mixture
from model.trajectory.config import ModelConfig, get_variant
from model.trajectory.cvae import TrajectoryCVAE
from model.trajectory.init import init_parameters
from model.trajectory.predictor import TrajectoryPredictor

DOMAIN = "trajectory"
NORMALISATION = "normalisation.json"
MIXTURE_STEM = "mixture"
NORMALISATION_SPEC: dict[str, Any] = {
    "frame": "agent-centric at t0: origin at the target, x along its yaw",
    "units": {"position": "m", "speed": "m/s", "angle": "rad", "acceleration": "m/s^2"},
    "feature_scaling": "none",
    "version": 1,
}


def save_bundle(
    out_dir: str | Path,
    model: TrajectoryCVAE,
    cfg: ModelConfig | None = None,
    mixture: Any = None,
    data_manifest: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
) -> Path:
    """Write `model` (and a fitted CXP mixture) as a bundle directory; returns its path."""
    cfg = cfg or model.cfg
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = Path(tmp)
        extra_files: dict[str, Path] = {}
        norm = tmp_dir / NORMALISATION
        norm.write_text(json.dumps(NORMALISATION_SPEC, indent=2, sort_keys=True))
        extra_files[NORMALISATION] = norm
        if mixture is not None:
            mix_dir = tmp_dir / "mix"
            mix_dir.mkdir()
            save_mixture(mix_dir / MIXTURE_STEM, mixture, {"variant": cfg.name})
            for p in sorted(mix_dir.iterdir()):
                extra_files[p.name] = p
        extra = {
            "variant": cfg.name,
            "inference": cfg.inference_label,
            "latent_method": cfg.sampling.method,
            "has_mixture": mixture is not None,
            "data_manifest": data_manifest or {},
            "metrics": metrics or {},
        }
        return save_bundle_files(
            out_dir,
            domain=DOMAIN,
            name=cfg.name,
            config=cfg.to_dict(),
            state_dict={k: v.float() if v.is_floating_point() else v for k, v in model.state_dict().items()},
            extra_files=extra_files,
            extra=extra,
        )


def _load_mixture(root: Path, files: dict[str, Path]) -> Any:
    if not any(name.startswith(MIXTURE_STEM) for name in files):
        raise BundleError(f"{root}: CXP model without a fitted mixture (run `cuae fit-mixture --bundle {root}`)")
    try:
        gmm, _meta = load_mixture(root / MIXTURE_STEM)
    except (OSError, ValueError, KeyError) as exc:
        raise BundleError(f"{root / MIXTURE_STEM}: cannot load the CXP mixture: {exc}") from exc
    return gmm


def load_model(path: str | Path, require_mixture: bool = True) -> tuple[TrajectoryCVAE, Any, dict[str, Any], str]:
    """(model in eval mode on CPU, mixture or None, manifest, bundle hash); raises BundleError.

    A CXP model needs its fitted mixture unless `require_mixture=False` (training resume, fit-mixture).
    """
    files = load_bundle_files(path, domain=DOMAIN)
    root = files.path
    try:
        cfg = ModelConfig.from_dict(files.config)
    except (ValueError, TypeError) as exc:
        raise BundleError(f"{root / 'config.json'}: not a trajectory model config: {exc}") from exc
    norm_path = files.extra_files.get(NORMALISATION)
    if norm_path is None:
        raise BundleError(f"{root / NORMALISATION}: missing from the bundle")
    if json.loads(norm_path.read_text()) != NORMALISATION_SPEC:
        raise BundleError(f"{norm_path}: input normalisation differs from this code's ({NORMALISATION_SPEC})")
    model = TrajectoryCVAE(cfg)
    check_state_dict(model, files.state_dict, str(root / "weights.safetensors"))
    model.eval()
    mixture = None
    has_mixture = any(name.startswith(MIXTURE_STEM) for name in files.extra_files)
    if cfg.inference.method == "cxp" and (require_mixture or has_mixture):
        mixture = _load_mixture(root, files.extra_files)
    return model, mixture, files.manifest, files.bundle_hash


def load_bundle(path: str | Path, device: str = "cpu", precision: str = "float64") -> TrajectoryPredictor:
    """Load a bundle as a ready predictor (`precision`: see TrajectoryPredictor); raises
    model.checkpoint.BundleError with the file and the mismatch."""
    model, mixture, manifest, bundle_hash = load_model(path)
    return TrajectoryPredictor(
        model, mixture, version=manifest.get("code_version", CODE_VERSION), bundle_hash=bundle_hash, device=device,
        precision=precision,
    )


def rebundle(src: str | Path, out: str | Path, cfg: ModelConfig) -> Path:
    """The trained weights of the bundle at `src` saved at `out` under `cfg`, which may differ from the source's
    only in its name and inference (e.g. a CXP row over its +clusters row's model; fit its mixture next)."""
    model, _, manifest, _ = load_model(src, require_mixture=False)
    same = {k: v for k, v in model.cfg.to_dict().items() if k not in ("name", "inference")}
    if same != {k: v for k, v in cfg.to_dict().items() if k not in ("name", "inference")}:
        raise BundleError(f"{src}: trained under another config than {cfg.name} (beyond its name and inference)")
    model.cfg = cfg
    return save_bundle(out, model, cfg, data_manifest=manifest.get("data_manifest", {}))


def make_random_bundle(out_dir: str | Path, variant: str = "tiny", seed: int = 0) -> Path:
    """An untrained but deterministic bundle (weights from `seed`) for fast service tests."""
    cfg = get_variant(variant)
    if cfg.inference.method == "cxp":
        raise ValueError(f"make_random_bundle: variant {variant!r} needs a fitted mixture; use a non-CXP variant")
    model = init_model(cfg, seed)
    return save_bundle(out_dir, model.eval(), cfg, data_manifest={"source": "random-init", "seed": seed})


def init_model(cfg: ModelConfig, seed: int) -> TrajectoryCVAE:
    """A freshly initialised model whose weights depend only on `seed` (explicit generator, see init.py)."""
    return init_parameters(TrajectoryCVAE(cfg), torch.Generator().manual_seed(seed))
