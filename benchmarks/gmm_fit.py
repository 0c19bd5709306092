"""Our EM (model.expost.fit_gmm) vs sklearn.mixture.GaussianMixture on the same data and the same init.

Data: N points (200,000) in D=64 drawn from a known C=50-component full-covariance mixture (numpy, seed 0).
Init: our seeded k-means++ seeds, then one hard M-step (`initial_gmm`, timed separately as `init_s`); both
estimators start from exactly these weights, means and precisions (sklearn: weights_init / means_init /
precisions_init; its fit still runs one parameter estimate from `init_params="random_from_data"` before
overriding it, and one final E-step, both inside its timing). Same tol (1e-3 on the change of the mean
log-likelihood), max_iter 100, reg_covar 1e-6, full covariances.
Order: ours, sklearn, ours (alternating, so machine noise hits both); speedup = sklearn time / mean of our times.
loglik_gap: relative gap of the final mean log-likelihood, both evaluated by the same float64 scorer
((ll_sklearn - ll_ours) / |ll_sklearn|, positive when ours is worse).

    python -m benchmarks.gmm_fit [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np
import torch
from sklearn.mixture import GaussianMixture as SkGMM
from threadpoolctl import threadpool_limits

from benchmarks.common import environment, timed, write_result
from model.expost import EMConfig, FittedGMM, fit_gmm, initial_gmm


def make_data(N: int, D: int, C: int, seed: int = 0) -> tuple[np.ndarray, FittedGMM]:
    """N points from a random known mixture: means ~ N(0, 2^2 I), covariances A A^T / 2 + 0.05 I."""
    rng = np.random.default_rng(seed)
    means = rng.normal(0.0, 2.0, (C, D))
    A = rng.normal(0.0, 1.0, (C, D, D)) / np.sqrt(D)
    covs = A @ A.transpose(0, 2, 1) * 0.5 + 0.05 * np.eye(D)
    w = rng.dirichlet(np.full(C, 5.0))
    comp = rng.choice(C, N, p=w)
    L = np.linalg.cholesky(covs)
    x = rng.normal(size=(N, D))
    for c in range(C):
        rows = comp == c
        x[rows] = means[c] + x[rows] @ L[c].T
    truth = FittedGMM(weights=torch.from_numpy(w), means=torch.from_numpy(means), covs=torch.from_numpy(covs))
    return x, truth


def fit_sklearn(x: np.ndarray, cfg: EMConfig, init: FittedGMM) -> SkGMM:
    sk = SkGMM(
        cfg.n_components,
        covariance_type="full",
        tol=cfg.tol,
        reg_covar=cfg.reg_covar,
        max_iter=cfg.max_iter,
        n_init=1,
        init_params="random_from_data",
        weights_init=init.weights.numpy(),
        means_init=init.means.numpy(),
        precisions_init=np.linalg.inv(init.covs.numpy()),
        random_state=0,
    )
    return sk.fit(x)


def sklearn_as_fitted(sk: SkGMM) -> FittedGMM:
    return FittedGMM(
        weights=torch.from_numpy(sk.weights_),
        means=torch.from_numpy(sk.means_),
        covs=torch.from_numpy(sk.covariances_),
        converged=bool(sk.converged_),
        n_iter=int(sk.n_iter_),
    )


def log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N=20,000, D=16, C=10 (under a minute)")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"], help="our EM compute dtype")
    ap.add_argument("--threads", type=int, default=1, help="threads, both sides (1: shared box)")
    args = ap.parse_args(argv)
    N, D, C = (20_000, 16, 10) if args.quick else (200_000, 64, 50)
    torch.set_num_threads(args.threads)
    x, truth = make_data(N, D, C)
    xt = torch.from_numpy(x)
    cfg = EMConfig(n_components=C, max_iter=100, tol=1e-3, reg_covar=1e-6, dtype=args.dtype)
    with threadpool_limits(args.threads):
        init, init_s = timed(lambda: initial_gmm(xt, cfg, torch.Generator().manual_seed(0)))
        log(f"init {init_s:.1f} s")
        ours1, ours1_s = timed(lambda: fit_gmm(xt, cfg, None, init=init))
        log(f"ours {ours1_s:.1f} s, {ours1.n_iter} iterations")
        sk, sk_s = timed(lambda: fit_sklearn(x, cfg, init))
        log(f"sklearn {sk_s:.1f} s, {sk.n_iter_} iterations")
        ours2, ours2_s = timed(lambda: fit_gmm(xt, cfg, None, init=init))
        log(f"ours {ours2_s:.1f} s, {ours2.n_iter} iterations")
        ll_ours = ours1.mean_log_likelihood(xt)
        ll_sk = sklearn_as_fitted(sk).mean_log_likelihood(xt)
        ll_truth = truth.mean_log_likelihood(xt)
    ours_mean_s = statistics.fmean([ours1_s, ours2_s])
    result = {
        "quick": args.quick,
        "n_points": N,
        "dim": D,
        "n_components": C,
        "tol": cfg.tol,
        "max_iter": cfg.max_iter,
        "reg_covar": cfg.reg_covar,
        "ours_dtype": args.dtype,
        "threads": args.threads,
        "init": "shared: our seeded k-means++ seeds + one hard M-step (weights, means, precisions given to sklearn)",
        "init_s": init_s,
        "ours_s": [ours1_s, ours2_s],
        "ours_mean_s": ours_mean_s,
        "sklearn_s": sk_s,
        "speedup": sk_s / ours_mean_s,
        "ours_n_iter": ours1.n_iter,
        "sklearn_n_iter": int(sk.n_iter_),
        "ours_converged": ours1.converged,
        "sklearn_converged": bool(sk.converged_),
        "ours_s_per_iter": ours_mean_s / ours1.n_iter,
        "sklearn_s_per_iter": sk_s / max(int(sk.n_iter_), 1),
        "loglik_ours": ll_ours,
        "loglik_sklearn": ll_sk,
        "loglik_true_mixture": ll_truth,
        "loglik_sklearn_lower_bound": float(sk.lower_bound_),
        "loglik_ours_history": ours1.loglik_history,
        "loglik_gap": (ll_sk - ll_ours) / abs(ll_sk),
        "runs_identical": bool(torch.equal(ours1.means, ours2.means)),
        "env": environment(),
    }
    write_result("gmm_fit", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
