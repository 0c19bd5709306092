"""One loader for every bundle: read the manifest, dispatch on its domain, return the domain's ready predictor.

Layering: this module sits above the domains (model.trajectory, model.image) and below the service and the CLI,
which load bundles only through `load_predictor` / `bundle_domain` (never a domain's bundle module directly).
The domain loaders (model.trajectory.bundle.load_bundle, model.image.bundle.load_image_bundle) own the checks of
their files; every problem is a model.checkpoint.BundleError naming the file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from model.checkpoint import MANIFEST, BundleError, read_manifest
from model.image.bundle import ImagePredictor, load_image_bundle
from model.trajectory.bundle import load_bundle as load_trajectory_bundle
from model.trajectory.predictor import TrajectoryPredictor

Predictor = TrajectoryPredictor | ImagePredictor

# manifest "domain" -> loader(path, device) -> predictor
LOADERS: dict[str, Callable[..., Any]] = {"trajectory": load_trajectory_bundle, "image": load_image_bundle}


def bundle_domain(path: str | Path) -> str:
    """The manifest's domain ("trajectory" or "image") without loading weights; BundleError without a manifest."""
    return str(read_manifest(path).get("domain", ""))


def load_predictor(
    path: str | Path, device: str = "cpu", domain: str | None = None, precision: str | None = None
) -> Predictor:
    """The ready predictor of the bundle at `path` on `device`, chosen by its manifest's domain.

    `domain` given ("trajectory" or "image"): that domain's loader runs, and it refuses a bundle of another domain
    with a BundleError naming the manifest (so `--trajectory-bundle IMAGE_BUNDLE` fails clearly).
    `precision` ("float32" / "float64", trajectory bundles only; None = the loader's default): see
    model.trajectory.predictor.
    """
    wanted = domain if domain is not None else bundle_domain(path)
    loader = LOADERS.get(wanted)
    if loader is None:
        raise BundleError(f"{Path(path) / MANIFEST}: unknown bundle domain {wanted!r} (known: {sorted(LOADERS)})")
    if precision is not None and wanted == "trajectory":
        return loader(path, device=device, precision=precision)
    return loader(path, device=device)
