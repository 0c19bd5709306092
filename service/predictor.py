"""The transport-agnostic predictor: loaded bundles + maps + batchers, domain requests in, domain responses out.

This is the only part of the service that touches torch. gRPC (grpc_server.py) and REST (rest_app.py) are thin
adapters over it. One single-thread executor owns the models, so forwards never run concurrently; batchers gather
requests in front of it. With `Settings.compute = "process"` that thread hands each group to a child process that
owns the models instead (service.compute_process), so the forward's Python runs under its own interpreter lock.
`start()` warms every shape bucket up (and the image model) before `ready` turns True.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import numpy as np
import torch

from model.bundle import load_predictor
from model.trajectory.serving import (
    MAP_TYPES,
    MapPolylines,
    SampleConfig,
    agent_type_names,
    load_maps,
    modes_to_numpy,
    scene_modes,
    scene_samples,
    synthetic_samples,
)
from model.types import ModePrediction
from service import metrics
from service.admission import Admission
from service.batching import (
    BatcherConfig,
    BatchStats,
    Bucket,
    MicroBatcher,
    choose_bucket,
    make_buckets,
    padding_fractions,
    split_outputs,
    stack_requests,
)
from service.compute_process import ComputeProcess
from service.cpu_pinning import CpuSplit
from service.errors import InvalidRequest, ModelNotLoaded, ModelNotReady
from service.loop_monitor import LoopMonitor
from service.requests import (
    ImageReconstructRequest,
    ImageResponse,
    ImageSampleRequest,
    Timing,
    TrajectoryRequest,
    TrajectoryResponse,
)
from service.settings import Settings

log = logging.getLogger(__name__)

DETERMINISM = (
    "bit-identical responses for identical requests; a target alone or inside any batch or bucket agrees within 1e-5 m"
)


class TrajectoryModel(Protocol):
    """What model.trajectory.predictor.TrajectoryPredictor offers the service."""

    sample_config: SampleConfig
    info: dict[str, Any]

    def predict(self, batch: Any) -> ModePrediction: ...
    def reconstruct(self, batch: Any) -> ModePrediction: ...


class ImageModel(Protocol):
    """What model.image.bundle.ImagePredictor offers the service."""

    attribute_names: list[str]
    info: dict[str, Any]

    def sample(self, attrs: torch.Tensor, num_samples: int, method: str | None = None, seed: int = 0
               ) -> torch.Tensor: ...
    def reconstruct(self, images: torch.Tensor, attrs: torch.Tensor) -> torch.Tensor: ...


def resolve_device(device: str) -> str:
    """'cpu' | 'cuda' | 'auto' -> a torch device string; 'cuda' without a GPU is an error, never a silent fallback."""
    if device == "cpu":
        return "cpu"
    if device == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError("--device cuda was requested but torch sees no CUDA device")
        return "cuda:0"
    if device == "auto":
        chosen = "cuda:0" if torch.cuda.is_available() else "cpu"
        log.warning("--device auto resolved to %s", chosen)
        return chosen
    raise ValueError(f"device must be cpu, cuda or auto, got {device!r}")


def trajectory_precision(settings: Settings, device: str) -> str:
    """settings.precision with "auto" resolved: float32 on CPU, float64 on CUDA."""
    if settings.precision != "auto":
        return settings.precision
    return "float32" if device == "cpu" else "float64"


def _timing(stats: BatchStats, received_s: float, bucket: str) -> Timing:
    return Timing(
        queue_us=int(stats.queue_s * 1e6), compute_us=int(stats.compute_s * 1e6),
        total_us=int((time.monotonic() - received_s) * 1e6), batch_size=stats.batch_size, bucket=bucket,
    )


class Predictor:
    """Loaded models behind micro-batchers (see the module docstring)."""

    def __init__(self, settings: Settings, trajectory_model: TrajectoryModel | None = None,
                 image_model: ImageModel | None = None, maps: dict[str, MapPolylines] | None = None,
                 device: str = "cpu", compute_process: ComputeProcess | None = None):
        self.settings = settings
        self._process = compute_process  # None: the models run on this process's compute thread
        self.trajectory_model = trajectory_model
        self.image_model = image_model
        self.maps = dict(maps or {})
        self.device = device
        self.ready = False
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cuae-compute")
        # parsing, validation, feature building and response writing: off the event loop (issue 11); answers have
        # their own thread, so a computed answer never waits behind the parsing of newer requests (under overload
        # that wait made answers miss the deadlines their forward had met)
        self._prepare = ThreadPoolExecutor(max_workers=settings.conversion_threads, thread_name_prefix="cuae-convert")
        self._answer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cuae-answer")
        self.admission = Admission(settings.max_inflight_requests)  # shared by both transports of this process
        self.loop_monitor = LoopMonitor()
        cfg = BatcherConfig(settings.max_batch_size, settings.max_wait_ms, settings.max_queue_size, settings.batching)
        self.buckets: list[Bucket] = []
        if trajectory_model is not None:
            sc = trajectory_model.sample_config
            self.buckets = make_buckets(settings.neighbour_buckets, settings.polyline_buckets, sc.max_neighbours,
                                        sc.max_segments)
        self._bucket_by_name = {b.name: b for b in self.buckets}
        self.trajectory_batcher = MicroBatcher("trajectory", self._run_trajectory_group, cfg, self._executor)
        image_cfg = BatcherConfig(1, 0.0, settings.max_queue_size, enabled=False)
        self.image_batcher = MicroBatcher("image", self._run_image_group, image_cfg, self._executor)

    # ------------------------------------------------------------ lifecycle

    @classmethod
    def load(cls, settings: Settings) -> Predictor:
        """Load the bundles and maps named by `settings` on the explicit device."""
        device = resolve_device(settings.device)
        process = ComputeProcess(settings) if settings.compute == "process" else None
        # with a compute process, this copy only answers for the layout and metadata: it stays on the CPU
        here = "cpu" if process is not None else device
        traj = image = None
        if settings.trajectory_bundle is not None:
            traj = load_predictor(settings.trajectory_bundle, device=here, domain="trajectory",
                                  precision=trajectory_precision(settings, device))
        if settings.image_bundle is not None:
            image = load_predictor(settings.image_bundle, device=here, domain="image")
        maps = load_maps(settings.maps)
        if process is not None:
            process.start()  # the child loads the same bundles on `device`
        return cls(settings, traj, image, maps, device=device, compute_process=process)

    async def start(self) -> None:
        """Warm every bucket (and the image model) up, then start the batchers and turn ready."""
        loop = asyncio.get_running_loop()
        started = time.monotonic()
        await loop.run_in_executor(self._executor, self._warm_up)
        self.trajectory_batcher.start()
        self.image_batcher.start()
        for domain, info in (("trajectory", self.trajectory_info()), ("image", self.image_info())):
            if info["loaded"]:
                m = info["model"]
                metrics.MODEL_INFO.labels(domain).info(
                    {"name": m["name"], "version": m["version"], "bundle_hash": m["bundle_hash"],
                     "device": self.device}
                )
        self.loop_monitor.start()
        self.ready = True
        log.info("warm-up of %d buckets done in %.2f s; ready", len(self.buckets), time.monotonic() - started)

    async def drain(self, timeout_s: float) -> bool:
        """Stop accepting work and finish what is queued or running."""
        self.ready = False
        done = await asyncio.gather(self.trajectory_batcher.drain(timeout_s), self.image_batcher.drain(timeout_s))
        return all(done)

    async def stop(self) -> None:
        self.ready = False
        await self.trajectory_batcher.stop()
        await self.image_batcher.stop()
        await self.loop_monitor.stop()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self._prepare.shutdown(wait=True, cancel_futures=True)
        self._answer.shutdown(wait=True, cancel_futures=True)
        if self._process is not None:
            self._process.close()

    async def offload(self, fn: Callable[[], Any]) -> Any:
        """Run `fn()` on the conversion threads (never on the event loop) and return its value: a request's
        parsing, validation and features."""
        return await asyncio.get_running_loop().run_in_executor(self._prepare, fn)

    async def prepare_request(self, domain: str, deadline_s: float | None, parse: Callable[[], Any]) -> Any:
        """`parse()` on a conversion thread, after asking the deadline again there: the wait for a free thread may
        have used it up, and nothing is parsed for a request that cannot be answered (DeadlineUnmeetable)."""
        def checked() -> Any:
            self.check_deadline(domain, deadline_s)
            return parse()

        return await self.offload(checked)

    async def offload_answer(self, fn: Callable[[], Any]) -> Any:
        """Run `fn()` on the answer thread (never on the event loop): writing a computed answer."""
        return await asyncio.get_running_loop().run_in_executor(self._answer, fn)

    def check_deadline(self, domain: str, deadline_s: float | None) -> None:
        """Refuse at the front door a deadline that even one unit of work could not meet (DeadlineUnmeetable)."""
        batcher = self.trajectory_batcher if domain == "trajectory" else self.image_batcher
        batcher.refuse_unmeetable(deadline_s, 1)

    def _warm_up(self) -> None:
        if self.trajectory_model is not None:
            sc = self.trajectory_model.sample_config
            for bucket in self.buckets:
                for size in sorted({1, self.settings.max_batch_size if self.settings.batching else 1}):
                    arrays = synthetic_samples(sc, size, bucket.neighbours, bucket.segments)
                    try:
                        self._run_trajectory_group(f"predict:{bucket.name}", [arrays], record=False)
                    except Exception as exc:
                        raise RuntimeError(f"warm-up of bucket {bucket.name} (batch {size}) failed: {exc}") from exc
            first = self.buckets[0]
            arrays = synthetic_samples(sc, 1, first.neighbours, first.segments, with_future=True)
            self._run_trajectory_group(f"reconstruct:{self.buckets[0].name}", [arrays], record=False)
        if self.image_model is not None:
            flags = np.zeros(len(self.image_model.attribute_names), np.float32)
            self._run_image_group("sample", [ImageSampleRequest(flags, 1, None, 0)])
            img = np.full((3, 64, 64), 0.5, np.float32)
            self._run_image_group("reconstruct", [ImageReconstructRequest(img, flags)])

    def _require_ready(self) -> None:
        if not self.ready:
            raise ModelNotReady("server is warming up or draining")

    # ------------------------------------------------------------ info

    @property
    def cpu_split(self) -> CpuSplit | None:
        """The CPUs of the compute child and of this serving process (service.cpu_pinning), None when unpinned."""
        return self._process.cpu_split if self._process is not None else None

    def _model_version(self, info: dict[str, Any]) -> dict[str, str]:
        return {k: str(info.get(k, "")) for k in ("name", "version", "bundle_hash", "variant")}

    def trajectory_info(self) -> dict[str, Any]:
        s = self.settings
        base: dict[str, Any] = {
            "domain": "trajectory", "loaded": self.trajectory_model is not None, "device": self.device,
            "map_ids": sorted(self.maps), "agent_types": agent_type_names(), "map_types": list(MAP_TYPES),
            "limits": self._limits(), "max_batch_size": s.max_batch_size if s.batching else 1,
            "buckets": [b.name for b in self.buckets], "determinism": DETERMINISM,
            "versions": {"torch": torch.__version__},
        }
        if self.trajectory_model is None:
            return base | {"model": self._model_version({})}
        info, sc = self.trajectory_model.info, self.trajectory_model.sample_config
        return base | {
            "model": self._model_version(info), "latent_method": str(info.get("latent_method", "")),
            "inference": str(info.get("inference", "")), "num_modes": int(info.get("num_modes", 0)),
            "history_frames": sc.history_frames, "future_frames": sc.future_frames, "dt_s": sc.dt_s,
        }

    def image_info(self) -> dict[str, Any]:
        base: dict[str, Any] = {
            "domain": "image", "loaded": self.image_model is not None, "device": self.device,
            "limits": self._limits(), "max_batch_size": 1, "determinism": "same request and seed, same PNG bytes",
            "versions": {"torch": torch.__version__},
        }
        if self.image_model is None:
            return base | {"model": self._model_version({})}
        info = self.image_model.info
        return base | {
            "model": self._model_version(info), "latent_method": str(info.get("latent_method", "")),
            "attribute_names": list(self.image_model.attribute_names),
            "image_methods": [str(m) for m in info.get("methods", [])],
        }

    def _limits(self) -> dict[str, int]:
        s = self.settings
        return {
            "max_agents": s.max_agents, "max_targets": s.max_targets, "max_states_per_agent": s.max_states_per_agent,
            "max_polylines": s.max_polylines, "max_points_per_polyline": s.max_points_per_polyline,
            "max_samples": s.max_samples, "max_image_bytes": s.max_image_bytes,
            "max_message_bytes": s.max_message_bytes,
        }

    # ------------------------------------------------------------ trajectories

    def _trajectory(self) -> TrajectoryModel:
        if self.trajectory_model is None:
            raise ModelNotLoaded("no trajectory bundle is loaded (start with --trajectory-bundle)")
        return self.trajectory_model

    def trajectory_sample_config(self) -> SampleConfig:
        """The loaded trajectory model's sample layout (what request validation must follow); ModelNotLoaded else."""
        return self._trajectory().sample_config

    def image_attribute_names(self) -> list[str]:
        """The loaded image model's attribute names, in flag order; ModelNotLoaded else."""
        return list(self._image().attribute_names)

    def build_arrays(self, req: TrajectoryRequest) -> dict[str, np.ndarray]:
        """Samples for the request's targets (plus the ground-truth future for Reconstruct)."""
        model = self._trajectory()
        try:
            return scene_samples(model.sample_config, req.agents, req.target_ids, req.map_polylines, req.futures)
        except ValueError as exc:
            raise InvalidRequest("scene", str(exc)) from exc

    async def predict_trajectories(self, req: TrajectoryRequest, received_s: float, deadline_s: float | None = None,
                                   is_cancelled: Callable[[], bool] | None = None) -> TrajectoryResponse:
        return await self._trajectories("predict", req, received_s, deadline_s, is_cancelled)

    async def reconstruct_trajectories(self, req: TrajectoryRequest, received_s: float,
                                       deadline_s: float | None = None,
                                       is_cancelled: Callable[[], bool] | None = None) -> TrajectoryResponse:
        if req.futures is None:
            raise InvalidRequest("futures", "Reconstruct needs the ground-truth future of every target")
        return await self._trajectories("reconstruct", req, received_s, deadline_s, is_cancelled)

    async def _trajectories(self, op: str, req: TrajectoryRequest, received_s: float, deadline_s: float | None,
                            is_cancelled: Callable[[], bool] | None) -> TrajectoryResponse:
        model = self._trajectory()
        self._require_ready()
        arrays = await self.offload(lambda: self.build_arrays(req))
        bucket = choose_bucket(arrays, self.buckets)
        key = f"{op}:{bucket.name}"
        pred, stats = await self.trajectory_batcher.submit(key, arrays, len(req.target_ids), deadline_s,
                                                           is_cancelled)
        agents = await self.offload_answer(lambda: scene_modes(arrays, pred, req.target_ids,
                                                               with_metrics=op == "reconstruct"))
        mean = None
        if op == "reconstruct":
            mean = {k: float(np.nanmean([a.metrics[k] for a in agents])) for k in ("min_ade_m", "min_fde_m", "nll")}
        info = model.info
        method = f"{info.get('latent_method', '')}:{pred['method'] or info.get('inference', '')}"
        return TrajectoryResponse(req.header, req.scene_id, agents, method, self._model_version(info),
                                  _timing(stats, received_s, bucket.name), model.sample_config.dt_s, mean)

    def run_group(self, domain: str, key: str, payloads: list[Any]) -> list[Any]:
        """One group's forward on this process's own models (what a compute process runs for its parent)."""
        if domain == "trajectory":
            return self._forward_trajectories(key, payloads)
        return self._forward_images(key, payloads)

    def _run_trajectory_group(self, key: str, payloads: list[dict[str, np.ndarray]], record: bool = True
                              ) -> list[dict[str, Any]]:
        """Executor side: stack, forward once, split (float64 numpy per request), here or in the compute process."""
        if record:
            pad_n, pad_p = padding_fractions(payloads, self._bucket_by_name[key.split(":")[1]])
            metrics.PADDING_FRACTION.labels("trajectory", "neighbours").observe(pad_n)
            metrics.PADDING_FRACTION.labels("trajectory", "segments").observe(pad_p)
        if self._process is not None:
            return self._process.run("trajectory", key, payloads)
        return self._forward_trajectories(key, payloads)

    def _forward_trajectories(self, key: str, payloads: list[dict[str, np.ndarray]]) -> list[dict[str, Any]]:
        model = self._trajectory()
        op, bucket_name = key.split(":")
        batch, sizes = stack_requests(payloads, self._bucket_by_name[bucket_name])
        batch = batch.to(self.device)
        with torch.no_grad():
            pred = model.predict(batch) if op == "predict" else model.reconstruct(batch)
        return [modes_to_numpy(part) for part in split_outputs(pred, sizes)]

    # ------------------------------------------------------------ images

    def _image(self) -> ImageModel:
        if self.image_model is None:
            raise ModelNotLoaded("no image bundle is loaded (start with --image-bundle)")
        return self.image_model

    async def sample_images(self, req: ImageSampleRequest, received_s: float, deadline_s: float | None = None,
                            is_cancelled: Callable[[], bool] | None = None) -> ImageResponse:
        model = self._image()
        self._require_ready()
        images, stats = await self.image_batcher.submit("sample", req, req.num_samples, deadline_s, is_cancelled)
        method = req.method or str(model.info.get("default_method", (model.info.get("methods") or [""])[0]))
        return ImageResponse(images, method, self._model_version(model.info), _timing(stats, received_s, "image"),
                             req.flags)

    async def reconstruct_image(self, req: ImageReconstructRequest, received_s: float,
                                deadline_s: float | None = None,
                                is_cancelled: Callable[[], bool] | None = None) -> ImageResponse:
        model = self._image()
        self._require_ready()
        images, stats = await self.image_batcher.submit("reconstruct", req, 1, deadline_s, is_cancelled)
        method = f"{model.info.get('latent_method', '')}:posterior"
        return ImageResponse(images, method, self._model_version(model.info), _timing(stats, received_s, "image"),
                             req.flags)

    def _run_image_group(self, key: str, payloads: list[Any]) -> list[Any]:
        if self._process is not None:
            return self._process.run("image", key, payloads)
        return self._forward_images(key, payloads)

    def _forward_images(self, key: str, payloads: list[Any]) -> list[Any]:
        model = self._image()
        out = []
        for req in payloads:  # images are not batched across requests (per-request seeds)
            flags = torch.from_numpy(np.asarray(req.flags, np.float32)[None]).to(self.device)
            try:
                with torch.no_grad():
                    if key == "sample":
                        imgs = model.sample(flags, req.num_samples, req.method, seed=req.seed)[0]  # (n, 3, 64, 64)
                    else:
                        img = torch.from_numpy(np.asarray(req.image, np.float32)[None]).to(self.device)
                        imgs = model.reconstruct(img, flags)  # (1, 3, 64, 64)
            except ValueError as exc:  # the model's own input checks (e.g. num_samples above 2D+1 sigma points)
                out.append(InvalidRequest("request", str(exc)))
                continue
            out.append((imgs.detach().cpu().clamp(0, 1) * 255).round().to(torch.uint8).numpy())
        return out
