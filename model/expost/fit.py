"""Ex-post mixtures (paper Sec. III-B.2), the fit: EM of a Gaussian mixture to latent encodings, XP / CXP datasets.

Conditioning of a fitted mixture: model.expost.condition; files: model.expost.io; `model.expost` re-exports all.

XP fits the mixture to posterior encodings z_post; CXP fits it to concatenated pairs [z_post; z_prior] and, at
inference, conditions the joint mixture on a prior latent (the *last* Dc dims by default):
    mu_1|2   = mu_1 + S_12 S_22^-1 (z_2 - mu_2)
    S_1|2    = S_11 - S_12 S_22^-1 S_21
    w_c|z_2  = w_c N(z_2; mu_2, S_22) / sum_c' w_c' N(z_2; mu_2', S_22')
computed with Cholesky solves and log-space weights. The prior sigma point to condition on is the one of highest
marginal density p(z_2) (paper, `mode="max"`); the authors' code takes the lowest (`mode="min"`).

EM (`fit_gmm`): full covariances, k-means++ init (seeded greedy k-means++ and optional Lloyd steps, then one hard
M-step), covariance regularisation `reg_covar * I`, stopping when the mean log-likelihood changes by less than `tol`
(sklearn's and pycave's rule), at most `max_iter` iterations. One pass over the data per iteration does the E-step
and accumulates the M-step statistics, chunk by chunk, without a Python loop over components:
    log N(x; mu_c, S_c) = q(x) . a_c + x . b_c + c_c,  q(x) = upper-triangular products x_i x_j (D(D+1)/2 values),
so the E-step is one matmul (n, D(D+1)/2) x (D(D+1)/2, C) and the M-step statistics sum_n r_nc q(x_n) another.
Data are centred on their mean first; the quadratic features are computed once and kept when they fit in
`feature_cache_bytes` (2 GiB: 200,000 x 64-D points in float32), else per chunk in every iteration.
The heavy matmuls run in `EMConfig.dtype` (float32 by default: about twice as fast as float64 on CPU, with mean
log-likelihoods equal to ~1e-5 relative on well-scaled data); statistics are accumulated and parameters kept in
float64. Use dtype="float64" for badly scaled data (components whose variance
is tiny relative to their distance from the data mean). Runs on any device the data live on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from model.clustering import kmeans
from model.distributions import LOG_2PI, GaussianMixture


@dataclass
class EMConfig:
    n_components: int = 50
    max_iter: int = 100
    tol: float = 1e-3  # on the change of the mean log-likelihood per sample
    reg_covar: float = 1e-6  # added to every covariance diagonal
    init: str = "kmeans++"  # "kmeans++" seeds (+ kmeans_iter Lloyd steps) or "random" (random data points)
    kmeans_iter: int = 0  # Lloyd iterations after k-means++ seeding (0: the seeds as they are)
    dtype: str = "float32"  # compute dtype of the big matmuls: "float32" or "float64"
    chunk_size: int = 16384  # rows per chunk (memory ~ chunk_size * D^2 / 2 values)
    feature_cache_bytes: int = 2**31  # keep all quadratic features in memory when they fit (else per chunk)

    def validate(self) -> None:
        if self.n_components < 1:
            raise ValueError(f"EMConfig.n_components must be >= 1; got {self.n_components}")
        if self.max_iter < 1:
            raise ValueError(f"EMConfig.max_iter must be >= 1; got {self.max_iter}")
        if self.tol < 0 or self.reg_covar < 0:
            raise ValueError("EMConfig.tol and EMConfig.reg_covar must be >= 0")
        if self.init not in ("kmeans++", "random"):
            raise ValueError(f"EMConfig.init must be 'kmeans++' or 'random'; got {self.init!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"EMConfig.dtype must be 'float32' or 'float64'; got {self.dtype!r}")
        if self.chunk_size < 1:
            raise ValueError(f"EMConfig.chunk_size must be >= 1; got {self.chunk_size}")


@dataclass
class FittedGMM:
    weights: torch.Tensor  # (C,) float64, sums to 1
    means: torch.Tensor  # (C, D) float64
    covs: torch.Tensor  # (C, D, D) float64, symmetric positive definite
    loglik_history: list[float] = field(default_factory=list)  # mean log-likelihood per sample, per iteration
    converged: bool = False
    n_iter: int = 0

    @property
    def n_components(self) -> int:
        return self.means.shape[0]

    @property
    def dim(self) -> int:
        return self.means.shape[1]

    def to_mixture(self) -> GaussianMixture:
        return GaussianMixture(self.weights.log(), self.means, _safe_cholesky(self.covs))

    def mean_log_likelihood(self, x: torch.Tensor, chunk_size: int = 4096) -> float:
        """Mean log-likelihood per sample of x (N, D) in float64 (triangular solves, chunked)."""
        mix = self.to_mixture()
        total = 0.0
        for start in range(0, x.shape[0], chunk_size):
            total += float(mix.log_prob(x[start : start + chunk_size].to(torch.float64)).sum())
        return total / x.shape[0]


def _safe_cholesky(cov: torch.Tensor, max_tries: int = 8) -> torch.Tensor:
    """Cholesky factor of (..., D, D); adds growing jitter to the diagonal of the matrices that fail."""
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    L, info = torch.linalg.cholesky_ex(cov)
    if not bool((info > 0).any()):
        return L
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    scale = torch.diagonal(cov, dim1=-2, dim2=-1).abs().mean(-1).clamp_min(1e-12)[..., None, None]
    jitter = 1e-10
    for _ in range(max_tries):
        bad = (info > 0)[..., None, None]
        L_try, info_try = torch.linalg.cholesky_ex(cov + jitter * scale * eye)
        L = torch.where(bad, L_try, L)
        info = torch.where(info > 0, info_try, info)
        if not bool((info > 0).any()):
            return L
        jitter *= 100.0
    raise ValueError("covariance is not positive definite even with jitter (check the data / reg_covar)")


class _QuadFeatures:
    """Upper-triangular quadratic features q(x) = (x_i x_j)_{i<=j} and the packing of symmetric matrices."""

    def __init__(self, D: int, device: torch.device) -> None:
        self.D = D
        iu = torch.triu_indices(D, D, device=device)
        self.i, self.j = iu[0], iu[1]
        self.offdiag_factor = torch.where(self.i == self.j, 1.0, 2.0).to(torch.float64)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """(n, P) features, row-block by row-block (x_i * x_i..D) into one buffer (no index gathers)."""
        out = torch.empty(x.shape[0], self.i.numel(), dtype=x.dtype, device=x.device)
        offset = 0
        for i in range(self.D):
            width = self.D - i
            torch.mul(x[:, i : i + 1], x[:, i:], out=out[:, offset : offset + width])
            offset += width
        return out

    def pack_quadratic_form(self, A: torch.Tensor) -> torch.Tensor:
        """(C, P) coefficients so that q(x) . a_c = x^T A_c x for symmetric A (C, D, D)."""
        return A[:, self.i, self.j] * self.offdiag_factor

    def unpack(self, s: torch.Tensor) -> torch.Tensor:
        """(C, D, D) symmetric matrices from packed upper triangles (C, P)."""
        out = torch.zeros(s.shape[0], self.D, self.D, dtype=s.dtype, device=s.device)
        out[:, self.i, self.j] = s
        out[:, self.j, self.i] = s
        return out


@dataclass
class _Stats:
    nk: torch.Tensor  # (C,)
    s1: torch.Tensor  # (C, D)
    s2: torch.Tensor  # (C, P)
    loglik_sum: float = 0.0


def _m_step(stats: _Stats, feats: _QuadFeatures, n: int, reg_covar: float) -> tuple:
    nk = stats.nk + 10 * torch.finfo(torch.float64).eps
    means = stats.s1 / nk[:, None]
    covs = feats.unpack(stats.s2) / nk[:, None, None] - means[:, :, None] * means[:, None, :]
    covs = covs + reg_covar * torch.eye(feats.D, dtype=covs.dtype, device=covs.device)
    return nk / n, means, covs


def _e_step_coefficients(weights: torch.Tensor, means: torch.Tensor, covs: torch.Tensor, feats: _QuadFeatures):
    """Per-component (a (P, C), b (D, C), c (C,)) with log w_c + log N(x; mu_c, S_c) = q(x).a_c + x.b_c + c_c."""
    L = _safe_cholesky(covs)
    prec = torch.cholesky_inverse(L)  # (C, D, D)
    prec = 0.5 * (prec + prec.transpose(-1, -2))
    pm = (prec @ means.unsqueeze(-1)).squeeze(-1)  # (C, D)
    log_det = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    a = -0.5 * feats.pack_quadratic_form(prec)  # (C, P)
    c = torch.log(weights) - 0.5 * (pm * means).sum(-1) - 0.5 * log_det - 0.5 * feats.D * LOG_2PI
    return a.T.contiguous(), pm.T.contiguous(), c


def _pass(
    x: torch.Tensor, coef: tuple, feats: _QuadFeatures, C: int, chunk: int, q_all: torch.Tensor | None
) -> _Stats:
    """One pass over x: responsibilities per chunk (E-step) and the float64 M-step statistics.

    q_all: (N, P) cached quadratic features, or None to compute them chunk by chunk.
    """
    D = x.shape[1]
    dev = x.device
    stats = _Stats(
        nk=torch.zeros(C, dtype=torch.float64, device=dev),
        s1=torch.zeros(C, D, dtype=torch.float64, device=dev),
        s2=torch.zeros(C, feats.i.numel(), dtype=torch.float64, device=dev),
    )
    loglik = torch.zeros((), dtype=torch.float64, device=dev)
    for start in range(0, x.shape[0], chunk):
        xc = x[start : start + chunk]
        q = feats(xc) if q_all is None else q_all[start : start + chunk]  # (n, P)
        r, ll = _soft_resp(xc, q, coef)  # (n, C), scalar
        loglik = loglik + ll
        stats.nk += r.sum(0, dtype=torch.float64)
        stats.s1 += (r.T @ xc).to(torch.float64)
        stats.s2 += (r.T @ q).to(torch.float64)
    stats.loglik_sum = float(loglik)
    return stats


def _soft_resp(xc: torch.Tensor, q: torch.Tensor, coef: tuple) -> tuple:
    a, b, c = coef
    logp = q @ a + xc @ b + c  # (n, C)
    lse = torch.logsumexp(logp, dim=1, keepdim=True)
    return torch.exp(logp - lse), lse.sum(dtype=torch.float64)


def _initial_labels(x: torch.Tensor, cfg: EMConfig, generator: torch.Generator) -> torch.Tensor:
    N = x.shape[0]
    if cfg.init == "random":
        idx = torch.randperm(N, generator=generator, device=generator.device)[: cfg.n_components].to(x.device)
        centres = x[idx]
        d = (x * x).sum(1, keepdim=True) - 2 * x @ centres.T + (centres * centres).sum(1)
        return d.argmin(1)
    return kmeans(x.unsqueeze(0), cfg.n_components, generator, max_iter=cfg.kmeans_iter).labels[0]


def initial_gmm(x: torch.Tensor, cfg: EMConfig, generator: torch.Generator) -> FittedGMM:
    """The EM starting point: k-means++ (or random) labels, then one hard M-step. x (N, D)."""
    cfg.validate()
    x64 = x.to(torch.float64)
    centre = x64.mean(0)
    xc = (x64 - centre).to(getattr(torch, cfg.dtype))
    labels = _initial_labels(xc, cfg, generator)
    feats = _QuadFeatures(x.shape[1], x.device)
    C = cfg.n_components

    onehot = torch.nn.functional.one_hot(labels, C).to(xc.dtype)  # (N, C) hard responsibilities
    stats = _Stats(
        nk=onehot.sum(0, dtype=torch.float64),
        s1=(onehot.T @ xc).to(torch.float64),
        s2=torch.zeros(C, feats.i.numel(), dtype=torch.float64, device=x.device),
    )
    for start in range(0, xc.shape[0], cfg.chunk_size):
        rows = slice(start, start + cfg.chunk_size)
        stats.s2 += (onehot[rows].T @ feats(xc[rows])).to(torch.float64)
    w, mu, cov = _m_step(stats, feats, x.shape[0], cfg.reg_covar)
    return FittedGMM(weights=w, means=mu + centre, covs=cov)


def fit_gmm(
    x: torch.Tensor,
    cfg: EMConfig,
    generator: torch.Generator | None,
    progress: Callable[[int, float], None] | None = None,
    init: FittedGMM | None = None,
) -> FittedGMM:
    """Fit a full-covariance Gaussian mixture to x (N, D) by EM (module docstring).

    Args:
        x: (N, D) data on any device; N >= n_components.
        cfg: EMConfig.
        generator: explicit torch.Generator for the init (not needed when `init` is given).
        progress: called as progress(iteration, mean_loglik) after each iteration.
        init: start from these parameters instead of the k-means++ init (used by the benchmark).
    Returns:
        FittedGMM with float64 parameters on x's device.
    """
    cfg.validate()
    if x.dim() != 2:
        raise ValueError(f"x must be (N, D); got {tuple(x.shape)}")
    N, D = x.shape
    if N < cfg.n_components:
        raise ValueError(f"need at least n_components={cfg.n_components} points; got N={N}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError("fit_gmm: x contains non-finite values")
    if init is None:
        if generator is None:
            raise ValueError("fit_gmm needs an explicit torch.Generator for its init (or pass init=)")
        init = initial_gmm(x, cfg, generator)
    if init.means.shape != (cfg.n_components, D):
        raise ValueError(f"init means must be {(cfg.n_components, D)}; got {tuple(init.means.shape)}")
    x64 = x.to(torch.float64)
    centre = x64.mean(0)
    xc = (x64 - centre).to(getattr(torch, cfg.dtype))
    del x64
    feats = _QuadFeatures(D, x.device)
    fits = N * feats.i.numel() * xc.element_size() <= cfg.feature_cache_bytes
    q_all = torch.cat([feats(xc[s : s + cfg.chunk_size]) for s in range(0, N, cfg.chunk_size)]) if fits else None
    weights = init.weights.to(x.device, torch.float64)
    means = init.means.to(x.device, torch.float64) - centre
    covs = init.covs.to(x.device, torch.float64)
    history: list[float] = []
    converged = False
    n_iter = 0
    for n_iter in range(1, cfg.max_iter + 1):  # noqa: B007 - reported
        a, b, c = _e_step_coefficients(weights, means, covs, feats)
        coef = (a.to(xc.dtype), b.to(xc.dtype), c.to(xc.dtype))
        stats = _pass(xc, coef, feats, cfg.n_components, cfg.chunk_size, q_all)
        weights, means, covs = _m_step(stats, feats, N, cfg.reg_covar)
        history.append(stats.loglik_sum / N)
        if progress is not None:
            progress(n_iter, history[-1])
        if len(history) >= 2 and abs(history[-1] - history[-2]) < cfg.tol:
            converged = True
            break
    return FittedGMM(
        weights=weights, means=means + centre, covs=covs, loglik_history=history, converged=converged, n_iter=n_iter
    )


# ---------------------------------------------------------------------------------------------------------------
# datasets for XP / CXP


def xp_dataset(z_post: torch.Tensor) -> torch.Tensor:
    """XP data (N*K, D) from posterior encodings (N, K, D) or (N, D)."""
    return z_post.reshape(-1, z_post.shape[-1]).detach()


PAIRINGS = ("permutations", "independent", "index", "hungarian")


def pair_latents(
    z_post: torch.Tensor,
    z_prior: torch.Tensor,
    generator: torch.Generator | None = None,
    pairing: str = "permutations",
    n_permutations: int = 1000,
) -> torch.Tensor:
    """The prior latents (B, K, D) reordered so that row k pairs with posterior latent k (the CXP coupling).

    One function for every CXP fit (trajectory and image models). pairing:
    - "permutations" (authors, reference section 3): the best of `n_permutations` random permutations of the prior
      points, shared across the batch, chosen per element by the summed L2 distance sum_k |z_post,k - z_prior,pi(k)|.
    - "independent": one uniformly random permutation per element (the product coupling q(z|x,y) p(z|x): within a
      sample the two draws carry no information about each other, so p(z_post | z_prior) of the fitted mixture
      keeps the posterior's spread).
    - "index": point k with point k (for sigma points in a fixed order, the same axis and sign). Within a sample the
      posterior point is then an affine function of the prior point, which collapses the conditional spread; kept
      only to measure that.
    - "hungarian": the optimal assignment (scipy), the limit of "permutations" as n_permutations grows.
    """
    if z_post.shape != z_prior.shape or z_post.dim() != 3:
        shapes = f"{tuple(z_post.shape)}, {tuple(z_prior.shape)}"
        raise ValueError(f"z_post and z_prior must both be (B, K, D); got {shapes}")
    if pairing not in PAIRINGS:
        raise ValueError(f"pairing must be one of {PAIRINGS}; got {pairing!r}")
    z_post, z_prior = z_post.detach(), z_prior.detach()
    B, K, D = z_post.shape
    if pairing == "index":
        return z_prior
    if pairing == "hungarian":
        from scipy.optimize import linear_sum_assignment

        dist = torch.cdist(z_post, z_prior).cpu().numpy()
        order = torch.stack([torch.as_tensor(linear_sum_assignment(d)[1]) for d in dist])
    else:
        if generator is None:
            raise ValueError(f"pairing {pairing!r} needs an explicit torch.Generator")
        if pairing == "independent":
            order = torch.rand(B, K, generator=generator, device=generator.device).argsort(-1)
        else:
            if n_permutations < 1:
                raise ValueError(f"n_permutations must be >= 1; got {n_permutations}")
            keys = torch.rand(n_permutations, K, generator=generator, device=generator.device)
            perms = keys.argsort(-1).to(z_post.device)  # (P, K)
            dist = torch.cdist(z_post, z_prior)  # (B, K, K) post k vs prior j
            rows = torch.arange(K, device=z_post.device).expand(n_permutations, K)
            cost = dist[:, rows, perms].sum(-1)  # (B, P)
            order = perms[cost.argmin(-1)]  # (B, K)
    order = order.to(z_prior.device)
    return z_prior.gather(1, order.unsqueeze(-1).expand(B, K, D))


def cxp_pairs(
    z_post: torch.Tensor,
    z_prior: torch.Tensor,
    generator: torch.Generator | None = None,
    pairing: str = "permutations",
    n_permutations: int = 1000,
) -> torch.Tensor:
    """CXP data (B*K, 2D): rows [z_post ; matched z_prior] from (B, K, D) posterior and prior latents
    (`pair_latents` for the pairings)."""
    matched = pair_latents(z_post, z_prior, generator, pairing, n_permutations)
    B, K, D = z_post.shape
    return torch.cat([z_post.detach(), matched], dim=-1).reshape(B * K, 2 * D)
