"""The trajectory CVAE: a StarNet context encoder, a prior and a posterior latent head, and a decoder.

One module serves every Table I row; the config chooses Gaussian or GMM latents, random (CVAE) or sigma-point
(CUAE) sampling, the decoder and the loss. Shapes: B targets, C latent components (1 for a Gaussian latent),
K samples per component, D latent dim, T future steps, d the encoder width.

- `condition(batch)` -> (B, 2d): [context, past-action feature], what the prior sees.
- `posterior(cond, batch)`: additionally sees the GT future actions feature (B, d).
- `sample_train(dist, generator)` draws K latents per component for training: (B, C, K, D).
- `decode(cond, z, batch)` decodes (B, S, D) latents in one call -> xy (B, S, T, 2), yaw (B, S, T).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
from torch import nn

from model.data.batch import TrajectoryBatch
from model.sampling import sample_random, sample_sigma
from model.trajectory.config import ModelConfig
from model.trajectory.decoder import make_decoder
from model.trajectory.encoder import ContextEncoder
from model.trajectory.heads import LatentDist, make_head


@dataclass
class TrainOutputs:
    """What one training forward produces (the loss reads it)."""

    posterior: LatentDist
    prior: LatentDist
    z: torch.Tensor  # (B, C, K, D) posterior latents
    xy: torch.Tensor  # (B, C, K, T, 2) posterior-decoded trajectories


def set_fast_path(model: nn.Module, enabled: bool) -> nn.Module:
    """Switch every block that has one to its fast implementation (same maths and parameters; see blocks.py).

    Training switches it on; the plain implementations stay the test oracles and the serving default.
    """
    for module in model.modules():
        if hasattr(module, "fast"):
            module.fast = enabled
    return model


def set_train_precision(model: TrajectoryCVAE, precision: str) -> TrajectoryCVAE:
    """Training products in `precision` (TrainConfig.precision): "bfloat16" runs the encoder and the decoder trunk
    under bfloat16 autocast while the model trains (their outputs cast back to the parameters' dtype); "float32"
    switches it off. Eval mode (validation, serving) is never lowered."""
    model.autocast_dtype = {"float32": None, "bfloat16": torch.bfloat16}[precision]
    return model


class TrajectoryCVAE(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.encoder.d_model
        lat = cfg.latent
        self.encoder = ContextEncoder(cfg.encoder)
        self.prior_head = make_head(2 * d, lat.hidden, lat.dim, lat.kind, lat.components)
        self.posterior_head = make_head(3 * d, lat.hidden, lat.dim, lat.kind, lat.components)
        self.decoder = make_decoder(2 * d + lat.dim, cfg.decoder, cfg.sample.future_frames, cfg.sample.dt_s)
        self.autocast_dtype: torch.dtype | None = None  # set_train_precision

    def _lowered(self) -> contextlib.AbstractContextManager:
        """bfloat16 autocast of the products inside, in training with set_train_precision("bfloat16"); else none."""
        if self.autocast_dtype is None or not self.training:
            return contextlib.nullcontext()
        return torch.autocast(next(self.encoder.parameters()).device.type, dtype=self.autocast_dtype)

    def check_batch(self, batch: TrajectoryBatch) -> None:
        """Refuse a batch whose history/future lengths differ from the config (a clear message, not a crash)."""
        H, F = self.cfg.sample.history_frames, self.cfg.sample.future_frames
        if batch.hist_xy.shape[1] != H or batch.fut_xy.shape[1] != F:
            raise ValueError(
                f"batch has hist_xy {tuple(batch.hist_xy.shape)} and fut_xy {tuple(batch.fut_xy.shape)}; "
                f"model {self.cfg.name} expects history_frames={H}, future_frames={F}"
            )

    def condition(self, batch: TrajectoryBatch) -> torch.Tensor:  # -> (B, 2d)
        with self._lowered():
            context, actions = self.encoder(batch)
        return torch.cat([context, actions], -1).to(next(self.encoder.parameters()).dtype)

    def prior(self, cond: torch.Tensor) -> LatentDist:
        return self.prior_head(cond)

    def posterior(self, cond: torch.Tensor, batch: TrajectoryBatch) -> LatentDist:
        with self._lowered():
            future = self.encoder.encode_future(batch)
        return self.posterior_head(torch.cat([cond, future.to(cond.dtype)], -1))

    def sample_train(self, dist: LatentDist, generator: torch.Generator) -> torch.Tensor:
        """K latents per component with the training sampling rule -> (B, C, K, D)."""
        s = self.cfg.sampling
        if s.method == "random":
            return sample_random(dist.mu, dist.std, s.num_samples, generator)
        if s.method == "sigma":
            return sample_sigma(dist.mu, dist.std, s.num_samples, s.train_heuristic, s.sigma_lambda, generator)
        raise ValueError(f"sampling.method must be 'random' or 'sigma', got {s.method!r}")

    def decode(self, cond: torch.Tensor, z: torch.Tensor, batch: TrajectoryBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """cond (B, 2d), z (B, S, D) -> xy (B, S, T, 2), yaw (B, S, T); all B*S rows in one decoder call."""
        B, S, D = z.shape
        dtype = next(self.decoder.parameters()).dtype  # the decoder may run in its own precision (serving: float32)
        rows = torch.cat([cond[:, None].expand(B, S, cond.shape[-1]), z], -1).reshape(B * S, -1).to(dtype)
        speed = batch.speed[:, None].expand(B, S).reshape(-1).to(dtype)
        length = batch.size[:, 0][:, None].expand(B, S).reshape(-1).to(dtype)
        with self._lowered():
            out = self.decoder(rows, speed, length)  # its trunk's products lowered, the unroll in `dtype`
        T = out.xy.shape[1]
        return out.xy.view(B, S, T, 2).to(cond.dtype), out.yaw.view(B, S, T).to(cond.dtype)

    def forward(self, batch: TrajectoryBatch, generator: torch.Generator) -> TrainOutputs:
        """Posterior path with the training sampling; the prior is only needed for the KL term."""
        self.check_batch(batch)
        cond = self.condition(batch)
        post = self.posterior(cond, batch)
        prior = self.prior(cond)
        z = self.sample_train(post, generator)  # (B, C, K, D)
        B, C, K, D = z.shape
        xy, _ = self.decode(cond, z.reshape(B, C * K, D), batch)
        return TrainOutputs(post, prior, z, xy.view(B, C, K, *xy.shape[2:]))
