"""Encoder, decoder and attribute prior of the conditional image models (UAE setup, paper Sec. IV-A).

UAE setup (reference-implementation.md section 9), with channels scaled by `width` so CPU training is practical:
    posterior encoder  6 x [Conv2d k3 s2 p1 -> BatchNorm -> LeakyReLU], channels 32..1024 * width, 64x64 -> 1x1;
                       the flattened features are concatenated with the 40 attributes before fc_mu / fc_logvar
                       (the posterior sees image AND attributes; `NetConfig.attributes_at`, "input" puts them in
                       as 40 constant planes at the first conv instead; benchmarks.celeba_deviation measured its
                       validation MSE at 1.023x ours at 76-83 k samples seen, its loss at 0.963x: ours is kept).
    decoder            [z ; attributes] -> Linear -> (1024*width, 8, 8) -> 3 x [ConvT k4 s2 p1 -> BN -> LeakyReLU]
                       (8 -> 16 -> 32 -> 64) -> ConvT k3 s1 p1 -> 3 channels -> Sigmoid.
                       The UAE ends in Tanh although its data lie in [0, 1]; a Sigmoid matches the [0, 1] pixel range
                       (documented deviation, `NetConfig.output`; measured by benchmarks.celeba_deviation: the Tanh's
                       validation MSE was 1.106x the Sigmoid's at 77-85 k samples seen).
    prior              MLP [64, 64] over the 40 attributes with a shared first layer: Linear(40, 64) -> LeakyReLU,
                       then per head (mu, logvar) Linear(64, 64) -> LeakyReLU -> Linear(64, D).
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass

import torch
from torch import nn

ENC_CHANNELS = (32, 64, 128, 256, 512, 1024)
DEC_CHANNELS = (1024, 512, 256, 128)  # CelebA: 8 -> 16 -> 32 -> 64
IMAGE_SIZE = 64
N_ATTRS = 40


@dataclass
class NetConfig:
    latent_dim: int = 64
    width: float = 1.0  # channel multiplier; 1.0 = the UAE's channels
    n_attrs: int = N_ATTRS
    prior_hidden: int = 64
    image_size: int = IMAGE_SIZE
    # the decoder's last activation: "sigmoid" (ours, the [0, 1] pixel range) or "tanh" (the UAE's, whose outputs
    # reach below 0; measured against each other by benchmarks.celeba_deviation)
    output: str = "sigmoid"
    # where the posterior encoder sees the attributes: "fc" (ours: concatenated with the flattened conv features, as
    # the trajectory posterior joins the scene encoding) or "input" (40 constant planes beside the image's 3 channels
    # at the first conv, the usual conditional image VAE); measured against each other by benchmarks.celeba_deviation
    attributes_at: str = "fc"

    def __post_init__(self) -> None:
        if self.output not in ("sigmoid", "tanh"):
            raise ValueError(f"output must be 'sigmoid' or 'tanh'; got {self.output!r}")
        if self.attributes_at not in ("fc", "input"):
            raise ValueError(f"attributes_at must be 'fc' or 'input'; got {self.attributes_at!r}")
        if self.image_size != IMAGE_SIZE:
            raise ValueError(f"image_size must be {IMAGE_SIZE} (six stride-2 convs to 1x1); got {self.image_size}")
        if not self.width > 0:
            raise ValueError(f"width must be > 0; got {self.width}")
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1; got {self.latent_dim}")


def _ch(c: int, width: float) -> int:
    return max(4, int(round(c * width)))


def conv_autocast(device_type: str, dtype: torch.dtype | None) -> AbstractContextManager:
    """Autocast of the conv stacks only (`dtype` None = off): the linear heads, latents and losses stay float32."""
    return torch.autocast(device_type, dtype=dtype or torch.bfloat16, enabled=dtype is not None)


def set_conv_precision(module: nn.Module, dtype: torch.dtype | None) -> nn.Module:
    """Run the conv stacks of every encoder / decoder inside `module` in `dtype` (e.g. bfloat16 on AMX CPUs)."""
    for m in module.modules():
        if isinstance(m, PosteriorEncoder | Decoder):
            m.conv_dtype = dtype
    return module


class PosteriorEncoder(nn.Module):
    """q(z | image, attributes): (B,3,64,64) [0,1], (B,40) -> mu (B,D), logvar (B,D)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        self.attributes_at = cfg.attributes_at
        at_input = cfg.n_attrs if cfg.attributes_at == "input" else 0
        c_in = 3 + at_input
        for c in ENC_CHANNELS:
            c_out = _ch(c, cfg.width)
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.BatchNorm2d(c_out), nn.LeakyReLU()]
            c_in = c_out
        self.conv = nn.Sequential(*layers)
        at_fc = cfg.n_attrs - at_input
        self.fc_mu = nn.Linear(c_in + at_fc, cfg.latent_dim)
        self.fc_logvar = nn.Linear(c_in + at_fc, cfg.latent_dim)
        self.conv_dtype: torch.dtype | None = None  # runtime setting (set_conv_precision), not part of the config

    def forward(self, images: torch.Tensor, attrs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.attributes_at == "input":  # (B,40) -> (B,40,H,W) constant planes beside the (B,3,H,W) image
            planes = attrs[:, :, None, None].to(images.dtype).expand(-1, -1, *images.shape[-2:])
            nhwc = images.is_contiguous(memory_format=torch.channels_last)  # the training recipe's layout
            images = torch.cat([images, planes], dim=1)
            images = images.contiguous(memory_format=torch.channels_last) if nhwc else images
        with conv_autocast(images.device.type, self.conv_dtype):
            h = self.conv(images)
        h = h.float().flatten(1)  # (B, C)
        if self.attributes_at == "fc":
            h = torch.cat([h, attrs], dim=-1)
        return self.fc_mu(h), self.fc_logvar(h)


class Decoder(nn.Module):
    """p(image | z, attributes): (B,D), (B,40) -> (B,3,64,64) in [0,1]."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        chans = [_ch(c, cfg.width) for c in DEC_CHANNELS]
        self.c0 = chans[0]
        self.fc = nn.Linear(cfg.latent_dim + cfg.n_attrs, chans[0] * 8 * 8)
        layers: list[nn.Module] = []
        for c_in, c_out in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1), nn.BatchNorm2d(c_out), nn.LeakyReLU()]
        layers += [nn.ConvTranspose2d(chans[-1], 3, 3, stride=1, padding=1),
                   nn.Sigmoid() if cfg.output == "sigmoid" else nn.Tanh()]
        self.deconv = nn.Sequential(*layers)
        self.conv_dtype: torch.dtype | None = None  # runtime setting (set_conv_precision), not part of the config

    def forward(self, z: torch.Tensor, attrs: torch.Tensor) -> torch.Tensor:
        h = self.fc(torch.cat([z, attrs], dim=-1)).view(-1, self.c0, 8, 8)
        if self.conv_dtype is None:
            return self.deconv(h)
        with conv_autocast(h.device.type, self.conv_dtype):
            logits = self.deconv[:-1](h)
        return self.deconv[-1](logits.float())  # the output activation in float32


class AttributePrior(nn.Module):
    """p(z | attributes): MLP [64, 64] with a shared first layer; (B,40) -> mu (B,D), logvar (B,D)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        h = cfg.prior_hidden
        self.shared = nn.Sequential(nn.Linear(cfg.n_attrs, h), nn.LeakyReLU())
        self.mu = nn.Sequential(nn.Linear(h, h), nn.LeakyReLU(), nn.Linear(h, cfg.latent_dim))
        self.logvar = nn.Sequential(nn.Linear(h, h), nn.LeakyReLU(), nn.Linear(h, cfg.latent_dim))

    def forward(self, attrs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.shared(attrs)
        return self.mu(h), self.logvar(h)


@torch.no_grad()
def init_weights(module: nn.Module, generator: torch.Generator) -> nn.Module:
    """Re-initialise every conv / linear layer from `generator` (PyTorch's default scheme, no global RNG)."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d | nn.ConvTranspose2d | nn.Linear):
            nn.init.kaiming_uniform_(m.weight, a=5**0.5, generator=generator)
            if m.bias is not None:
                fan_in, _ = nn.init._calculate_fan_in_and_fan_out(m.weight)
                bound = 1.0 / fan_in**0.5
                nn.init.uniform_(m.bias, -bound, bound, generator=generator)
    return module
