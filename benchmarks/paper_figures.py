"""The paper's published figures that the benchmarks compare against (Janjos et al., 2023).

PAPER_TABLE1: Table I (INTERACTION), rows in the paper's order as (variant name in model.trajectory.config,
row label, figures): minADE / minFDE in m, NLL in nats at 1 / 2 / 3 s (winner "nll_win_*" or mixture "nll_mix_*").
"""

from __future__ import annotations

# Table I rows in the paper's order: (variant name, row label, paper figures)
PAPER_TABLE1: tuple[tuple[str, str, dict[str, float | None]], ...] = (
    ("cvae_k6", "CVAE K=M=6", dict(minADE=0.149, minFDE=0.478, nll_win_1s=1.846, nll_win_2s=1.877, nll_win_3s=2.167)),
    ("cvae_k65", "CVAE K=M=65", dict(minADE=0.078, minFDE=0.209, nll_win_1s=1.845, nll_win_2s=1.854, nll_win_3s=1.955)),
    ("cuae_k6", "CUAE K=M=6", dict(minADE=0.145, minFDE=0.452, nll_win_1s=1.846, nll_win_2s=1.872, nll_win_3s=2.131)),
    ("cuae_k65", "CUAE K=M=65", dict(minADE=0.087, minFDE=0.170, nll_win_1s=1.845, nll_win_2s=1.846, nll_win_3s=1.899)),
    ("cvae_clusters", "CVAE+clusters", dict(minADE=0.134, minFDE=0.454, nll_mix_1s=1.842, nll_mix_2s=1.928,
                                            nll_mix_3s=2.607, nll_win_1s=-2.685, nll_win_2s=-0.382, nll_win_3s=1.980)),
    ("cuae_clusters", "CUAE+clusters", dict(minADE=0.130, minFDE=0.400, nll_mix_1s=1.850, nll_mix_2s=2.010,
                                            nll_mix_3s=2.780, nll_win_1s=-2.701, nll_win_2s=-1.358, nll_win_3s=1.011)),
    ("cxp_cvae_clusters", "CXP-CVAE+clusters", dict(minADE=0.128, minFDE=0.427, nll_mix_1s=-2.556, nll_mix_2s=3.400,
                                                    nll_mix_3s=6.608)),
    ("cxp_cuae_clusters", "CXP-CUAE+clusters", dict(minADE=0.122, minFDE=0.379, nll_mix_1s=-2.431, nll_mix_2s=0.336,
                                                    nll_mix_3s=2.792)),
    ("gmm_cvae", "GMM-CVAE", dict(minADE=0.101, minFDE=0.301, nll_mix_1s=-0.437, nll_mix_2s=-0.016, nll_mix_3s=1.152)),
    ("gmm_cuae", "GMM-CUAE", dict(minADE=0.097, minFDE=0.283, nll_mix_1s=-0.430, nll_mix_2s=0.053, nll_mix_3s=1.150)),
)

# The CXP rows are an inference method over the trained model of their +clusters row (the paper): one training each
TRAINED_FROM: dict[str, str] = {"cxp_cvae_clusters": "cvae_clusters", "cxp_cuae_clusters": "cuae_clusters"}
