"""Bundles: one directory holding everything a trained model needs, without pickle.

Layout of a bundle directory:
    manifest.json      format version, code version, torch version, domain, name, file hashes, free-form `extra`
    config.json        the experiment config (a plain JSON dict: the dataclass config serialised)
    weights.safetensors
    <other files>      e.g. mixture.safetensors + mixture.json, normalisation, the training-data manifest

`load_bundle_files` refuses a bundle whose format version, domain or file hashes do not match, with a message that
names the file and the mismatch. The bundle hash (over all listed files) identifies the model in service responses.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

FORMAT_VERSION = 1
CODE_VERSION = "0.1.0"
MANIFEST = "manifest.json"
CONFIG = "config.json"
WEIGHTS = "weights.safetensors"


class BundleError(ValueError):
    """A bundle that cannot be loaded by this code (missing file, wrong version, corrupted hash)."""


@dataclass
class BundleFiles:
    """What `load_bundle_files` returns: the parsed config, the weights and the manifest."""

    path: Path
    config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    manifest: dict[str, Any]
    bundle_hash: str
    extra_files: dict[str, Path] = field(default_factory=dict)


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _bundle_hash(hashes: dict[str, str]) -> str:
    joined = "\n".join(f"{name}:{digest}" for name, digest in sorted(hashes.items()))
    return hashlib.sha256(joined.encode()).hexdigest()[:16]


def save_bundle_files(
    out_dir: str | Path,
    *,
    domain: str,
    name: str,
    config: dict[str, Any],
    state_dict: dict[str, torch.Tensor],
    extra_files: dict[str, str | Path] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a bundle directory atomically (written to a temp dir, then renamed over `out_dir`).

    Args:
        domain: "trajectory" or "image"; loading checks it.
        extra_files: name in the bundle -> existing file to copy in (e.g. a fitted mixture).
        extra: free-form JSON stored in the manifest (training data manifest, metrics, ...).
    """
    out = Path(out_dir)
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    save_file(tensors, str(tmp / WEIGHTS))
    (tmp / CONFIG).write_text(json.dumps(config, indent=2, sort_keys=True))
    for target, source in (extra_files or {}).items():
        shutil.copyfile(source, tmp / target)
    hashes = {p.name: file_sha256(p) for p in sorted(tmp.iterdir()) if p.name != MANIFEST}
    manifest = {
        "format_version": FORMAT_VERSION,
        "code_version": CODE_VERSION,
        "torch_version": torch.__version__,
        "domain": domain,
        "name": name,
        "files": hashes,
        "bundle_hash": _bundle_hash(hashes),
        "extra": extra or {},
    }
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


def read_manifest(path: str | Path) -> dict[str, Any]:
    """Parse a bundle's manifest, raising BundleError with the file name on any problem."""
    mpath = Path(path) / MANIFEST
    if not mpath.is_file():
        raise BundleError(f"{mpath}: not a bundle (manifest.json missing)")
    try:
        return json.loads(mpath.read_text())
    except json.JSONDecodeError as exc:
        raise BundleError(f"{mpath}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc


def load_bundle_files(path: str | Path, *, domain: str, verify_hashes: bool = True) -> BundleFiles:
    """Load and check a bundle directory written by `save_bundle_files`."""
    root = Path(path)
    manifest = read_manifest(root)
    if manifest.get("format_version") != FORMAT_VERSION:
        raise BundleError(
            f"{root / MANIFEST}: bundle format version {manifest.get('format_version')} does not match this code's "
            f"version {FORMAT_VERSION}; rebuild the bundle with this version of cuae"
        )
    if manifest.get("domain") != domain:
        raise BundleError(f"{root / MANIFEST}: bundle domain is {manifest.get('domain')!r}, expected {domain!r}")
    hashes: dict[str, str] = manifest.get("files", {})
    for fname in (CONFIG, WEIGHTS):
        if fname not in hashes or not (root / fname).is_file():
            raise BundleError(f"{root / fname}: missing from the bundle")
    if verify_hashes:
        for fname, digest in hashes.items():
            fpath = root / fname
            if not fpath.is_file():
                raise BundleError(f"{fpath}: listed in the manifest but missing")
            if file_sha256(fpath) != digest:
                raise BundleError(f"{fpath}: sha256 does not match the manifest (file changed or corrupted)")
    try:
        config = json.loads((root / CONFIG).read_text())
    except json.JSONDecodeError as exc:
        raise BundleError(f"{root / CONFIG}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
    state_dict = load_weights(root / WEIGHTS)
    extras = {n: root / n for n in hashes if n not in (CONFIG, WEIGHTS)}
    return BundleFiles(root, config, state_dict, manifest, manifest.get("bundle_hash", ""), extras)


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    """A safetensors file as a state dict, refusing an unreadable file and non-finite floating-point weights.

    A corrupted header (SafetensorError "header too large", ...) or NaN/inf weights become one BundleError naming
    the file (and the tensor), so `cuae serve` exits 2 with one line instead of failing later in the warm-up.
    """
    try:
        state_dict = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise BundleError(f"{path}: not a readable safetensors file ({type(exc).__name__}: {exc})") from exc
    for name, tensor in state_dict.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise BundleError(f"{path}: tensor {name!r} has {bad} non-finite values (NaN or inf); "
                              "the weights are corrupted or the training diverged")
    return state_dict


def check_state_dict(module: torch.nn.Module, state_dict: dict[str, torch.Tensor], where: str) -> None:
    """Load `state_dict` strictly into `module`, turning key/shape mismatches into a BundleError naming `where`."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = [k for k in own if k in state_dict and own[k].shape != state_dict[k].shape]
    if missing or unexpected or shapes:
        raise BundleError(
            f"{where}: weights do not match the model built from its config "
            f"(missing {missing[:5]}, unexpected {unexpected[:5]}, shape mismatch {shapes[:5]})"
        )
    module.load_state_dict(state_dict, strict=True)
