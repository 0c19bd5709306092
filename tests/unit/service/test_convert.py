"""service.convert: scene/image validation naming fields, frames, and a property-based fuzz of the conversion."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from cuae_proto.v1 import predictor_pb2 as pb
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from model.data.batch import SampleConfig
from model.data.scene import build_samples
from model.trajectory.serving import to_world_frame
from service import convert
from service.convert import trajectory as traj_convert
from service.errors import InvalidRequest
from service.requests import AgentModes, Header, Timing, TrajectoryResponse
from service.settings import Settings

CFG = SampleConfig()
LIMITS = Settings()
ATTRS = [f"attr{i}" for i in range(40)]


def agent(agent_id: str, agent_type: str = "car", n: int = 10, x0: float = 0.0) -> pb.Agent:
    states = [pb.AgentState(t_s=-0.1 * k, x_m=x0 - k, y_m=1.0, heading_rad=0.0, speed_mps=10.0) for k in range(n)]
    return pb.Agent(agent_id=agent_id, agent_type=agent_type, length_m=4.0, width_m=2.0, states=states)


def predict(*agents: pb.Agent, targets=(), **scene_kw) -> pb.PredictTrajectoriesRequest:
    return pb.PredictTrajectoriesRequest(scene=pb.Scene(agents=list(agents), target_ids=list(targets), **scene_kw))


def convert_scene(req, maps=None):
    return convert.trajectory_request_from_proto(req, CFG, maps or {}, LIMITS)


def test_states_land_on_the_history_grid():
    a = agent("a", n=12)  # two states older than the 10-frame window: ignored
    del a.states[3]  # a gap at t = -0.3 s
    r = convert_scene(predict(a, agent("p", "pedestrian", x0=5)))
    h = r.agents[0]
    assert h.mask.tolist() == [True] * 6 + [False] + [True] * 3
    assert h.xy_m[-1].tolist() == [0.0, 1.0] and h.xy_m[0].tolist() == [-9.0, 1.0]
    np.testing.assert_allclose(h.vel_mps[-1], [10.0, 0.0])
    assert r.target_ids == ["a"]  # default targets: vehicles observed now (the pedestrian is a neighbour)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda r: r.scene.agents[0].states[1].__setattr__("y_m", math.inf), "scene.agents[0].states[1].y_m"),
        (lambda r: r.scene.agents[0].states[1].__setattr__("t_s", 0.3), "scene.agents[0].states[1].t_s"),
        (lambda r: r.scene.agents[0].states[1].__setattr__("t_s", 0.0), "scene.agents[0].states[1].t_s"),
        (lambda r: r.scene.agents[1].__setattr__("agent_id", "a"), "scene.agents[1].agent_id"),
        (lambda r: r.scene.agents[1].__setattr__("width_m", -1.0), "scene.agents[1].width_m"),
        (lambda r: r.scene.agents[1].__setattr__("agent_type", "tram"), "scene.agents[1].agent_type"),
        (lambda r: r.scene.target_ids.append("zz"), "scene.target_ids[0]"),
        (lambda r: r.scene.map.__setattr__("map_id", "X"), "scene.map.map_id"),
        (lambda r: r.scene.map.inline_map.polylines.add(type="solid"), "scene.map.inline_map.polylines[0].points"),
        (lambda r: r.scene.map.inline_map.polylines.add(type="rail", points=[pb.Point2(), pb.Point2()]),
         "scene.map.inline_map.polylines[0].type"),
        (lambda r: r.scene.ClearField("agents"), "scene.agents"),
    ],
)
def test_bad_scenes_name_the_field(mutate, field):
    req = predict(agent("a"), agent("b", x0=10))
    mutate(req)
    with pytest.raises(InvalidRequest) as err:
        convert_scene(req)
    assert err.value.field == field, str(err.value)


def test_limits_are_enforced():
    small = Settings(max_agents=2, max_targets=1, max_states_per_agent=5, max_polylines=1)
    req = predict(agent("a"), agent("b"), agent("c"))
    with pytest.raises(InvalidRequest, match="exceed the limit 2"):
        convert.trajectory_request_from_proto(req, CFG, {}, small)
    with pytest.raises(InvalidRequest, match="states exceed"):
        convert.trajectory_request_from_proto(predict(agent("a")), CFG, {}, small)


def test_reconstruct_needs_matching_futures():
    fut = pb.AgentFuture(agent_id="a", states=[pb.AgentState(t_s=0.1 * k, x_m=k) for k in range(1, 31)])
    ok = convert.reconstruct_request_from_proto(
        pb.ReconstructTrajectoriesRequest(scene=predict(agent("a")).scene, futures=[fut]), CFG, {}, LIMITS)
    assert ok.target_ids == ["a"] and ok.futures["a"].mask.all()
    fut.states.add(t_s=3.1)
    with pytest.raises(InvalidRequest) as err:
        convert.reconstruct_request_from_proto(
            pb.ReconstructTrajectoriesRequest(scene=predict(agent("a")).scene, futures=[fut]), CFG, {}, LIMITS)
    assert err.value.field == "futures[0].states[30].t_s"


def test_world_frame_rotates_positions_yaws_and_covariances():
    xy = np.array([[[1.0, 0.0]]])  # (M=1, T=1, 2)
    cov = np.array([[[[4.0, 0.0], [0.0, 1.0]]]])
    xy_w, yaw_w, cov_w = to_world_frame(xy, np.array([[0.5]]), cov, np.array([10.0, 20.0]), math.pi / 2)
    np.testing.assert_allclose(xy_w[0, 0], [10.0, 21.0], atol=1e-12)
    np.testing.assert_allclose(yaw_w[0, 0], 0.5 + math.pi / 2)
    np.testing.assert_allclose(cov_w[0, 0], [[1.0, 0.0], [0.0, 4.0]], atol=1e-12)


def _modes_by_construction(a: AgentModes, dt_s: float) -> list[pb.Mode]:
    """The plain protobuf construction that service.convert.wire.modes_wire must reproduce exactly."""
    M, T = a.xy_m.shape[:2]
    return [pb.Mode(probability=float(a.prob[m]), points=[
        pb.TrajectoryPoint(t_s=(k + 1) * dt_s, x_m=float(a.xy_m[m, k, 0]), y_m=float(a.xy_m[m, k, 1]),
                           heading_rad=float(a.yaw_rad[m, k]), cov_xx_m2=float(a.cov_m2[m, k, 0, 0]),
                           cov_xy_m2=float(a.cov_m2[m, k, 0, 1]), cov_yy_m2=float(a.cov_m2[m, k, 1, 1]))
        for k in range(T)]) for m in range(M)]


@pytest.mark.parametrize(("M", "T", "dt_s"), [(1, 1, 0.1), (6, 30, 0.1), (3, 200, 0.04)])
def test_wire_encoded_modes_equal_the_constructed_messages(M, T, dt_s):
    rng = np.random.default_rng(M * T)
    xy = rng.normal(size=(M, T, 2)) * 1e3
    xy[0, 0] = (0.0, -0.0)  # zeros are dropped on re-serialisation exactly as for constructed messages
    cov = rng.normal(size=(M, T, 2, 2))
    cov[..., 0, 1] = 0.0
    a = AgentModes("7", rng.dirichlet(np.ones(M)), xy, rng.normal(size=(M, T)), cov,
                   {"min_ade_m": 1.0, "min_fde_m": 2.0, "nll": 0.5})
    resp = TrajectoryResponse(Header(3, "map", 9), "s", [a], "m", {"name": "n"}, Timing(1, 2, 3, 4, "b"), dt_s,
                              {"min_ade_m": 1.0, "min_fde_m": 2.0, "nll": 0.5})
    expected = pb.AgentPrediction(agent_id="7", modes=_modes_by_construction(a, dt_s))
    got = convert.trajectory_response_to_proto(resp).agents[0]
    assert got == expected
    assert got.SerializeToString() == expected.SerializeToString()
    rec = convert.reconstruct_response_to_proto(resp).agents[0]
    assert list(rec.modes) == list(expected.modes) and rec.metrics.min_fde_m == 2.0


def test_vectorised_agents_equal_the_agent_by_agent_path():
    req = predict(agent("a", n=12), agent("b", "pedestrian", n=3, x0=5), agent("c", n=7, x0=-8))
    del req.scene.agents[0].states[4]
    req.scene.agents[2].states[2].heading_rad = 0.7
    fast = traj_convert._valid_agents_at_once(req.scene.agents, CFG, LIMITS)
    assert fast is not None
    for i, (got, pa) in enumerate(zip(fast, req.scene.agents, strict=True)):
        ref = traj_convert._agent_from_proto(pa, f"scene.agents[{i}]", CFG, LIMITS)
        assert (got.track_id, got.agent_type, got.length_m, got.width_m) == (ref.track_id, ref.agent_type,
                                                                              ref.length_m, ref.width_m)
        for name in ("xy_m", "yaw_rad", "vel_mps", "mask"):
            assert getattr(got, name).tobytes() == getattr(ref, name).tobytes(), name
    req.scene.agents[1].states.add(t_s=-0.1)  # a duplicate frame: the fast path declines, the slow one names it
    assert traj_convert._valid_agents_at_once(req.scene.agents, CFG, LIMITS) is None


def _png(size=(64, 64)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, (255, 0, 0)).save(buf, format="PNG")
    return buf.getvalue()


def test_images_and_attributes():
    req = pb.ReconstructImagesRequest(image=_png((100, 80)), names=pb.AttributeNames(names=["attr3"]))
    out = convert.image_reconstruct_request_from_proto(req, ATTRS, LIMITS)
    assert out.image.shape == (3, 64, 64) and out.image[0].max() == 1.0 and out.flags[3] == 1 and out.flags.sum() == 1
    with pytest.raises(InvalidRequest, match="exceed 4096"):
        convert.decode_image(_png((5000, 10)), LIMITS)
    with pytest.raises(InvalidRequest, match="undecodable"):
        convert.decode_image(_png()[:40], LIMITS)
    with pytest.raises(InvalidRequest) as err:
        convert.image_sample_request_from_proto(
            pb.PredictImagesRequest(flags=pb.AttributeFlags(flags=[0.5] + [0] * 39), num_samples=1), ATTRS, [], LIMITS)
    assert err.value.field == "flags.flags[0]"
    with pytest.raises(InvalidRequest) as err:
        convert.image_sample_request_from_proto(pb.PredictImagesRequest(num_samples=1), ATTRS, [], LIMITS)
    assert err.value.field == "attributes"
    with pytest.raises(InvalidRequest) as err:
        convert.image_sample_request_from_proto(
            pb.PredictImagesRequest(names=pb.AttributeNames(), num_samples=2, method="magic"), ATTRS, ["xp"], LIMITS)
    assert err.value.field == "method"


# ---------------------------------------------------------------- fuzz

BAD_FLOATS = [math.nan, math.inf, -math.inf, 1e308, -0.137, 0.3, 0.0, -5.0]
STATE_FIELDS = ["t_s", "x_m", "y_m", "heading_rad", "speed_mps"]


@st.composite
def scenes(draw) -> pb.Scene:
    """A valid seeded scene, then 0-3 random corruptions of fields, ids, types, states, targets or the map."""
    n = draw(st.integers(1, 5))
    scene = pb.Scene()
    for i in range(n):
        x0 = draw(st.floats(-40, 40))
        steps = draw(st.integers(1, 12))
        a = agent(f"a{i}", draw(st.sampled_from(["car", "truck", "bus", "pedestrian", "bicycle"])), steps, x0)
        scene.agents.append(a)
    scene.target_ids.extend(draw(st.lists(st.sampled_from([f"a{i}" for i in range(n)] + ["x"]), max_size=3,
                                          unique=True)))
    kind = draw(st.sampled_from(["none", "id", "inline"]))
    if kind == "id":
        scene.map.map_id = draw(st.sampled_from(["m", "nope"]))
    elif kind == "inline":
        for _ in range(draw(st.integers(0, 4))):
            pts = [pb.Point2(x_m=draw(st.floats(-60, 60)), y_m=draw(st.floats(-60, 60)))
                   for _ in range(draw(st.integers(2, 6)))]
            scene.map.inline_map.polylines.add(type=draw(st.sampled_from(["solid", "dashed", "crosswalk"])),
                                               points=pts)
    for _ in range(draw(st.integers(0, 3))):
        what = draw(st.sampled_from(["state", "size", "type", "id", "drop_states", "point", "poly_type"]))
        a = scene.agents[draw(st.integers(0, n - 1))]
        if what == "state" and a.states:
            s = a.states[draw(st.integers(0, len(a.states) - 1))]
            setattr(s, draw(st.sampled_from(STATE_FIELDS)), draw(st.sampled_from(BAD_FLOATS)))
        elif what == "size":
            setattr(a, draw(st.sampled_from(["length_m", "width_m"])), draw(st.sampled_from(BAD_FLOATS)))
        elif what == "type":
            a.agent_type = draw(st.sampled_from(["tram", "", "pedestrian"]))
        elif what == "id":
            a.agent_id = draw(st.sampled_from(["", "a0", "a1"]))
        elif what == "drop_states":
            del a.states[: draw(st.integers(0, len(a.states)))]
        elif what == "point" and scene.map.inline_map.polylines:
            p = scene.map.inline_map.polylines[0].points[0]
            setattr(p, draw(st.sampled_from(["x_m", "y_m"])), draw(st.sampled_from(BAD_FLOATS)))
        elif what == "poly_type" and scene.map.inline_map.polylines:
            scene.map.inline_map.polylines[0].type = "rail"
    return scene


MAPS = {"m": traj_convert._map_from_proto(pb.MapContext(inline_map=pb.InlineMap(polylines=[
    pb.Polyline(type="solid", points=[pb.Point2(x_m=-20, y_m=0), pb.Point2(x_m=20, y_m=0)])])), {}, LIMITS)}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_fuzz_conversion_either_rejects_with_a_field_or_builds_valid_samples(scene):
    try:
        req = convert.trajectory_request_from_proto(pb.PredictTrajectoriesRequest(scene=scene), CFG, MAPS, LIMITS)
    except InvalidRequest as exc:
        assert exc.field and str(exc).startswith(exc.field)
        return
    arrays = build_samples(req.agents, req.target_ids, req.map_polylines, CFG)  # never raises after validation
    assert arrays["hist_xy"].shape[0] == len(req.target_ids) >= 1
    for name, arr in arrays.items():
        if arr.dtype.kind == "f":
            assert np.isfinite(arr).all(), name


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_image_bytes(data):
    try:
        img = convert.decode_image(data, LIMITS)
    except InvalidRequest as exc:
        assert exc.field == "image"
        return
    assert img.shape == (3, 64, 64)
