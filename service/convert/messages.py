"""Message pieces every domain's responses share: model version, server timing, model info."""

from __future__ import annotations

from cuae_proto.v1 import predictor_pb2 as pb


def model_to_proto(model: dict[str, str]) -> pb.ModelVersion:
    return pb.ModelVersion(**{k: model.get(k, "") for k in ("name", "version", "bundle_hash", "variant")})


def timing_to_proto(t) -> pb.ServerTiming:
    return pb.ServerTiming(queue_us=t.queue_us, compute_us=t.compute_us, total_us=t.total_us,
                           batch_size=t.batch_size, bucket=t.bucket)


def model_info_to_proto(info: dict) -> pb.ModelInfo:
    msg = pb.ModelInfo(
        domain=info["domain"], loaded=info["loaded"], model=model_to_proto(info["model"]), device=info["device"],
        latent_method=info.get("latent_method", ""), inference=info.get("inference", ""),
        num_modes=info.get("num_modes", 0), history_frames=info.get("history_frames", 0),
        future_frames=info.get("future_frames", 0), dt_s=info.get("dt_s", 0.0),
        map_ids=info.get("map_ids", []), agent_types=info.get("agent_types", []), map_types=info.get("map_types", []),
        attribute_names=info.get("attribute_names", []), image_methods=info.get("image_methods", []),
        limits=pb.InputLimits(**info["limits"]), buckets=info.get("buckets", []),
        max_batch_size=info.get("max_batch_size", 0), determinism=info.get("determinism", ""),
    )
    msg.versions.update(info.get("versions", {}))
    return msg
