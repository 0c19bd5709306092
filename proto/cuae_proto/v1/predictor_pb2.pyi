from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Header(_message.Message):
    __slots__ = ("stamp_ns", "frame_id", "seq")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    frame_id: str
    seq: int
    def __init__(self, stamp_ns: _Optional[int] = ..., frame_id: _Optional[str] = ..., seq: _Optional[int] = ...) -> None: ...

class ModelVersion(_message.Message):
    __slots__ = ("name", "version", "bundle_hash", "variant")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    BUNDLE_HASH_FIELD_NUMBER: _ClassVar[int]
    VARIANT_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    bundle_hash: str
    variant: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., bundle_hash: _Optional[str] = ..., variant: _Optional[str] = ...) -> None: ...

class ServerTiming(_message.Message):
    __slots__ = ("queue_us", "compute_us", "total_us", "batch_size", "bucket")
    QUEUE_US_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_US_FIELD_NUMBER: _ClassVar[int]
    TOTAL_US_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    BUCKET_FIELD_NUMBER: _ClassVar[int]
    queue_us: int
    compute_us: int
    total_us: int
    batch_size: int
    bucket: str
    def __init__(self, queue_us: _Optional[int] = ..., compute_us: _Optional[int] = ..., total_us: _Optional[int] = ..., batch_size: _Optional[int] = ..., bucket: _Optional[str] = ...) -> None: ...

class Point2(_message.Message):
    __slots__ = ("x_m", "y_m")
    X_M_FIELD_NUMBER: _ClassVar[int]
    Y_M_FIELD_NUMBER: _ClassVar[int]
    x_m: float
    y_m: float
    def __init__(self, x_m: _Optional[float] = ..., y_m: _Optional[float] = ...) -> None: ...

class AgentState(_message.Message):
    __slots__ = ("t_s", "x_m", "y_m", "heading_rad", "speed_mps")
    T_S_FIELD_NUMBER: _ClassVar[int]
    X_M_FIELD_NUMBER: _ClassVar[int]
    Y_M_FIELD_NUMBER: _ClassVar[int]
    HEADING_RAD_FIELD_NUMBER: _ClassVar[int]
    SPEED_MPS_FIELD_NUMBER: _ClassVar[int]
    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    def __init__(self, t_s: _Optional[float] = ..., x_m: _Optional[float] = ..., y_m: _Optional[float] = ..., heading_rad: _Optional[float] = ..., speed_mps: _Optional[float] = ...) -> None: ...

class Agent(_message.Message):
    __slots__ = ("agent_id", "agent_type", "length_m", "width_m", "states")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    AGENT_TYPE_FIELD_NUMBER: _ClassVar[int]
    LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    agent_type: str
    length_m: float
    width_m: float
    states: _containers.RepeatedCompositeFieldContainer[AgentState]
    def __init__(self, agent_id: _Optional[str] = ..., agent_type: _Optional[str] = ..., length_m: _Optional[float] = ..., width_m: _Optional[float] = ..., states: _Optional[_Iterable[_Union[AgentState, _Mapping]]] = ...) -> None: ...

class Polyline(_message.Message):
    __slots__ = ("type", "points")
    TYPE_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    type: str
    points: _containers.RepeatedCompositeFieldContainer[Point2]
    def __init__(self, type: _Optional[str] = ..., points: _Optional[_Iterable[_Union[Point2, _Mapping]]] = ...) -> None: ...

class InlineMap(_message.Message):
    __slots__ = ("polylines",)
    POLYLINES_FIELD_NUMBER: _ClassVar[int]
    polylines: _containers.RepeatedCompositeFieldContainer[Polyline]
    def __init__(self, polylines: _Optional[_Iterable[_Union[Polyline, _Mapping]]] = ...) -> None: ...

class MapContext(_message.Message):
    __slots__ = ("map_id", "inline_map")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    INLINE_MAP_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    inline_map: InlineMap
    def __init__(self, map_id: _Optional[str] = ..., inline_map: _Optional[_Union[InlineMap, _Mapping]] = ...) -> None: ...

class Scene(_message.Message):
    __slots__ = ("header", "scene_id", "agents", "target_ids", "map")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    AGENTS_FIELD_NUMBER: _ClassVar[int]
    TARGET_IDS_FIELD_NUMBER: _ClassVar[int]
    MAP_FIELD_NUMBER: _ClassVar[int]
    header: Header
    scene_id: str
    agents: _containers.RepeatedCompositeFieldContainer[Agent]
    target_ids: _containers.RepeatedScalarFieldContainer[str]
    map: MapContext
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., scene_id: _Optional[str] = ..., agents: _Optional[_Iterable[_Union[Agent, _Mapping]]] = ..., target_ids: _Optional[_Iterable[str]] = ..., map: _Optional[_Union[MapContext, _Mapping]] = ...) -> None: ...

class TrajectoryPoint(_message.Message):
    __slots__ = ("t_s", "x_m", "y_m", "heading_rad", "cov_xx_m2", "cov_xy_m2", "cov_yy_m2")
    T_S_FIELD_NUMBER: _ClassVar[int]
    X_M_FIELD_NUMBER: _ClassVar[int]
    Y_M_FIELD_NUMBER: _ClassVar[int]
    HEADING_RAD_FIELD_NUMBER: _ClassVar[int]
    COV_XX_M2_FIELD_NUMBER: _ClassVar[int]
    COV_XY_M2_FIELD_NUMBER: _ClassVar[int]
    COV_YY_M2_FIELD_NUMBER: _ClassVar[int]
    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    cov_xx_m2: float
    cov_xy_m2: float
    cov_yy_m2: float
    def __init__(self, t_s: _Optional[float] = ..., x_m: _Optional[float] = ..., y_m: _Optional[float] = ..., heading_rad: _Optional[float] = ..., cov_xx_m2: _Optional[float] = ..., cov_xy_m2: _Optional[float] = ..., cov_yy_m2: _Optional[float] = ...) -> None: ...

class Mode(_message.Message):
    __slots__ = ("probability", "points")
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    probability: float
    points: _containers.RepeatedCompositeFieldContainer[TrajectoryPoint]
    def __init__(self, probability: _Optional[float] = ..., points: _Optional[_Iterable[_Union[TrajectoryPoint, _Mapping]]] = ...) -> None: ...

class AgentPrediction(_message.Message):
    __slots__ = ("agent_id", "modes")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    modes: _containers.RepeatedCompositeFieldContainer[Mode]
    def __init__(self, agent_id: _Optional[str] = ..., modes: _Optional[_Iterable[_Union[Mode, _Mapping]]] = ...) -> None: ...

class PredictTrajectoriesRequest(_message.Message):
    __slots__ = ("scene",)
    SCENE_FIELD_NUMBER: _ClassVar[int]
    scene: Scene
    def __init__(self, scene: _Optional[_Union[Scene, _Mapping]] = ...) -> None: ...

class PredictTrajectoriesResponse(_message.Message):
    __slots__ = ("header", "scene_id", "agents", "method", "model", "timing", "time_step_s")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    AGENTS_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    TIME_STEP_S_FIELD_NUMBER: _ClassVar[int]
    header: Header
    scene_id: str
    agents: _containers.RepeatedCompositeFieldContainer[AgentPrediction]
    method: str
    model: ModelVersion
    timing: ServerTiming
    time_step_s: float
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., scene_id: _Optional[str] = ..., agents: _Optional[_Iterable[_Union[AgentPrediction, _Mapping]]] = ..., method: _Optional[str] = ..., model: _Optional[_Union[ModelVersion, _Mapping]] = ..., timing: _Optional[_Union[ServerTiming, _Mapping]] = ..., time_step_s: _Optional[float] = ...) -> None: ...

class AgentFuture(_message.Message):
    __slots__ = ("agent_id", "states")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    states: _containers.RepeatedCompositeFieldContainer[AgentState]
    def __init__(self, agent_id: _Optional[str] = ..., states: _Optional[_Iterable[_Union[AgentState, _Mapping]]] = ...) -> None: ...

class ReconstructionMetrics(_message.Message):
    __slots__ = ("min_ade_m", "min_fde_m", "nll")
    MIN_ADE_M_FIELD_NUMBER: _ClassVar[int]
    MIN_FDE_M_FIELD_NUMBER: _ClassVar[int]
    NLL_FIELD_NUMBER: _ClassVar[int]
    min_ade_m: float
    min_fde_m: float
    nll: float
    def __init__(self, min_ade_m: _Optional[float] = ..., min_fde_m: _Optional[float] = ..., nll: _Optional[float] = ...) -> None: ...

class AgentReconstruction(_message.Message):
    __slots__ = ("agent_id", "modes", "metrics")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    modes: _containers.RepeatedCompositeFieldContainer[Mode]
    metrics: ReconstructionMetrics
    def __init__(self, agent_id: _Optional[str] = ..., modes: _Optional[_Iterable[_Union[Mode, _Mapping]]] = ..., metrics: _Optional[_Union[ReconstructionMetrics, _Mapping]] = ...) -> None: ...

class ReconstructTrajectoriesRequest(_message.Message):
    __slots__ = ("scene", "futures")
    SCENE_FIELD_NUMBER: _ClassVar[int]
    FUTURES_FIELD_NUMBER: _ClassVar[int]
    scene: Scene
    futures: _containers.RepeatedCompositeFieldContainer[AgentFuture]
    def __init__(self, scene: _Optional[_Union[Scene, _Mapping]] = ..., futures: _Optional[_Iterable[_Union[AgentFuture, _Mapping]]] = ...) -> None: ...

class ReconstructTrajectoriesResponse(_message.Message):
    __slots__ = ("header", "scene_id", "agents", "mean_metrics", "method", "model", "timing")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SCENE_ID_FIELD_NUMBER: _ClassVar[int]
    AGENTS_FIELD_NUMBER: _ClassVar[int]
    MEAN_METRICS_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    header: Header
    scene_id: str
    agents: _containers.RepeatedCompositeFieldContainer[AgentReconstruction]
    mean_metrics: ReconstructionMetrics
    method: str
    model: ModelVersion
    timing: ServerTiming
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., scene_id: _Optional[str] = ..., agents: _Optional[_Iterable[_Union[AgentReconstruction, _Mapping]]] = ..., mean_metrics: _Optional[_Union[ReconstructionMetrics, _Mapping]] = ..., method: _Optional[str] = ..., model: _Optional[_Union[ModelVersion, _Mapping]] = ..., timing: _Optional[_Union[ServerTiming, _Mapping]] = ...) -> None: ...

class AttributeNames(_message.Message):
    __slots__ = ("names",)
    NAMES_FIELD_NUMBER: _ClassVar[int]
    names: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, names: _Optional[_Iterable[str]] = ...) -> None: ...

class AttributeFlags(_message.Message):
    __slots__ = ("flags",)
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    flags: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, flags: _Optional[_Iterable[float]] = ...) -> None: ...

class PredictImagesRequest(_message.Message):
    __slots__ = ("names", "flags", "num_samples", "method", "seed")
    NAMES_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    names: AttributeNames
    flags: AttributeFlags
    num_samples: int
    method: str
    seed: int
    def __init__(self, names: _Optional[_Union[AttributeNames, _Mapping]] = ..., flags: _Optional[_Union[AttributeFlags, _Mapping]] = ..., num_samples: _Optional[int] = ..., method: _Optional[str] = ..., seed: _Optional[int] = ...) -> None: ...

class PredictImagesResponse(_message.Message):
    __slots__ = ("images_png", "method", "model", "timing", "flags")
    IMAGES_PNG_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    images_png: _containers.RepeatedScalarFieldContainer[bytes]
    method: str
    model: ModelVersion
    timing: ServerTiming
    flags: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, images_png: _Optional[_Iterable[bytes]] = ..., method: _Optional[str] = ..., model: _Optional[_Union[ModelVersion, _Mapping]] = ..., timing: _Optional[_Union[ServerTiming, _Mapping]] = ..., flags: _Optional[_Iterable[float]] = ...) -> None: ...

class ReconstructImagesRequest(_message.Message):
    __slots__ = ("image", "names", "flags")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    NAMES_FIELD_NUMBER: _ClassVar[int]
    FLAGS_FIELD_NUMBER: _ClassVar[int]
    image: bytes
    names: AttributeNames
    flags: AttributeFlags
    def __init__(self, image: _Optional[bytes] = ..., names: _Optional[_Union[AttributeNames, _Mapping]] = ..., flags: _Optional[_Union[AttributeFlags, _Mapping]] = ...) -> None: ...

class ReconstructImagesResponse(_message.Message):
    __slots__ = ("image_png", "method", "model", "timing")
    IMAGE_PNG_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    image_png: bytes
    method: str
    model: ModelVersion
    timing: ServerTiming
    def __init__(self, image_png: _Optional[bytes] = ..., method: _Optional[str] = ..., model: _Optional[_Union[ModelVersion, _Mapping]] = ..., timing: _Optional[_Union[ServerTiming, _Mapping]] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class InputLimits(_message.Message):
    __slots__ = ("max_agents", "max_targets", "max_states_per_agent", "max_polylines", "max_points_per_polyline", "max_samples", "max_image_bytes", "max_message_bytes")
    MAX_AGENTS_FIELD_NUMBER: _ClassVar[int]
    MAX_TARGETS_FIELD_NUMBER: _ClassVar[int]
    MAX_STATES_PER_AGENT_FIELD_NUMBER: _ClassVar[int]
    MAX_POLYLINES_FIELD_NUMBER: _ClassVar[int]
    MAX_POINTS_PER_POLYLINE_FIELD_NUMBER: _ClassVar[int]
    MAX_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    MAX_IMAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_MESSAGE_BYTES_FIELD_NUMBER: _ClassVar[int]
    max_agents: int
    max_targets: int
    max_states_per_agent: int
    max_polylines: int
    max_points_per_polyline: int
    max_samples: int
    max_image_bytes: int
    max_message_bytes: int
    def __init__(self, max_agents: _Optional[int] = ..., max_targets: _Optional[int] = ..., max_states_per_agent: _Optional[int] = ..., max_polylines: _Optional[int] = ..., max_points_per_polyline: _Optional[int] = ..., max_samples: _Optional[int] = ..., max_image_bytes: _Optional[int] = ..., max_message_bytes: _Optional[int] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("domain", "loaded", "model", "device", "latent_method", "inference", "num_modes", "history_frames", "future_frames", "dt_s", "map_ids", "agent_types", "map_types", "attribute_names", "image_methods", "limits", "buckets", "max_batch_size", "determinism", "versions")
    class VersionsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    DOMAIN_FIELD_NUMBER: _ClassVar[int]
    LOADED_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    LATENT_METHOD_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_FIELD_NUMBER: _ClassVar[int]
    NUM_MODES_FIELD_NUMBER: _ClassVar[int]
    HISTORY_FRAMES_FIELD_NUMBER: _ClassVar[int]
    FUTURE_FRAMES_FIELD_NUMBER: _ClassVar[int]
    DT_S_FIELD_NUMBER: _ClassVar[int]
    MAP_IDS_FIELD_NUMBER: _ClassVar[int]
    AGENT_TYPES_FIELD_NUMBER: _ClassVar[int]
    MAP_TYPES_FIELD_NUMBER: _ClassVar[int]
    ATTRIBUTE_NAMES_FIELD_NUMBER: _ClassVar[int]
    IMAGE_METHODS_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    BUCKETS_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    DETERMINISM_FIELD_NUMBER: _ClassVar[int]
    VERSIONS_FIELD_NUMBER: _ClassVar[int]
    domain: str
    loaded: bool
    model: ModelVersion
    device: str
    latent_method: str
    inference: str
    num_modes: int
    history_frames: int
    future_frames: int
    dt_s: float
    map_ids: _containers.RepeatedScalarFieldContainer[str]
    agent_types: _containers.RepeatedScalarFieldContainer[str]
    map_types: _containers.RepeatedScalarFieldContainer[str]
    attribute_names: _containers.RepeatedScalarFieldContainer[str]
    image_methods: _containers.RepeatedScalarFieldContainer[str]
    limits: InputLimits
    buckets: _containers.RepeatedScalarFieldContainer[str]
    max_batch_size: int
    determinism: str
    versions: _containers.ScalarMap[str, str]
    def __init__(self, domain: _Optional[str] = ..., loaded: _Optional[bool] = ..., model: _Optional[_Union[ModelVersion, _Mapping]] = ..., device: _Optional[str] = ..., latent_method: _Optional[str] = ..., inference: _Optional[str] = ..., num_modes: _Optional[int] = ..., history_frames: _Optional[int] = ..., future_frames: _Optional[int] = ..., dt_s: _Optional[float] = ..., map_ids: _Optional[_Iterable[str]] = ..., agent_types: _Optional[_Iterable[str]] = ..., map_types: _Optional[_Iterable[str]] = ..., attribute_names: _Optional[_Iterable[str]] = ..., image_methods: _Optional[_Iterable[str]] = ..., limits: _Optional[_Union[InputLimits, _Mapping]] = ..., buckets: _Optional[_Iterable[str]] = ..., max_batch_size: _Optional[int] = ..., determinism: _Optional[str] = ..., versions: _Optional[_Mapping[str, str]] = ...) -> None: ...
