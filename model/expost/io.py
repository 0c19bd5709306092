"""Fitted mixtures on disk: PATH.safetensors (weights, means, covs in float64) + PATH.json (format, shapes, fit)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from model.expost.fit import EMConfig, FittedGMM

FORMAT = "cuae-expost-gmm"
FORMAT_VERSION = 1


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    if p.is_dir() or str(path).endswith("/"):
        return p / "mixture.safetensors", p / "mixture.json"
    if p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".safetensors"), p.with_name(p.name + ".json")


def save_mixture(path: str | Path, gmm: FittedGMM, meta: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write PATH.safetensors (weights, means, covs float64) and PATH.json (format, shapes, fit, meta, versions).

    `path` is a path without extension, or a directory (then DIR/mixture.*). Returns the two paths written.
    """
    st_path, js_path = _paths(path)
    st_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {
        "weights": gmm.weights.detach().to("cpu", torch.float64).contiguous(),
        "means": gmm.means.detach().to("cpu", torch.float64).contiguous(),
        "covs": gmm.covs.detach().to("cpu", torch.float64).contiguous(),
    }
    save_file(tensors, str(st_path))
    info = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "n_components": gmm.n_components,
        "dim": gmm.dim,
        "loglik_history": [float(v) for v in gmm.loglik_history],
        "converged": bool(gmm.converged),
        "n_iter": int(gmm.n_iter),
        "meta": meta or {},
        "versions": {"torch": torch.__version__},
    }
    js_path.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return st_path, js_path


def load_mixture(path: str | Path) -> tuple[FittedGMM, dict[str, Any]]:
    """Read a mixture written by `save_mixture`; refuses (ValueError naming the file) on any mismatch."""
    st_path, js_path = _paths(path)
    for p in (st_path, js_path):
        if not p.is_file():
            raise ValueError(f"{p}: mixture file not found")
    try:
        info = json.loads(js_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{js_path}: not valid JSON (line {exc.lineno}): {exc.msg}") from exc
    if info.get("format") != FORMAT or info.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{js_path}: format {info.get('format')!r} v{info.get('format_version')!r}, expected {FORMAT!r} "
            f"v{FORMAT_VERSION}"
        )
    tensors = load_file(str(st_path))
    missing = {"weights", "means", "covs"} - set(tensors)
    if missing:
        raise ValueError(f"{st_path}: missing tensors {sorted(missing)}")
    C, D = info.get("n_components"), info.get("dim")
    w, mu, cov = tensors["weights"], tensors["means"], tensors["covs"]
    if w.shape != (C,) or mu.shape != (C, D) or cov.shape != (C, D, D):
        raise ValueError(
            f"{st_path}: shapes weights {tuple(w.shape)}, means {tuple(mu.shape)}, covs {tuple(cov.shape)} do not "
            f"match n_components={C}, dim={D} in {js_path}"
        )
    if not all(bool(torch.isfinite(t).all()) for t in (w, mu, cov)):
        raise ValueError(f"{st_path}: non-finite parameters")
    if bool((w < 0).any()) or not math.isclose(float(w.sum()), 1.0, rel_tol=0, abs_tol=1e-6):
        raise ValueError(f"{st_path}: weights must be non-negative and sum to 1 (sum {float(w.sum()):.6g})")
    if bool((torch.linalg.cholesky_ex(cov).info > 0).any()):
        raise ValueError(f"{st_path}: covariances are not positive definite")
    gmm = FittedGMM(
        weights=w.to(torch.float64),
        means=mu.to(torch.float64),
        covs=cov.to(torch.float64),
        loglik_history=list(info.get("loglik_history", [])),
        converged=bool(info.get("converged", False)),
        n_iter=int(info.get("n_iter", 0)),
    )
    return gmm, info.get("meta", {})


def config_dict(cfg: EMConfig) -> dict[str, Any]:
    """EMConfig as a JSON-ready dict (to store in the mixture's meta)."""
    return asdict(cfg)
