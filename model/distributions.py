"""Gaussian distributions the models and metrics share: diagonal Gaussians, Gaussian mixtures and their losses.

- `kl_diag_gaussians`, `diag_gaussian_log_prob`: closed forms for diagonal Gaussians given (mu, logvar).
- `GaussianMixture`: batched mixture with full (lower-triangular factor) covariances; diagonal via `.diagonal`.
- `gmm_kl_terms`: the paper's mixture KL (Eq. 5, L_KL-GMM): component KL plus KL of the weights.
- `gmm_reconstruction_terms`: the paper's GMM reconstruction loss (Eq. 6, L_REC-GMM): NLL of the winner component's
  centroid with its covariance, plus KL of the weights to the one-hot winner.
- `gaussian_nll_2d`: per-step 2-D Gaussian NLL by a closed-form 2x2 Cholesky (stable, batched).
"""

from __future__ import annotations

import math

import torch

LOG_2PI = math.log(2.0 * math.pi)


def kl_diag_gaussians(
    mu_q: torch.Tensor, logvar_q: torch.Tensor, mu_p: torch.Tensor, logvar_p: torch.Tensor
) -> torch.Tensor:
    """KL(q || p) (...) between diagonal Gaussians, summed over the last (D) dim."""
    var_ratio = torch.exp(logvar_q - logvar_p)
    maha = (mu_q - mu_p).pow(2) * torch.exp(-logvar_p)
    return 0.5 * (var_ratio + maha - 1.0 - (logvar_q - logvar_p)).sum(-1)


def diag_gaussian_log_prob(x: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """log N(x; mu, diag(exp(logvar))) (...), summed over the last (D) dim."""
    return -0.5 * (LOG_2PI + logvar + (x - mu).pow(2) * torch.exp(-logvar)).sum(-1)


def gaussian_nll_2d(err: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """-log N(err; 0, cov) (...) for 2-D errors, via the closed-form Cholesky of the 2x2 covariance.

    Args:
        err: (..., 2) prediction minus ground truth, m.
        cov: (..., 2, 2) symmetric positive definite covariance, m^2. The Schur complement is clamped at 1e-12 of
            the first variance so that a near-singular covariance gives a large but finite NLL.
    """
    a = cov[..., 0, 0]
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    d = cov[..., 1, 1]
    if bool((a <= 0).any()):
        raise ValueError("gaussian_nll_2d: cov[..., 0, 0] must be positive")
    l11 = torch.sqrt(a)
    l21 = b / l11
    schur = (d - l21 * l21).clamp_min(a * 1e-12)
    l22 = torch.sqrt(schur)
    y1 = err[..., 0] / l11
    y2 = (err[..., 1] - l21 * y1) / l22
    return 0.5 * (y1 * y1 + y2 * y2) + torch.log(l11) + torch.log(l22) + LOG_2PI


class GaussianMixture:
    """Batched Gaussian mixture: sum_c w_c N(mu_c, L_c L_c^T).

    Args:
        log_weights: (..., C) log mixture weights (normalised here with logsumexp).
        means: (..., C, D)
        scale_tril: (..., C, D, D) lower-triangular factors with positive diagonals.
    """

    def __init__(self, log_weights: torch.Tensor, means: torch.Tensor, scale_tril: torch.Tensor) -> None:
        if means.dim() < 2 or log_weights.shape != means.shape[:-1]:
            raise ValueError(f"log_weights {tuple(log_weights.shape)} must equal means {tuple(means.shape)}[:-1]")
        D = means.shape[-1]
        if scale_tril.shape != (*means.shape, D):
            raise ValueError(f"scale_tril must be {(*means.shape, D)}; got {tuple(scale_tril.shape)}")
        self.log_weights = log_weights - torch.logsumexp(log_weights, dim=-1, keepdim=True)
        self.means = means
        self.scale_tril = scale_tril

    @classmethod
    def diagonal(cls, log_weights: torch.Tensor, means: torch.Tensor, std: torch.Tensor) -> GaussianMixture:
        """Mixture of diagonal Gaussians, std (..., C, D)."""
        return cls(log_weights, means, torch.diag_embed(std))

    @classmethod
    def from_covariances(cls, log_weights: torch.Tensor, means: torch.Tensor, covs: torch.Tensor) -> GaussianMixture:
        """Mixture from covariances (..., C, D, D) (Cholesky-factorised here)."""
        return cls(log_weights, means, torch.linalg.cholesky(covs))

    @property
    def n_components(self) -> int:
        return self.means.shape[-2]

    @property
    def dim(self) -> int:
        return self.means.shape[-1]

    @property
    def batch_shape(self) -> torch.Size:
        return self.means.shape[:-2]

    @property
    def weights(self) -> torch.Tensor:
        return self.log_weights.exp()

    @property
    def covariances(self) -> torch.Tensor:
        return self.scale_tril @ self.scale_tril.transpose(-1, -2)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> GaussianMixture:
        return GaussianMixture(
            self.log_weights.to(device=device, dtype=dtype),
            self.means.to(device=device, dtype=dtype),
            self.scale_tril.to(device=device, dtype=dtype),
        )

    def component_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """log N(x; mu_c, Sigma_c) (..., C) for x (..., D) broadcastable against the batch shape.

        An unbatched mixture solves C triangular systems with all points as right-hand sides (no per-point copies
        of the factors), so scoring N points costs O(N C D^2) time and O(N C D) memory.
        """
        log_det = torch.log(torch.diagonal(self.scale_tril, dim1=-2, dim2=-1)).sum(-1)  # (..., C)
        if not self.batch_shape:
            pts = x.reshape(-1, self.dim)  # (N, D)
            diff = pts.T.unsqueeze(0) - self.means.unsqueeze(-1)  # (C, D, N)
            y = torch.linalg.solve_triangular(self.scale_tril, diff, upper=False)  # (C, D, N)
            maha = y.pow(2).sum(1).T.reshape(*x.shape[:-1], self.n_components)
            return -0.5 * maha - log_det - 0.5 * self.dim * LOG_2PI
        diff = (x.unsqueeze(-2) - self.means).unsqueeze(-1)  # (..., C, D, 1)
        L = self.scale_tril.expand(*diff.shape[:-1], self.dim)
        y = torch.linalg.solve_triangular(L, diff, upper=False).squeeze(-1)  # (..., C, D)
        return -0.5 * y.pow(2).sum(-1) - log_det - 0.5 * self.dim * LOG_2PI

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """log sum_c w_c N(x; mu_c, Sigma_c) (...)."""
        return torch.logsumexp(self.log_weights + self.component_log_prob(x), dim=-1)

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n draws (n, ..., D): a component per draw from the weights, then mu_c + L_c eps."""
        if generator is None:
            raise ValueError("GaussianMixture.sample needs an explicit torch.Generator")
        C, D = self.n_components, self.dim
        probs = self.weights.reshape(-1, C).to(generator.device, torch.float64)  # (Bf, C)
        comp = torch.multinomial(probs, n, replacement=True, generator=generator).to(self.means.device)  # (Bf, n)
        eps = torch.randn((probs.shape[0], n, D), generator=generator, device=generator.device, dtype=self.means.dtype)
        eps = eps.to(self.means.device)
        means = self.means.reshape(-1, C, D)
        idx = comp.unsqueeze(-1)
        mu = means.gather(1, idx.expand(-1, -1, D))  # (Bf, n, D)
        L = self.scale_tril
        nb = L.dim() - 3
        if nb > 0 and all(st == 0 for st in L.stride()[:nb]):
            # factors shared across the batch (e.g. a conditioned mixture): one (D, D) matmul per component
            shared = L[(0,) * nb]  # (C, D, D)
            z = mu.clone()
            for c in range(C):
                sel = comp == c
                if bool(sel.any()):
                    z[sel] += eps[sel] @ shared[c].T
        else:
            Lf = L.expand(*self.batch_shape, C, D, D).reshape(-1, C, D, D)
            Lc = Lf.gather(1, idx.unsqueeze(-1).expand(-1, -1, D, D))  # (Bf, n, D, D)
            z = mu + (Lc @ eps.unsqueeze(-1)).squeeze(-1)
        return z.transpose(0, 1).reshape(n, *self.batch_shape, D)


def categorical_kl(log_p: torch.Tensor, log_q: torch.Tensor) -> torch.Tensor:
    """KL(p || q) (...) of categoricals given (normalised) log-probabilities over the last dim."""
    p = log_p.exp()
    return torch.where(p > 0, p * (log_p - log_q), torch.zeros_like(p)).sum(-1)


def gmm_kl_terms(
    post_logw: torch.Tensor,
    post_mu: torch.Tensor,
    post_logvar: torch.Tensor,
    prior_logw: torch.Tensor,
    prior_mu: torch.Tensor,
    prior_logvar: torch.Tensor,
    winner: torch.Tensor | None,
    detach_posterior_weights: bool = False,
) -> dict[str, torch.Tensor]:
    """The paper's mixture KL (Eq. 5) between a diagonal posterior GMM and a diagonal prior GMM.

    Components are paired by index. As the authors (reference 2.4, term 3), only the winner component's KL counts
    when `winner` (B,) is given; `winner=None` gives the paper's literal sum over all C components.
    kl_weights = KL(Cat(w_post) || Cat(w_prior)); the authors detach w_post here (`detach_posterior_weights`).

    Args:
        post_logw, prior_logw: (B, C) log weights (normalised here).
        post_mu, post_logvar, prior_mu, prior_logvar: (B, C, D).
        winner: (B,) long index of the winner component, or None.
    Returns:
        dict(kl_component (B,), kl_weights (B,)).
    """
    kl_c = kl_diag_gaussians(post_mu, post_logvar, prior_mu, prior_logvar)  # (B, C)
    if winner is None:
        kl_component = kl_c.sum(-1)
    else:
        kl_component = kl_c.gather(-1, winner.long().unsqueeze(-1)).squeeze(-1)
    log_p = torch.log_softmax(post_logw, dim=-1)
    if detach_posterior_weights:
        log_p = log_p.detach()
    kl_weights = categorical_kl(log_p, torch.log_softmax(prior_logw, dim=-1))
    return {"kl_component": kl_component, "kl_weights": kl_weights}


def winner_component(centroids: torch.Tensor, gt: torch.Tensor, clip_m: float = 20.0) -> torch.Tensor:
    """(B,) index of the component whose centroid (B, C, T, 2) is closest to gt (B, T, 2).

    Distance = mean over steps of the per-step L2 error clipped at `clip_m` (authors: 20 m).
    """
    d = torch.linalg.vector_norm(centroids - gt.unsqueeze(1), dim=-1).clamp_max(clip_m)  # (B, C, T)
    return d.mean(-1).argmin(-1)


def gmm_reconstruction_terms(
    centroids: torch.Tensor,
    cov: torch.Tensor,
    post_logw: torch.Tensor,
    gt: torch.Tensor,
    screen_eps: float = 1e-6,
    clip_m: float = 20.0,
    authors_direction: bool = False,
) -> dict[str, torch.Tensor]:
    """The paper's GMM reconstruction loss (Eq. 6) per sample.

    nll_winner = mean over the T steps of -log N(gt_t; centroid_c*,t, cov_c*,t) for the winner c*;
    kl_onehot = KL(w_post || w_y), w_y the one-hot winner "screened" as w + eps (1/C - w) so that it is finite.
    `authors_direction=True` gives the authors' F.kl_div form instead: KL(w_y || w_post) averaged over C.

    Args:
        centroids: (B, C, T, 2) decoded component centroids; cov: (B, C, T, 2, 2).
        post_logw: (B, C) posterior log weights; gt: (B, T, 2).
    Returns:
        dict(winner (B,) long, nll_winner (B,), kl_onehot (B,)).
    """
    winner = winner_component(centroids.detach(), gt, clip_m)
    B, C = post_logw.shape
    idx = winner.view(B, 1, 1, 1)
    mu_w = centroids.gather(1, idx.expand(-1, 1, *centroids.shape[2:])).squeeze(1)  # (B, T, 2)
    cov_w = cov.gather(1, idx.unsqueeze(-1).expand(-1, 1, *cov.shape[2:])).squeeze(1)  # (B, T, 2, 2)
    nll = gaussian_nll_2d(mu_w - gt, cov_w).mean(-1)
    onehot = torch.nn.functional.one_hot(winner, C).to(post_logw.dtype)
    target = onehot + screen_eps * (1.0 / C - onehot)
    w = torch.softmax(post_logw, dim=-1)
    w = w + screen_eps * (1.0 / C - w)
    if authors_direction:
        kl = (target * (target.log() - w.log())).mean(-1)
    else:
        kl = (w * (w.log() - target.log())).sum(-1)
    return {"winner": winner, "nll_winner": nll, "kl_onehot": kl}
