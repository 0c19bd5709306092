"""Pydantic models of the REST JSON bodies: the proto messages field for field (OpenAPI docs + HTTP 422).

Bodies use the proto field names, so a validated body goes through `google.protobuf.json_format` into the very
message the gRPC path receives and is converted by the same code (service.convert). Bytes fields are base64.
Numbers default to 0 as in proto3 (whose JSON omits zeros); the shared conversion then rejects what is not
meaningful (e.g. length_m 0). NaN and infinity are refused here already (`allow_inf_nan=False`), naming the
field in the 422 detail.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class HeaderIn(_Strict):
    stamp_ns: int = 0
    frame_id: str = ""
    seq: int = Field(default=0, ge=0)


class AgentStateIn(_Strict):
    t_s: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    heading_rad: float = 0.0
    speed_mps: float = 0.0


class AgentIn(_Strict):
    agent_id: str = Field(min_length=1)
    agent_type: str = "car"
    length_m: float = 0.0
    width_m: float = 0.0
    states: list[AgentStateIn]


class Point2In(_Strict):
    x_m: float = 0.0
    y_m: float = 0.0


class PolylineIn(_Strict):
    type: str
    points: list[Point2In]


class InlineMapIn(_Strict):
    polylines: list[PolylineIn]


class MapContextIn(_Strict):
    map_id: str | None = None
    inline_map: InlineMapIn | None = None

    @model_validator(mode="after")
    def _one_source(self) -> MapContextIn:
        if self.map_id is not None and self.inline_map is not None:
            raise ValueError("set map_id or inline_map, not both")
        return self


class SceneIn(_Strict):
    header: HeaderIn = Field(default_factory=HeaderIn)
    scene_id: str = ""
    agents: list[AgentIn]
    target_ids: list[str] = Field(default_factory=list)
    map: MapContextIn | None = None


class PredictTrajectoriesIn(_Strict):
    scene: SceneIn


class AgentFutureIn(_Strict):
    agent_id: str
    states: list[AgentStateIn]


class ReconstructTrajectoriesIn(_Strict):
    scene: SceneIn
    futures: list[AgentFutureIn]


class AttributeNamesIn(_Strict):
    names: list[str]


class AttributeFlagsIn(_Strict):
    flags: list[float]


class _Attributes(_Strict):
    names: AttributeNamesIn | None = None
    flags: AttributeFlagsIn | None = None

    @model_validator(mode="after")
    def _one_source(self):
        if (self.names is None) == (self.flags is None):
            raise ValueError("set exactly one of names and flags")
        return self


class PredictImagesIn(_Attributes):
    num_samples: int = 4
    method: str = ""
    seed: int = Field(default=0, ge=0)


class ReconstructImagesIn(_Attributes):
    image: str = Field(description="PNG or JPEG, base64")


def body_dict(model: BaseModel) -> dict:
    """The JSON dict for json_format.ParseDict (unset optionals dropped)."""
    return model.model_dump(exclude_none=True)
