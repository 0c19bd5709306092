"""Summary statistics of a built cache: counts per scenario and split, target speed distribution, slow share.

Slow targets (speed at t0 below 1 m/s) are about 30 % of INTERACTION windows (data.md); parked ones (below
0.1 m/s) are counted separately. These numbers tell whether a metric is dominated by cars that do not move.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from model.data.cache import _read_manifest, open_split

SLOW_MPS = 1.0
PARKED_MPS = 0.1
SPEED_BINS_MPS = (0.0, 0.1, 1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0, float("inf"))


def speed_summary(speed_mps: np.ndarray) -> dict:
    """Percentiles, histogram and slow/parked shares of target speeds at t0."""
    if len(speed_mps) == 0:
        return {"count": 0}
    hist, _ = np.histogram(speed_mps, bins=np.asarray(SPEED_BINS_MPS))
    pct = np.percentile(speed_mps, [5, 25, 50, 75, 95])
    return {
        "count": int(len(speed_mps)),
        "mean_mps": float(speed_mps.mean()),
        "percentiles_mps": {f"p{p}": round(float(v), 3) for p, v in zip((5, 25, 50, 75, 95), pct, strict=True)},
        "histogram": {f"{lo:g}-{hi:g}": int(c) for lo, hi, c in
                      zip(SPEED_BINS_MPS[:-1], SPEED_BINS_MPS[1:], hist, strict=True)},
        "slow_share": round(float((speed_mps < SLOW_MPS).mean()), 4),
        "parked_share": round(float((speed_mps < PARKED_MPS).mean()), 4),
    }


def cache_stats(cache_dir: str | Path) -> dict:
    """Statistics of every split of a cache (reads only the `speed` column and the manifest)."""
    manifest = _read_manifest(Path(cache_dir))
    out = {"cache": str(cache_dir), "counts": manifest["counts"], "splits": {}, "scenarios": {}}
    for split in sorted({s["split"] for s in manifest["shards"]}):
        ds = open_split(cache_dir, split)
        speed = ds.column("speed").astype(np.float64)
        out["splits"][split] = {"files": len(ds.shards), **speed_summary(speed)}
        for scen in sorted(set(ds.scenarios.tolist())):
            sel = ds.scenarios == scen
            per = out["scenarios"].setdefault(scen, {})
            per[split] = {"samples": int(sel.sum()), "slow_share": round(float((speed[sel] < SLOW_MPS).mean()), 4)}
    out["skipped_short_tracks"] = sum(s.get("skipped_short_tracks", 0) for s in manifest["shards"])
    out["gap_frames"] = sum(s.get("gap_frames", 0) for s in manifest["shards"])
    return out


def format_table(stats: dict) -> str:
    """Human-readable table of `cache_stats` output."""
    splits = sorted(stats["splits"])
    lines = [f"{'scenario':32s}" + "".join(f"{s:>10s}" for s in splits) + f"{'slow%':>8s}"]
    for scen, per in sorted(stats["scenarios"].items()):
        n = sum(v["samples"] for v in per.values())
        slow = sum(v["samples"] * v["slow_share"] for v in per.values()) / max(n, 1)
        lines.append(f"{scen:32s}" + "".join(f"{per.get(s, {}).get('samples', 0):>10d}" for s in splits)
                     + f"{100 * slow:>7.1f}%")
    for s in splits:
        st = stats["splits"][s]
        if st.get("count"):
            lines.append(f"{s}: {st['count']} samples from {st['files']} files, mean speed {st['mean_mps']:.2f} m/s, "
                         f"median {st['percentiles_mps']['p50']:.2f}, slow (<{SLOW_MPS:g} m/s) "
                         f"{100 * st['slow_share']:.1f}%, parked (<{PARKED_MPS:g} m/s) {100 * st['parked_share']:.1f}%")
            lines.append("  speed histogram (m/s): " + ", ".join(f"{k}: {v}" for k, v in st["histogram"].items()))
    return "\n".join(lines)
