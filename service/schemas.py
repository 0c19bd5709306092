"""Pydantic models of the REST JSON bodies: the proto messages field for field (OpenAPI docs + HTTP 422).

Bodies use the proto field names, so a validated body goes through `google.protobuf.json_format` into the very
message the gRPC path receives and is converted by the same code (service.convert). Bytes fields are base64.
Numbers default to 0 as in proto3 (whose JSON omits zeros); the shared conversion then rejects what is not
meaningful (e.g. length_m 0). NaN and infinity are refused here already (`allow_inf_nan=False`), naming the
field in the 422 detail, and types are strict (`"num_samples": "2"` is refused, not read as 2).

`check_counts` runs on the parsed JSON before these models: a body with 20,000 agents is refused by its count at
once instead of after validating every agent (issue 11).
"""

from __future__ import annotations

import re
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from service.errors import InvalidRequest

_DIGITS = re.compile(r"-?[0-9]{1,20}")


def _int64_text(value: Any) -> Any:
    """Proto3 JSON writes 64-bit integers as strings of digits: accept those (and only those) as integers."""
    return int(value) if isinstance(value, str) and _DIGITS.fullmatch(value) else value


Int64 = Annotated[int, BeforeValidator(_int64_text)]  # int64 / uint64 fields: a JSON number or a digit string


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class HeaderIn(_Strict):
    stamp_ns: Int64 = 0
    frame_id: str = ""
    seq: Int64 = Field(default=0, ge=0)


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
    seed: Int64 = Field(default=0, ge=0)


class ReconstructImagesIn(_Attributes):
    image: str = Field(description="PNG or JPEG, base64")


def body_dict(model: BaseModel) -> dict:
    """The JSON dict for json_format.ParseDict (unset optionals dropped)."""
    return model.model_dump(exclude_none=True)


def _items(doc: Any, *path: str) -> list | None:
    for key in path:
        if not isinstance(doc, dict):
            return None
        doc = doc.get(key)
    return doc if isinstance(doc, list) else None


def _at_most(items: list | None, limit: int, field: str, what: str) -> None:
    if items is not None and len(items) > limit:
        raise InvalidRequest(field, f"{len(items)} {what} exceed the limit {limit}")


def check_counts(doc: Any, limits: Any) -> None:
    """The list lengths of a parsed body against the settings' limits, before any per-item validation."""
    scene = doc.get("scene") if isinstance(doc, dict) else None
    agents = _items(scene, "agents")
    _at_most(agents, limits.max_agents, "scene.agents", "agents")
    _at_most(_items(scene, "target_ids"), limits.max_targets, "scene.target_ids", "targets")
    for i, agent in enumerate(agents or []):
        _at_most(_items(agent, "states"), limits.max_states_per_agent, f"scene.agents[{i}].states", "states")
    lines = _items(scene, "map", "inline_map", "polylines")
    _at_most(lines, limits.max_polylines, "scene.map.inline_map.polylines", "polylines")
    for i, line in enumerate(lines or []):
        _at_most(_items(line, "points"), limits.max_points_per_polyline,
                 f"scene.map.inline_map.polylines[{i}].points", "points")
    futures = _items(doc, "futures")
    _at_most(futures, limits.max_targets, "futures", "futures")
    for i, fut in enumerate(futures or []):
        _at_most(_items(fut, "states"), limits.max_states_per_agent, f"futures[{i}].states", "states")
    _at_most(_items(doc, "flags", "flags"), 1024, "flags.flags", "flags")
    _at_most(_items(doc, "names", "names"), 1024, "names.names", "names")
