"""CXP pairing rules against the spread of the conditional they produce, on a toy joint Gaussian latent (D = 32).

Toy (issue 9, section 3.1): N contexts s ~ N(0, 0.45^2 I); prior N(s, 1.2^2 I); posterior N(s + 0.3 e, diag sq^2),
e ~ N(0, I), sq ~ U(0.8, 1.2) (the posterior variances sum to about 32.5). All 2D+1 = 65 sigma points of each
posterior and prior, paired by each rule of model.expost.pair_latents, a C-component joint mixture fitted by the
core EM, conditioned on prior points, and 2,000 draws per condition point: the trace of their covariance against the
posterior's own variance sum. A rule that keeps the posterior's spread gives a trace >= that sum (the product
coupling adds the spread of posterior means among contexts that fit the prior point).

    python -m benchmarks.cxp_pairing [--quick]
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.common import environment, timed, write_result
from model.expost import PAIRINGS, EMConfig, condition_gmm, cxp_pairs, fit_gmm
from model.sampling import sigma_points


def toy_latents(N: int, D: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Sigma points (N, 2D+1, D) of the toy posteriors and priors, and the mean posterior variance sum."""
    s = 0.45 * torch.randn(N, D, generator=g, dtype=torch.float64)
    e = torch.randn(N, D, generator=g, dtype=torch.float64)
    sq = 0.8 + 0.4 * torch.rand(N, D, generator=g, dtype=torch.float64)
    sp = torch.full((N, D), 1.2, dtype=torch.float64)
    return sigma_points(s + 0.3 * e, sq), sigma_points(s, sp), float((sq**2).sum(-1).mean())


def conditional_trace(pairs: torch.Tensor, cond: torch.Tensor, C: int, seed: int) -> float:
    gmm = fit_gmm(pairs, EMConfig(n_components=C, max_iter=30, dtype="float64"), torch.Generator().manual_seed(seed))
    draws = condition_gmm(gmm, cond, "last").sample(2000, torch.Generator().manual_seed(seed + 1))
    return float(draws.var(0).sum(-1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="120 contexts, one component")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    N, comps = (120, (1,)) if args.quick else (300, (1, 3))
    zq, zp, post_var = toy_latents(N, 32, torch.Generator().manual_seed(args.seed))
    cond = zp[:20, 0]  # the prior means of 20 contexts
    rows = {}
    for pairing in PAIRINGS:
        pairs, pair_s = timed(lambda p=pairing: cxp_pairs(zq, zp, torch.Generator().manual_seed(args.seed + 1), p))
        rows[pairing] = {"pair_s": pair_s, **{f"trace_C{C}": conditional_trace(pairs, cond, C, args.seed + 2)
                                              for C in comps}}
        rows[pairing]["keeps_spread_C1"] = rows[pairing]["trace_C1"] >= post_var
    write_result("cxp_pairing", {"quick": args.quick, "contexts": N, "dim": 32, "points_per_context": 65,
                                 "posterior_variance_sum": post_var, "pairings": rows, "env": environment()})


if __name__ == "__main__":
    main()
