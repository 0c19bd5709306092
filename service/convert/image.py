"""Image requests and responses: attribute flags, PNG/JPEG decoding with limits, deterministic PNG encoding."""

from __future__ import annotations

import io

import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb
from google.protobuf.message import Message
from PIL import Image

from service.convert.messages import model_to_proto, timing_to_proto
from service.errors import InvalidRequest
from service.requests import ImageReconstructRequest, ImageResponse, ImageSampleRequest
from service.settings import Settings

IMAGE_SIZE = 64
MAX_IMAGE_SIDE = 4096  # pixels; larger images are refused before decoding the pixels


def _flags(msg: Message, names_field: str, flags_field: str, attribute_names: list[str], oneof: str) -> np.ndarray:
    which = msg.WhichOneof(oneof)
    if which is None:
        raise InvalidRequest(oneof, f"set either {names_field} or {flags_field}")
    out = np.zeros(len(attribute_names), np.float32)
    if which == names_field:
        index = {n: i for i, n in enumerate(attribute_names)}
        for i, name in enumerate(getattr(msg, names_field).names):
            if name not in index:
                raise InvalidRequest(f"{names_field}.names[{i}]", f"unknown attribute {name!r}")
            out[index[name]] = 1.0
        return out
    flags = list(getattr(msg, flags_field).flags)
    if len(flags) != len(attribute_names):
        raise InvalidRequest(f"{flags_field}.flags", f"{len(flags)} values, expected {len(attribute_names)}")
    for i, v in enumerate(flags):
        if v not in (0.0, 1.0):
            raise InvalidRequest(f"{flags_field}.flags[{i}]", f"must be 0 or 1, got {v}")
    return np.asarray(flags, np.float32)


def image_sample_request_from_proto(request: pb.PredictImagesRequest, attribute_names: list[str],
                                    methods: list[str], limits: Settings) -> ImageSampleRequest:
    flags = _flags(request, "names", "flags", attribute_names, "attributes")
    if not 1 <= request.num_samples <= limits.max_samples:
        raise InvalidRequest("num_samples", f"{request.num_samples}; must be 1 to {limits.max_samples}")
    method = request.method or None
    if method is not None and method not in methods:
        raise InvalidRequest("method", f"unknown method {method!r}; one of {methods}")
    return ImageSampleRequest(flags, int(request.num_samples), method, int(request.seed))


def decode_image(data: bytes, limits: Settings, field: str = "image") -> np.ndarray:
    """PNG/JPEG bytes -> (3, 64, 64) float32 in [0, 1]; refuses empty, oversized and undecodable data."""
    if not data:
        raise InvalidRequest(field, "empty")
    if len(data) > limits.max_image_bytes:
        raise InvalidRequest(field, f"{len(data)} bytes exceed the limit {limits.max_image_bytes}")
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format not in ("PNG", "JPEG"):
                raise InvalidRequest(field, f"format {img.format} is not PNG or JPEG")
            if max(img.size) > MAX_IMAGE_SIDE:
                raise InvalidRequest(field, f"{img.size[0]}x{img.size[1]} pixels exceed {MAX_IMAGE_SIDE}")
            rgb = img.convert("RGB").resize((IMAGE_SIZE, IMAGE_SIZE), Image.Resampling.BILINEAR)
    except InvalidRequest:
        raise
    except Exception as exc:  # PIL raises many types on corrupt data
        raise InvalidRequest(field, f"undecodable image ({type(exc).__name__}: {exc})") from exc
    return np.asarray(rgb, np.float32).transpose(2, 0, 1) / 255.0


def image_reconstruct_request_from_proto(request: pb.ReconstructImagesRequest, attribute_names: list[str],
                                         limits: Settings) -> ImageReconstructRequest:
    flags = _flags(request, "names", "flags", attribute_names, "attributes")
    return ImageReconstructRequest(decode_image(request.image, limits), flags)


def encode_png(image_chw: np.ndarray) -> bytes:
    """(3, H, W) uint8 -> PNG bytes (deterministic)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image_chw.transpose(1, 2, 0))).save(buf, format="PNG")
    return buf.getvalue()


def image_response_to_proto(resp: ImageResponse) -> pb.PredictImagesResponse:
    return pb.PredictImagesResponse(
        images_png=[encode_png(im) for im in resp.images], method=resp.method, model=model_to_proto(resp.model),
        timing=timing_to_proto(resp.timing), flags=[float(f) for f in resp.flags],
    )


def image_reconstruct_response_to_proto(resp: ImageResponse) -> pb.ReconstructImagesResponse:
    return pb.ReconstructImagesResponse(image_png=encode_png(resp.images[0]), method=resp.method,
                                        model=model_to_proto(resp.model), timing=timing_to_proto(resp.timing))
