"""Typed experiment configs for the trajectory CVAE family and the named variants of the paper's Table I.

A `ModelConfig` says everything needed to rebuild a model from a bundle: encoder/decoder widths, the latent space
(Gaussian or GMM), how latents are sampled in training and at inference, the loss, the inference method that turns
decoded samples into M weighted modes, the training schedule and the sample layout. Configs serialise to plain JSON
dicts (`to_dict` / `from_dict`); `from_dict` refuses unknown keys with a message that names them.

Paper vs authors' code (reference-implementation.md section 10): defaults follow the paper; the code's choice is an
option where they differ (e.g. `sigma_lambda` 0 vs 1e-3, `cxp_cut` "max" vs "min", GMM component KL over all
components vs the winner only).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from model.data.batch import SampleConfig
from model.trajectory.mode_merge import check_radius


@dataclass(frozen=True)
class EncoderConfig:
    d_model: int = 128  # width of every token (history, polyline, neighbour) and of the context
    heads: int = 8  # attention heads of the interaction block
    gat_heads: int = 8  # heads of the first star-graph attention layer over each polyline
    cnn_widths: tuple[int, int, int] = (32, 64, 128)  # Res1d stage widths of the temporal CNN
    use_neighbours: bool = True
    use_map: bool = True
    min_neighbour_frames: int = 2  # a neighbour present in fewer frames is dropped (as the authors)


@dataclass(frozen=True)
class LatentConfig:
    kind: str = "gaussian"  # "gaussian" | "gmm"
    dim: int = 32  # D
    components: int = 1  # C for kind == "gmm"
    hidden: tuple[int, ...] = (128, 128)  # BN MLP of the heads


@dataclass(frozen=True)
class SamplingConfig:
    method: str = "random"  # "random" (CVAE) | "sigma" (CUAE)
    num_samples: int = 6  # K (per component for GMM)
    train_heuristic: str = "all"  # sigma selection in training (model.sampling heuristics)
    infer_heuristic: str = "all"  # sigma selection at inference: "all", top-variance pairs, or a random heuristic
    #   (e.g. "random_pairs" = the authors' rule, as in training) drawn per sample from its hash seed
    sigma_lambda: float = 0.0  # UT lambda: 0 in the paper, 1e-3 in the authors' code


@dataclass(frozen=True)
class DecoderConfig:
    kind: str = "bicycle"  # "bicycle" (actions unrolled by model.kinematics) | "velocity" (integrated velocities)
    hidden: tuple[int, int] = (512, 256)
    gru_hidden: int = 256
    gru_layers: int = 2
    gru_loops: int = 3
    max_speed_mps: float = 30.0  # velocity decoder bound per axis


@dataclass(frozen=True)
class LossConfig:
    rec: str = "samples"  # "samples" | "dist" | "clusters_mean" | "clusters_wta" | "gmm"
    sigma_m: float = 1.0  # fixed sigma of REC-samples / REC-dist
    std_clamp_m: tuple[float, float] = (0.1, 10.0)  # regressed (cluster) std clamp
    beta: float = 0.001  # KL weight
    rec_weight: float = 1.0
    gmm_component_kl: str = "all"  # "all" (paper eq. mixture KL) | "winner" (authors' code)
    gmm_min_var_m2: float = 0.01  # floor added to decoded component covariances
    gmm_winner_clip_m: float = 20.0
    # GMM loss variants (issue 9, 3.6; defaults = the behaviour before the switches existed):
    gmm_weight_kl_detach: bool = False  # KL(Cat(w_post) || Cat(w_prior)) with w_post detached (authors: True)
    gmm_onehot_kl: str = "weights_to_onehot"  # "weights_to_onehot" KL(w || onehot) | "onehot_to_weights" (authors'
    #   F.kl_div: KL(onehot || w) averaged over the C components) | "none"; both sides screened by 1e-6


@dataclass(frozen=True)
class InferenceConfig:
    method: str = "raw"  # "raw" | "clusters" | "cxp" | "gmm"
    num_modes: int = 6  # M
    cluster_min_var_m2: float = 0.01
    raw_sigma_m: float = 1.0  # per-axis std given to raw sample modes (the training sigma)
    cxp_components: int = 50
    cxp_samples: int = 65
    cxp_cut: str = "max"  # prior point to condition on: highest ("max", paper) or lowest ("min", code) density
    cxp_max_pairs: int = 200_000  # cap on collected [posterior; prior] pairs for the EM fit
    cxp_pairing: str = "independent"  # model.expost.pair_latents: "independent" | "permutations" (authors) | "index"
    cxp_permutations: int = 1000  # candidates of the authors' "permutations" pairing (best by summed L2 distance)
    # mode weights w^(1/T), T fitted on held-out training recordings (model.trajectory.calibration); 1 = the paper's
    weight_temperature: float = 1.0
    # modes within this many metres of each other at every step merged into one (model.trajectory.mode_merge,
    # before the temperature); 0 = off, the paper's M modes
    merge_radius_m: float = 0.0
    # distance of the prior sigma points from the mean at inference (every method that draws them: raw, clusters,
    # GMM, and the prior points CXP conditions on, though its mixture was fitted at the training spread), in units
    # of the scale's columns; 0 = the training spread sqrt(D + sampling.sigma_lambda) (the paper's sqrt(D)); chosen
    # on held-out training recordings (benchmarks.sigma_spread), never trained
    sigma_spread: float = 0.0

    def __post_init__(self) -> None:
        check_radius(self.merge_radius_m)
        check_spread(self.sigma_spread)


def check_spread(spread: float) -> float:
    """`inference.sigma_spread` if valid (a finite number >= 0, 0 = the training spread), else ValueError."""
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not math.isfinite(spread) or spread < 0:
        raise ValueError(f"inference.sigma_spread must be a finite number >= 0 (0: the training spread); "
                         f"got {spread!r}")
    return float(spread)


TRAIN_PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    lr: float = 1e-4
    milestones: tuple[int, ...] = (10, 15, 20, 25)  # the paper: halve at epochs 10, 15, 20, 25 (1-based)
    gamma: float = 0.5
    batch_size: int = 64
    grad_clip: float = 1.0
    weight_decay: float = 0.0
    max_samples: int = 0  # 0 = whole training split
    # "milestones" (the paper: MultiStepLR at the 1-based epochs above) | "plateau" (halve the lr when the
    # validation minADE improves by less than plateau_min_rel on the best; stop at the plateau_patience-th time)
    # | "cosine" (from lr down to lr_min over the `epochs` epochs, one step per epoch: no stop rule)
    schedule: str = "milestones"
    plateau_min_rel: float = 0.01
    plateau_patience: int = 3
    round_samples: int = 0  # > 0: an "epoch" is a round of this many samples drawn without repeats from the split
    lr_min: float = 0.0  # the cosine schedule's last lr
    # "float32" | "bfloat16": the training forward's encoder and decoder-trunk products under bfloat16 autocast
    # (model.trajectory.cvae.set_train_precision; a CPU with AVX512-BF16 or AMX, or a GPU); latent heads, unroll,
    # loss, weights and optimizer stay float32, and evaluation and serving never use it
    precision: str = "float32"

    def __post_init__(self) -> None:
        if self.precision not in TRAIN_PRECISIONS:
            raise ValueError(f"train.precision must be one of {TRAIN_PRECISIONS}; got {self.precision!r}")


@dataclass(frozen=True)
class ModelConfig:
    name: str
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    latent: LatentConfig = field(default_factory=LatentConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    sample: SampleConfig = field(default_factory=SampleConfig)
    version: int = 1

    @property
    def inference_label(self) -> str:
        """Human-readable inference path, e.g. "cxp+clusters" (service info)."""
        return {"raw": "latent", "clusters": "clusters", "cxp": "cxp+clusters", "gmm": "gmm"}[self.inference.method]

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return _to_plain(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> ModelConfig:
        return _from_plain(ModelConfig, data, "config")


def _to_plain(obj: Any) -> Any:
    if is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    return obj


def _from_plain(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        default = getattr(cls(**_required(cls)), name) if name not in _required(cls) else None
        if is_dataclass(default):
            kwargs[name] = _from_plain(type(default), value, f"{where}.{name}")
        elif isinstance(default, tuple):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def _required(cls: type) -> dict[str, Any]:
    """Placeholder values for fields without defaults (only ModelConfig.name)."""
    return {
        f.name: "" for f in fields(cls) if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }


# ----------------------------------------------------------------------------------------------------------------
# Named variants (the rows of Table I, plus a tiny one for tests and the demo)
# ----------------------------------------------------------------------------------------------------------------

_SIGMA65 = SamplingConfig(method="sigma", num_samples=65, train_heuristic="all", infer_heuristic="all")
_RANDOM65 = SamplingConfig(method="random", num_samples=65)
_GMM_TRAIN = TrainConfig(epochs=40, milestones=(20, 25, 30, 35))
_GMM_LATENT = LatentConfig(kind="gmm", dim=64, components=6)
# The GMM rows train with the authors' GMM loss (winner-only component KL, detached posterior weights in the weight
# KL, KL(onehot || w) / C), not the paper's (all components, undetached, KL(w || onehot): LossConfig's defaults):
# chosen on the selection recordings (python -m benchmarks.gmm_loss, gmm_cuae_compact, 2 rounds of 8,000 samples):
# minADE 0.765 against the paper's 0.822, paired difference -0.057 m [-0.071, -0.043]; the winner-only KL alone
# -0.054 [-0.066, -0.043]; detaching alone +0.019 [+0.004, +0.032] (worse)
_GMM_LOSS = LossConfig(rec="gmm", beta=1.0, rec_weight=0.1, gmm_component_kl="winner", gmm_weight_kl_detach=True,
                       gmm_onehot_kl="onehot_to_weights")


def _variants() -> dict[str, ModelConfig]:
    clusters6 = InferenceConfig(method="clusters", num_modes=6)
    cxp6 = InferenceConfig(method="cxp", num_modes=6)
    v = {
        "cvae_k6": ModelConfig(
            "cvae_k6", sampling=SamplingConfig(method="random", num_samples=6), inference=InferenceConfig("raw", 6)
        ),
        "cvae_k65": ModelConfig("cvae_k65", sampling=_RANDOM65, inference=InferenceConfig("raw", 65)),
        "cuae_k6": ModelConfig(
            "cuae_k6",
            # one rule in training and at inference (issue 9): random pairs, at inference from a per-sample seed (a
            # function of the sample alone, so still deterministic); the paper's top-variance pairs scored 0.044 m
            # [0.041, 0.047] worse minADE on the 31,686 held-out samples (benchmarks/results/table1.json)
            sampling=SamplingConfig(
                method="sigma", num_samples=6, train_heuristic="random_pairs", infer_heuristic="random_pairs"
            ),
            loss=LossConfig(rec="dist"),
            inference=InferenceConfig("raw", 6),
        ),
        "cuae_k65": ModelConfig(
            "cuae_k65", sampling=_SIGMA65, loss=LossConfig(rec="dist"), inference=InferenceConfig("raw", 65)
        ),
        "cvae_clusters": ModelConfig(
            "cvae_clusters", sampling=_RANDOM65, loss=LossConfig(rec="clusters_mean"), inference=clusters6
        ),
        "cuae_clusters": ModelConfig(
            "cuae_clusters", sampling=_SIGMA65, loss=LossConfig(rec="clusters_wta"), inference=clusters6
        ),
        "cxp_cvae_clusters": ModelConfig(
            "cxp_cvae_clusters", sampling=_RANDOM65, loss=LossConfig(rec="clusters_mean"), inference=cxp6
        ),
        "cxp_cuae_clusters": ModelConfig(
            "cxp_cuae_clusters", sampling=_SIGMA65, loss=LossConfig(rec="clusters_wta"), inference=cxp6
        ),
        "gmm_cvae": ModelConfig(
            "gmm_cvae",
            latent=_GMM_LATENT,
            sampling=_RANDOM65,
            loss=_GMM_LOSS,
            inference=InferenceConfig("gmm", 6),
            train=_GMM_TRAIN,
        ),
        "gmm_cuae": ModelConfig(
            "gmm_cuae",
            latent=_GMM_LATENT,
            # one rule in training and at inference, as for CUAE K=6: mean + random pairs per component (per-sample
            # seeded at inference); the top-variance pairs scored 0.013 m [0.011, 0.014] worse minADE on the 5,000
            # held-out samples of the GMM rows (benchmarks/results/table1.json, sigma_selection)
            sampling=SamplingConfig(
                method="sigma",
                num_samples=65,
                train_heuristic="mean_random_pairs",
                infer_heuristic="mean_random_pairs",
            ),
            loss=_GMM_LOSS,
            inference=InferenceConfig("gmm", 6),
            train=_GMM_TRAIN,
        ),
        "tiny": ModelConfig(
            "tiny",
            encoder=EncoderConfig(d_model=32, heads=4, gat_heads=4, cnn_widths=(16, 32, 32)),
            latent=LatentConfig(dim=8, hidden=(32, 32)),
            sampling=SamplingConfig(method="sigma", num_samples=17, train_heuristic="all", infer_heuristic="all"),
            decoder=DecoderConfig(hidden=(64, 64), gru_hidden=64, gru_layers=1, gru_loops=2),
            loss=LossConfig(rec="clusters_wta"),
            inference=clusters6,
            train=TrainConfig(epochs=3, lr=1e-3, milestones=(2,), batch_size=32),
        ),
    }
    v["tiny_cxp"] = v["tiny"].replace(
        name="tiny_cxp", inference=InferenceConfig(method="cxp", num_modes=6, cxp_components=4, cxp_samples=17)
    )
    v["tiny_cvae"] = v["tiny"].replace(
        name="tiny_cvae", sampling=SamplingConfig(method="random", num_samples=6), loss=LossConfig(rec="samples"),
        inference=InferenceConfig("raw", 6),
    )
    v["tiny_gmm"] = v["tiny"].replace(
        name="tiny_gmm", latent=LatentConfig(kind="gmm", dim=8, components=3, hidden=(32, 32)),
        sampling=SamplingConfig(method="sigma", num_samples=17), loss=LossConfig(rec="gmm", beta=1.0, rec_weight=0.1),
        inference=InferenceConfig("gmm", 3),
    )
    return v


VARIANTS: dict[str, ModelConfig] = _variants()

# ----------------------------------------------------------------------------------------------------------------
# The compact backbone (a documented CPU deviation; the paper backbone above stays the default and the GPU choice)
# ----------------------------------------------------------------------------------------------------------------

# Narrower tokens and a lighter decoder; the 16 nearest neighbours within 50 m and the 48 nearest segments within
# 30 m instead of 64 / 100 m and 128 / 50 m (on the held-out recordings a sample has 6.7 neighbours within 100 m and
# 124 segments within 50 m on average, so the map dominates the paper backbone's cost). Latent dimensions and K stay
# the paper's (K = 65 = 2D + 1 sigma points need D = 32). Trained with batch 128 at lr 2e-4 (the paper's 1e-4 at
# batch 64, scaled linearly with the batch), halved on validation plateaus, in rounds of 40,000 samples.
COMPACT_ENCODER = EncoderConfig(d_model=64, heads=4, gat_heads=4, cnn_widths=(16, 32, 64))
COMPACT_DECODER = DecoderConfig(hidden=(256, 128), gru_hidden=128, gru_layers=1, gru_loops=3)
COMPACT_SAMPLE = SampleConfig(max_neighbours=16, neighbour_radius_m=50.0, map_radius_m=30.0, max_segments=48)
COMPACT_TRAIN = TrainConfig(epochs=30, lr=2e-4, milestones=(), batch_size=128, schedule="plateau",
                            round_samples=40_000)


def compact(cfg: ModelConfig) -> ModelConfig:
    """The `_compact` version of a paper row: same latent space, sampling, loss and inference, smaller backbone."""
    return cfg.replace(
        name=f"{cfg.name}_compact",
        encoder=COMPACT_ENCODER,
        latent=dataclasses.replace(cfg.latent, hidden=(64, 64)),
        decoder=COMPACT_DECODER,
        sample=COMPACT_SAMPLE,
        train=COMPACT_TRAIN,
    )


TABLE1_ROWS: tuple[str, ...] = ("cvae_k6", "cvae_k65", "cuae_k6", "cuae_k65", "cvae_clusters", "cuae_clusters",
                                "cxp_cvae_clusters", "cxp_cuae_clusters", "gmm_cvae", "gmm_cuae")
VARIANTS.update({f"{name}_compact": compact(VARIANTS[name]) for name in TABLE1_ROWS})


def get_variant(name: str) -> ModelConfig:
    """The named config; raises KeyError listing the known names."""
    if name not in VARIANTS:
        raise KeyError(f"unknown trajectory config {name!r}; known: {sorted(VARIANTS)}")
    return VARIANTS[name]
