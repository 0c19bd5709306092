"""`TrajectoryPredictor`: a trained CVAE (+ optional CXP mixture) ready to serve, in eval mode, no gradients.

The service codes against this class: `.predict(batch)` (prior path, the prediction), `.reconstruct(batch)`
(posterior path, needs the ground-truth future), `.sample_config` (what `build_samples` must use), `.info`
and `.device`, with the stages of model.trajectory.serving around the forward; `.predict_scene(...)` is the
whole serving call for one world-frame scene (no batcher). Outputs are deterministic: bit-identical on
repeated calls, and independent of the batch a target is in (see model.trajectory.inference for how latents are
chosen). Near-ties of symmetric sigma points in k-means would amplify last-bit differences between batch sizes into
different clusters, so the network's products must not depend on the batch. Two precisions give that:
- "float64" (the default here, and the oracle): plain modules; decodes are rounded to 1 um before clustering, which
  removes the last-bit differences of batch-dependent float64 kernels.
- "float32" (what the service runs on CPU, about 2x faster at batch 64): the fast-path modules (matmul forms of the
  temporal CNN and attention, see model.trajectory.blocks) with every 2-D product of at least 64 rows
  (model.row_invariant), so each target's decodes are bit-identical alone or in any batch; the output stage
  (k-means, moments) runs in float64. Decodes differ from float64 by float32 rounding (a few um).
Outputs are float32.
"""

from __future__ import annotations

from typing import Any

import torch

from model.data.batch import SampleConfig, TrajectoryBatch
from model.data.scene import AgentHistory, MapPolylines
from model.row_invariant import make_row_invariant
from model.trajectory.config import ModelConfig
from model.trajectory.cvae import TrajectoryCVAE, set_fast_path
from model.trajectory.inference import cxp_component_modes, predict_modes
from model.trajectory.serving import modes_to_numpy, scene_modes, scene_samples
from model.types import AgentFuture, AgentModes, ModePrediction


class TrajectoryPredictor:
    def __init__(
        self,
        model: TrajectoryCVAE,
        mixture: Any = None,
        *,
        version: str = "",
        bundle_hash: str = "",
        device: str | torch.device = "cpu",
        precision: str = "float64",
    ) -> None:
        if precision not in ("float64", "float32"):
            raise ValueError(f"precision must be 'float64' or 'float32', got {precision!r}")
        self.device = torch.device(device)
        self.precision = precision
        self.model = model.to(self.device, getattr(torch, precision)).eval()
        if precision == "float32":
            make_row_invariant(set_fast_path(self.model, True))
        self.mixture = mixture  # FittedGMM (float64, CPU) or None; conditioning runs on its device
        self.cfg: ModelConfig = model.cfg
        self._version = version
        self._bundle_hash = bundle_hash

    @property
    def sample_config(self) -> SampleConfig:
        return self.cfg.sample

    @property
    def info(self) -> dict[str, Any]:
        cfg = self.cfg
        return {
            "name": cfg.name,
            "variant": cfg.name,
            "version": self._version,
            "bundle_hash": self._bundle_hash,
            "latent_method": cfg.sampling.method,
            "inference": cfg.inference_label,
            "num_modes": cfg.inference.num_modes if cfg.inference.method != "raw" else cfg.sampling.num_samples,
            "latent_dim": cfg.latent.dim,
            "device": str(self.device),
            "precision": self.precision,
        }

    def _run(self, batch: TrajectoryBatch, path: str) -> ModePrediction:
        self.model.eval()
        out = predict_modes(self.model, batch.to(self.device), self.mixture, path=path)
        return ModePrediction(out.xy.float(), out.yaw.float(), out.cov.float(), out.prob.float(), method=out.method)

    def predict(self, batch: TrajectoryBatch) -> ModePrediction:
        """M weighted modes from the prior path (serving)."""
        return self._run(batch, "prior")

    def cxp_components(self, batch: TrajectoryBatch) -> ModePrediction | None:
        """The CXP conditional mixture as C weighted modes (for its mixture-NLL), or None for other models."""
        if self.cfg.inference.method != "cxp" or self.mixture is None:
            return None
        self.model.eval()
        out = cxp_component_modes(self.model, batch.to(self.device), self.mixture)
        return ModePrediction(out.xy.float(), out.yaw.float(), out.cov.float(), out.prob.float(), method=out.method)

    def reconstruct(self, batch: TrajectoryBatch) -> ModePrediction:
        """Modes from the posterior path (the ground-truth future fut_* must be filled)."""
        return self._run(batch, "posterior")

    def predict_scene(self, agents: list[AgentHistory], target_ids: list[str], map_polylines: MapPolylines | None,
                      futures: dict[str, AgentFuture] | None = None) -> list[AgentModes]:
        """The serving call for one scene: world-frame histories in, each target's world-frame modes out.

        Without `futures`: the prediction (prior path). With `futures` (target id -> ground truth, world frame):
        the reconstruction (posterior path) and its minADE / minFDE / NLL per target. The same three stages the
        service runs around its batcher (model.trajectory.serving), on one unpadded batch. ValueError names the
        offending agent or field.
        """
        samples = scene_samples(self.sample_config, agents, target_ids, map_polylines, futures)
        batch = TrajectoryBatch.from_numpy(samples)
        with torch.no_grad():
            pred = self.predict(batch) if futures is None else self.reconstruct(batch)
        return scene_modes(samples, modes_to_numpy(pred), target_ids, with_metrics=futures is not None)
