"""Train/val assignment by recording file (never by window: windows of one recording are strongly correlated).

Deterministic: within each scenario, files are ranked by sha256(seed, relative path) and the first
round(val_fraction * n) go to val (at least one where a scenario has two or more files); if fewer than
`min_val_files` files end up in val overall, more are taken round-robin over the scenarios in rank order.
Ranking by a hash (not by position) keeps earlier assignments stable when files are added. v1.2 case files named
`*_val.csv` / `*_train.csv` keep their official split. Explicit `val_files` replace the rule entirely.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass


@dataclass(frozen=True)
class SplitConfig:
    val_fraction: float = 0.1
    min_val_files: int = 10
    seed: int = 0
    val_files: tuple[str, ...] = ()  # relative paths (under the data root) held out explicitly


def _rank(seed: int, rel: str) -> str:
    return hashlib.sha256(f"{seed}:{rel}".encode()).hexdigest()


def assign_splits(files: dict[str, str], cfg: SplitConfig) -> dict[str, str]:
    """files: relative path -> scenario. Returns relative path -> "train" | "val"."""
    if not 0.0 <= cfg.val_fraction < 1.0:
        raise ValueError(f"SplitConfig.val_fraction must be in [0, 1), got {cfg.val_fraction}")
    if cfg.val_files:
        unknown = [f for f in cfg.val_files if f not in files]
        if unknown:
            raise ValueError(f"SplitConfig.val_files: {unknown[0]!r} is not among the data files")
        held = set(cfg.val_files)
        return {f: ("val" if f in held else "train") for f in files}
    out: dict[str, str] = {}
    free: dict[str, list[str]] = {}
    for rel, scen in sorted(files.items()):
        m = re.search(r"_(train|val)\.csv(\.gz)?$", rel)
        if m:  # v1.2 official split
            out[rel] = m.group(1)
        else:
            free.setdefault(scen, []).append(rel)
    leftovers: dict[str, list[str]] = {}
    for scen, rels in sorted(free.items()):
        ranked = sorted(rels, key=lambda r: _rank(cfg.seed, r))
        n_val = round(cfg.val_fraction * len(ranked))
        if cfg.val_fraction > 0 and len(ranked) >= 2:
            n_val = max(n_val, 1)
        n_val = min(n_val, len(ranked) - 1) if len(ranked) >= 2 else 0
        for i, rel in enumerate(ranked):
            out[rel] = "val" if i < n_val else "train"
        leftovers[scen] = ranked[n_val:-1]  # never empty a scenario's train side
    target = min(cfg.min_val_files, sum(len(v) for v in free.values()) // 2) if cfg.val_fraction > 0 else 0
    n_now = sum(1 for rel in out if out[rel] == "val" and rel not in _official(out))
    while n_now < target and any(leftovers.values()):
        for scen in sorted(leftovers):
            if leftovers[scen] and n_now < target:
                out[leftovers[scen].pop(0)] = "val"
                n_now += 1
    return out


def _official(assign: dict[str, str]) -> set[str]:
    return {r for r in assign if re.search(r"_(train|val)\.csv(\.gz)?$", r)}
