"""clients/autoware.py on hand-made autoware_perception_msgs: TrackedObjects -> Scene, response -> PredictedObjects."""

from __future__ import annotations

import copy
import math

import pytest
from cuae_proto.v1 import predictor_pb2 as pb

from clients import autoware
from tests.fixtures.autoware_messages import hand_made_history


def test_tracked_objects_map_to_a_scene_in_the_map_frame():
    history = hand_made_history()
    scene = autoware.scene_from_tracked_objects(history, history_frames=10, map_id="Sim_Merge", seq=7)
    assert scene.header.frame_id == "map" and scene.header.seq == 7
    assert scene.header.stamp_ns == 1700000000 * 10**9 + 9 * 10**8  # the newest message is now
    assert scene.map.map_id == "Sim_Merge"
    assert [a.agent_id for a in scene.agents] == ["01" * 16, "02" * 16, "03" * 16]
    assert [a.agent_type for a in scene.agents] == ["car", "car", "pedestrian"]
    car, _, ped = scene.agents
    assert (car.length_m, car.width_m, ped.length_m) == (4.5, 1.8, 0.6)
    assert [s.t_s for s in car.states] == [(k * 10**8 - 9 * 10**8) / 1e9 for k in range(10)]
    assert car.states[-1].t_s == 0.0 and math.isclose(car.states[0].t_s, -0.9)
    assert math.isclose(car.states[-1].x_m, 9.0) and car.states[-1].y_m == 0.0
    assert math.isclose(ped.states[0].heading_rad, 1.2, abs_tol=1e-12)  # quaternion yaw
    assert all(s.speed_mps == 1.5 for s in ped.states)


def test_only_the_newest_history_frames_are_used():
    scene = autoware.scene_from_tracked_objects(hand_made_history(14), history_frames=10)
    assert all(len(a.states) == 10 for a in scene.agents)
    assert min(s.t_s for s in scene.agents[0].states) == pytest.approx(-0.9)


def test_speed_is_the_norm_of_the_twist_and_the_type_the_most_probable_label():
    history = hand_made_history(2)
    obj = history[-1]["objects"][0]
    obj["kinematics"]["twist_with_covariance"]["twist"]["linear"].update(x=3.0, y=4.0)
    obj["classification"] = [{"label": 1, "probability": 0.2}, {"label": 3, "probability": 0.7},
                             {"label": 7, "probability": 0.1}]
    scene = autoware.scene_from_tracked_objects(history)
    assert scene.agents[0].states[-1].speed_mps == 5.0 and scene.agents[0].agent_type == "bus"
    obj["classification"] = []
    assert autoware.scene_from_tracked_objects(history).agents[0].agent_type == "unknown"


@pytest.mark.parametrize(("edit", "match"), [
    (lambda h: h[3]["header"].update(frame_id="base_link"), r"tracked_objects\[3\]\.header\.frame_id"),
    (lambda h: h[2]["objects"][1]["kinematics"].pop("pose_with_covariance"),
     r"tracked_objects\[2\]\.objects\[1\]\.kinematics\.pose_with_covariance: missing"),
    (lambda h: h[0]["objects"][0]["object_id"].update(uuid=[1, 2, 3]), r"objects\[0\]\.object_id\.uuid: expected 16"),
    (lambda h: h[1]["objects"][2]["classification"][0].update(label=42), r"classification\[0\]\.label: unknown"),
    (lambda h: h[4]["objects"][0]["kinematics"]["pose_with_covariance"]["pose"]["position"].update(x=float("nan")),
     r"tracked_objects\[4\]\.objects\[0\].*position\.x: expected a finite number"),
    (lambda h: h[8]["header"]["stamp"].update(sec=1800000000), r"tracked_objects\[8\]\.header\.stamp: after"),
    (lambda h: h[5]["header"]["stamp"].update(nanosec=-1), r"tracked_objects\[5\]\.header\.stamp"),
])
def test_bad_messages_name_the_field(edit, match):
    history = copy.deepcopy(hand_made_history())
    edit(history)
    with pytest.raises(autoware.AutowareMessageError, match=match):
        autoware.scene_from_tracked_objects(history)


def test_empty_history_and_documents():
    with pytest.raises(autoware.AutowareMessageError, match="empty"):
        autoware.scene_from_tracked_objects([])
    h = hand_made_history(3)
    assert autoware.tracked_objects_history({"tracked_objects": h}) == h
    assert autoware.tracked_objects_history(h[0]) == [h[0]]
    with pytest.raises(autoware.AutowareMessageError, match="non-empty list"):
        autoware.tracked_objects_history({"foo": 1})


def response_for(scene: pb.Scene, dt_s: float = 0.1, frames: int = 3) -> pb.PredictTrajectoriesResponse:
    """A hand-made response: two modes per agent driving straight along x at 1 and 2 m per step."""
    resp = pb.PredictTrajectoriesResponse(header=scene.header, scene_id=scene.scene_id, time_step_s=dt_s)
    for agent in scene.agents:
        last = agent.states[-1]
        pred = resp.agents.add(agent_id=agent.agent_id)
        for prob, step in ((0.75, 1.0), (0.25, 2.0)):
            mode = pred.modes.add(probability=prob)
            for k in range(1, frames + 1):
                mode.points.add(t_s=k * dt_s, x_m=last.x_m + step * k, y_m=last.y_m, heading_rad=0.5)
    return resp


def test_responses_map_to_predicted_objects():
    history = hand_made_history()
    scene = autoware.scene_from_tracked_objects(history)
    out = autoware.predicted_objects(response_for(scene), history[-1])
    assert out["header"] == history[-1]["header"]
    assert [o["object_id"]["uuid"] for o in out["objects"]] == [[1] * 16, [2] * 16, [3] * 16]
    obj = out["objects"][0]
    assert obj["classification"] == history[-1]["objects"][0]["classification"]
    kin = obj["kinematics"]
    assert kin["initial_pose_with_covariance"] == history[-1]["objects"][0]["kinematics"]["pose_with_covariance"]
    paths = kin["predicted_paths"]
    assert [p["confidence"] for p in paths] == [0.75, 0.25]
    assert all(p["time_step"] == {"sec": 0, "nanosec": 100_000_000} for p in paths)
    path = paths[1]["path"]
    assert len(path) == 4 and path[0] == history[-1]["objects"][0]["kinematics"]["pose_with_covariance"]["pose"]
    assert math.isclose(path[3]["position"]["x"], scene.agents[0].states[-1].x_m + 6.0)
    assert math.isclose(autoware.yaw_of(path[3]["orientation"], "q"), 0.5)


def test_a_response_naming_an_unknown_object_is_refused():
    history = hand_made_history()
    resp = response_for(autoware.scene_from_tracked_objects(history))
    resp.agents[0].agent_id = "ff" * 16
    with pytest.raises(autoware.AutowareMessageError, match="not an object of the newest message"):
        autoware.predicted_objects(resp, history[-1])
