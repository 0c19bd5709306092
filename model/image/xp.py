"""Ex-post inference for the image models: XP (unconditional mixture) and CXP (joint mixture, conditioned).

Paper Sec. III-C / IV-C with C = 10 full-covariance components, fitted by the core EM (model.expost):
    XP   a mixture over posterior encodings z_post; sampled directly and decoded with the queried attributes
         (the attributes never enter the latent, so XP loses them - the paper's observation).
    CXP  a joint mixture over [z_post ; z_prior] pairs (posterior block first); at inference it is conditioned on the
         attributes' prior encoding (the prior block) and the conditional mixture is sampled.
Encodings (`collect_encodings`), with `encodings="samples"`: per training image, `samples_per_image` posterior and
prior draws, each drawn the way the model samples (random draws for the CVAE, random distinct sigma points for the
CUAE) with its own offsets, then paired by `model.expost.pair_latents` (the function the trajectory CXP uses):
"independent" (default, a random permutation per image: the product coupling, which keeps the posterior's spread in
the conditional) or the authors' "permutations" (best of `n_permutations` random permutations by summed L2
distance). A shared standardised offset (the earlier coupling) made z_post an affine function of z_prior within an
image and collapsed the conditional. With `encodings="means"` each image gives one pair [mu_q ; mu_p] of its
posterior and prior means (the UAE fits its image XP on posterior means): a CUAE's posterior std grows large (4 at
7200 s of training), and a mixture fitted on its sigma points (single-axis spikes far along one latent axis) is
sampled far off the decoder's manifold.
The conditioning point is the prior mean (default, "mean"), or the
prior sigma point of highest ("max", paper) or lowest ("min", authors' code) marginal density under the prior block.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from model.expost import PAIRINGS, EMConfig, FittedGMM, condition_gmm, fit_gmm, pair_latents, select_condition_point
from model.image.cvae import ConditionalImageVAE, std_of
from model.sampling import sample_random, sample_sigma, sigma_points

COND_POINTS = ("mean", "max", "min")
ENCODINGS = ("samples", "means")


@dataclass
class ExPostConfig:
    n_components: int = 10
    max_iter: int = 100
    tol: float = 1e-3
    reg_covar: float = 1e-4
    samples_per_image: int = 2
    cond_point: str = "mean"
    pairing: str = "independent"  # model.expost.pair_latents: "independent" | "permutations" (authors) | ...
    n_permutations: int = 1000  # candidates of the "permutations" pairing
    # what the mixtures are fitted on: "samples" (draws as the model samples, paired; see the module) or "means"
    # (one [mu_q ; mu_p] per image, the UAE's choice for its image XP; samples_per_image and pairing then unused)
    encodings: str = "samples"

    def __post_init__(self) -> None:
        if self.pairing not in PAIRINGS:
            raise ValueError(f"pairing must be one of {PAIRINGS}; got {self.pairing!r}")
        if self.n_permutations < 1:
            raise ValueError(f"n_permutations must be >= 1; got {self.n_permutations}")
        if self.cond_point not in COND_POINTS:
            raise ValueError(f"cond_point must be one of {COND_POINTS}; got {self.cond_point!r}")
        if self.encodings not in ENCODINGS:
            raise ValueError(f"encodings must be one of {ENCODINGS}; got {self.encodings!r}")
        if self.samples_per_image < 1:
            raise ValueError(f"samples_per_image must be >= 1; got {self.samples_per_image}")

    def em(self) -> EMConfig:
        return EMConfig(n_components=self.n_components, max_iter=self.max_iter, tol=self.tol, reg_covar=self.reg_covar)

    def to_dict(self) -> dict:
        return asdict(self)


def standard_offsets(model: ConditionalImageVAE, B: int, K: int, generator: torch.Generator) -> torch.Tensor:
    """(B, K, D) standardised offsets u: N(0, I) draws (CVAE) or random sigma offsets of N(0, I) (CUAE)."""
    D = model.latent_dim
    zeros, ones = torch.zeros(B, D), torch.ones(B, D)
    if model.cfg.sampling == "random":
        return sample_random(zeros, ones, K, generator)
    return sample_sigma(zeros, ones, K, "random", lam=model.cfg.lam, generator=generator)


@torch.no_grad()
def collect_encodings(
    model: ConditionalImageVAE,
    images_u8: torch.Tensor,
    attrs: torch.Tensor,
    cfg: ExPostConfig,
    generator: torch.Generator,
    batch_size: int = 256,
    device: str = "cpu",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Paired encodings of a training set: images (N,3,64,64) uint8, attrs (N,40) -> z_post, z_prior (N*S, D),
    or (N, D) each with `cfg.encodings == "means"`."""
    model.eval()
    posts, priors = [], []
    for start in range(0, images_u8.shape[0], batch_size):
        x = images_u8[start : start + batch_size].to(device).float() / 255.0
        a = attrs[start : start + batch_size].to(device).float()
        mu_q, logvar_q = model.posterior(x, a)
        mu_p, logvar_p = model.prior_params(a)
        if cfg.encodings == "means":
            posts.append(mu_q.cpu())
            priors.append(mu_p.cpu())
            continue
        u_q = standard_offsets(model, x.shape[0], cfg.samples_per_image, generator).to(device)  # (b, S, D)
        u_p = standard_offsets(model, x.shape[0], cfg.samples_per_image, generator).to(device)
        z_q = (mu_q.unsqueeze(1) + std_of(logvar_q).unsqueeze(1) * u_q).cpu()
        z_p = (mu_p.unsqueeze(1) + std_of(logvar_p).unsqueeze(1) * u_p).cpu()
        z_p = pair_latents(z_q, z_p, generator, cfg.pairing, cfg.n_permutations)
        posts.append(z_q.flatten(0, 1))
        priors.append(z_p.flatten(0, 1))
    return torch.cat(posts), torch.cat(priors)


def fit_xp(z_post: torch.Tensor, cfg: ExPostConfig, generator: torch.Generator) -> FittedGMM:
    """XP: mixture over posterior encodings (N, D)."""
    return fit_gmm(z_post.double(), cfg.em(), generator)


def fit_cxp(z_post: torch.Tensor, z_prior: torch.Tensor, cfg: ExPostConfig, generator: torch.Generator) -> FittedGMM:
    """CXP: joint mixture over [z_post ; z_prior] (N, 2D), posterior block first."""
    return fit_gmm(torch.cat([z_post, z_prior], dim=-1).double(), cfg.em(), generator)


def sample_xp(gmm: FittedGMM, B: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """(B, n, D) draws from the unconditional XP mixture."""
    z = gmm.to_mixture().sample(B * n, generator)  # (B*n, D)
    return z.reshape(B, n, -1).float()


@torch.no_grad()
def condition_point(
    model: ConditionalImageVAE, gmm: FittedGMM, attrs: torch.Tensor, cond_point: str
) -> torch.Tensor:
    """(B, D) prior encoding of the attributes to condition the CXP mixture on."""
    mu_p, logvar_p = model.prior_params(attrs)
    if cond_point == "mean":
        return mu_p
    points = sigma_points(mu_p, std_of(logvar_p), lam=model.cfg.lam)  # (B, 2D+1, D)
    return select_condition_point(gmm, points.double().cpu(), mode=cond_point).to(mu_p)


def sample_cxp(gmm: FittedGMM, cond: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """(B, n, D) draws from the CXP mixture conditioned on the prior block `cond` (B, D)."""
    conditional = condition_gmm(gmm, cond.double().cpu(), cond_dims="last")  # batched over B
    z = conditional.sample(n, generator)  # (n, B, D)
    return z.transpose(0, 1).float()
