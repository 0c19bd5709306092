"""Wire conversion: proto <-> domain requests/responses, with every validation that names the offending field.

The REST adapter parses JSON into the same proto messages (json_io) and then uses these functions, so both
transports validate identically. Bad input raises InvalidRequest("scene.agents[2].x_m", ...).

- trajectory: scenes (agents, targets, maps, futures) -> TrajectoryRequest; TrajectoryResponse -> proto
- image: attribute flags, image decoding / PNG encoding, image requests and responses
- wire: the protobuf wire writer of the response modes
- messages: model version, timing and model info messages
- json_io: JSON <-> proto (REST)
"""

from service.convert.image import (
    decode_image,
    encode_png,
    image_reconstruct_request_from_proto,
    image_reconstruct_response_to_proto,
    image_response_to_proto,
    image_sample_request_from_proto,
)
from service.convert.json_io import proto_from_json, proto_to_json
from service.convert.messages import model_info_to_proto
from service.convert.trajectory import (
    reconstruct_request_from_proto,
    reconstruct_response_to_proto,
    trajectory_request_from_proto,
    trajectory_response_to_proto,
)

__all__ = [
    "decode_image", "encode_png", "image_reconstruct_request_from_proto", "image_reconstruct_response_to_proto",
    "image_response_to_proto", "image_sample_request_from_proto", "model_info_to_proto", "proto_from_json",
    "proto_to_json", "reconstruct_request_from_proto", "reconstruct_response_to_proto",
    "trajectory_request_from_proto", "trajectory_response_to_proto",
]
