"""Named experiment configs of the image domain (`cuae train --config NAME`), as typed dataclasses.

    celeba_cvae / celeba_cuae              the paper's setup: UAE channels (width 1.0), D = 64, 100 epochs, Adam 5e-3,
                                           batch 64, LR halved on a 5-epoch plateau of the training loss.
    celeba_cvae_cpu / celeba_cuae_cpu      the same models at width 1/4 with the fast CPU step (model.image.step) for
                                           the CPU table (benchmarks.celeba_table, which sets its own time budget).
    celeba_cuae_demo                       a quick CUAE for the demo when CelebA is present (4,000 faces, one epoch
                                           or 300 s; never committed).
    image_digits_cvae / image_digits_cuae  tiny models on the packaged digits set (model.image.digits), D = 16.
Every config names its data source; `--data` overrides the CelebA root.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from model.image.cvae import CVAEConfig
from model.image.networks import NetConfig
from model.image.step import FAST, StepConfig
from model.image.xp import ExPostConfig

DEFAULT_CELEBA_ROOT = "../shared/data/celeba"
LR_SCHEDULES = ("plateau", "cosine")


@dataclass
class DataConfig:
    source: str = "celeba"  # "celeba" | "digits"
    root: str = DEFAULT_CELEBA_ROOT
    crop: str = "square"  # see model.image.celeba.parse_crop
    max_samples: int | None = None  # cap on training images (first N of the split)
    workers: int = 2

    def __post_init__(self) -> None:
        if self.source not in ("celeba", "digits"):
            raise ValueError(f"data.source must be 'celeba' or 'digits'; got {self.source!r}")


@dataclass
class TrainConfig:
    name: str
    model: CVAEConfig = field(default_factory=CVAEConfig)
    data: DataConfig = field(default_factory=DataConfig)
    expost: ExPostConfig = field(default_factory=ExPostConfig)
    epochs: int = 100
    batch_size: int = 64
    lr: float = 5e-3
    plateau_patience: int = 5
    plateau_factor: float = 0.5
    # "plateau": the paper's ReduceLROnPlateau above; "cosine": lr decays from `lr` to `lr_min` over the budget's
    # progress (elapsed / seconds_budget with a time budget, else batches / the epochs' batches), for CPU runs whose
    # time budget ends long before a plateau would (benchmarks.celeba_table --lr-schedule)
    lr_schedule: str = "plateau"
    lr_min: float = 5e-5
    seed: int = 1265
    seconds_budget: float | None = None  # stop training after this many seconds (checked per batch)
    step: StepConfig = field(default_factory=StepConfig)  # speed-ups of the training step (model.image.step)
    eval_every_batches: int = 0  # > 0: validation loss (learning curve) and a resumable checkpoint this often
    valid_images: int = 512  # validation images for the learning curve (first N of the valid split)

    def __post_init__(self) -> None:
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}; got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_min <= self.lr:
            raise ValueError(f"lr_min must lie in [0, lr={self.lr}]; got {self.lr_min}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["model"] = CVAEConfig.from_dict(d.get("model", {})) if isinstance(d.get("model"), dict) else d["model"]
        d["data"] = DataConfig(**d["data"]) if isinstance(d.get("data"), dict) else d.get("data", DataConfig())
        d["expost"] = (
            ExPostConfig(**d["expost"]) if isinstance(d.get("expost"), dict) else d.get("expost", ExPostConfig())
        )
        d["step"] = StepConfig(**d["step"]) if isinstance(d.get("step"), dict) else d.get("step", StepConfig())
        return cls(**d)


def _celeba(name: str, sampling: str, width: float, **kw: Any) -> TrainConfig:
    model = CVAEConfig(net=NetConfig(latent_dim=64, width=width), sampling=sampling)
    # XP/CXP on posterior and prior means: measured in benchmarks.celeba_table (XP-CUAE FID 112.4 against 188.6 on
    # sigma points, CXP-CUAE 111.5 against 184.0)
    kw.setdefault("expost", ExPostConfig(encodings="means"))
    return TrainConfig(name=name, model=model, **kw)


def _digits(name: str, sampling: str) -> TrainConfig:
    model = CVAEConfig(net=NetConfig(latent_dim=16, width=0.0625), sampling=sampling)
    expost = ExPostConfig(n_components=10, samples_per_image=4)
    return TrainConfig(name=name, model=model, data=DataConfig(source="digits"), expost=expost, epochs=20, seed=0)


PRESETS: dict[str, TrainConfig] = {
    "celeba_cvae": _celeba("celeba_cvae", "random", 1.0),
    "celeba_cuae": _celeba("celeba_cuae", "unscented", 1.0),
    "celeba_cvae_cpu": _celeba("celeba_cvae_cpu", "random", 0.25, epochs=30, step=FAST, eval_every_batches=45),
    "celeba_cuae_cpu": _celeba("celeba_cuae_cpu", "unscented", 0.25, epochs=30, step=FAST, eval_every_batches=45),
    "celeba_cuae_demo": _celeba(
        "celeba_cuae_demo",
        "unscented",
        0.0625,
        epochs=1,
        seconds_budget=300.0,
        step=FAST,
        data=DataConfig(max_samples=4000),
        expost=ExPostConfig(samples_per_image=1, max_iter=30, encodings="means"),
    ),
    "image_digits_cvae": _digits("image_digits_cvae", "random"),
    "image_digits_cuae": _digits("image_digits_cuae", "unscented"),
}


def is_image_config(name: str) -> bool:
    return name.startswith("celeba") or name.startswith("image")


def get_config(name: str) -> TrainConfig:
    """A fresh copy of the named preset; ValueError lists the known names."""
    if name not in PRESETS:
        raise ValueError(f"unknown image config {name!r}; known: {sorted(PRESETS)}")
    return TrainConfig.from_dict(replace(PRESETS[name]).to_dict())
