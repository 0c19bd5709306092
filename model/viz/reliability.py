"""Reliability diagram of the top mode's probability (model.metrics.calibration_bins), one PNG per evaluated row.

Bars: the hit rate (the top mode is the min-ADE mode) per probability bin; the diagonal is perfect calibration;
the bar labels are the bin counts. Rows with uniform weights are drawn with the note "weights uniform: n/a".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_reliability(
    bins: dict[str, Any], path: str | Path, *, title: str = "", ece: float | None = None, weighted: bool = True
) -> Path:
    """Write the diagram of `bins` (edges, count, mean_p, hit_rate) to `path` (PNG); returns the path."""
    edges, counts, rates = bins["edges"], bins["count"], bins["hit_rate"]
    if len(edges) != len(counts) + 1 or len(rates) != len(counts):
        raise ValueError("bins: edges must have one entry more than count and hit_rate")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(4.2, 4.2), dpi=100)
    lefts = edges[:-1]
    widths = [b - a for a, b in zip(edges[:-1], edges[1:], strict=True)]
    heights = [r if r is not None else 0.0 for r in rates]
    ax.bar(lefts, heights, width=widths, align="edge", edgecolor="black", color="tab:blue", alpha=0.7,
           label="hit rate")
    for x, w, h, c in zip(lefts, widths, heights, counts, strict=True):
        if c:
            ax.text(x + w / 2, h + 0.01, str(c), ha="center", va="bottom", fontsize=6)
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("top-mode probability")
    ax.set_ylabel("top mode is the min-ADE mode (rate)")
    note = "weights uniform: n/a" if not weighted else f"ECE(top) = {ece:.3f}" if ece is not None else "no samples"
    ax.set_title(f"{title}\n{note}" if title else note, fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
