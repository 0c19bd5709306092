from dataclasses import replace

import numpy as np
import pytest

from model.data.batch import SampleConfig, field_specs
from model.data.interaction import read_recording, scene_at
from model.data.lanelet2 import read_map
from model.data.scene import AgentHistory, MapPolylines, build_samples
from tests.unit.data.conftest import MINI

CFG = SampleConfig()


@pytest.fixture(scope="module")
def scene():
    rec = read_recording(MINI / "train" / "DR_Test" / "vehicle_tracks_000.csv")
    return scene_at(rec, 45, CFG), read_map(MINI / "maps" / "DR_Test.osm").polylines


def test_layout_and_agent_frame(scene):
    agents, polylines = scene
    out = build_samples(agents, ["1", "2", "4"], polylines, CFG)
    for name, (shape, dtype) in field_specs(CFG).items():
        assert out[name].shape == (3, *shape) and out[name].dtype == dtype, name
    assert np.allclose(out["hist_xy"][:, -1], 0) and np.allclose(out["hist_yaw"][:, -1], 0)
    # the cruising car moves along +x at 8 m/s: history lies on the negative x axis, 0.8 m apart
    assert np.allclose(out["hist_xy"][0, :, 0], -0.8 * np.arange(9, -1, -1), atol=2e-3)
    assert np.allclose(out["speed"], [8.0, out["speed"][1], 7.0 + 0.2 * 4.4], atol=0.02)
    assert out["agent_type"].tolist() == [0, 0, 1]  # car, car, truck_bus
    assert not out["fut_mask"].any() and not out["fut_xy"].any()
    # the truck drives west: its frame is the world rotated by pi
    assert np.isclose(out["origin_yaw"][2], np.pi, atol=1e-3) or np.isclose(out["origin_yaw"][2], -np.pi, atol=1e-3)


def test_neighbours_nearest_first_with_masks(scene):
    agents, polylines = scene
    out = build_samples(agents, ["1"], polylines, replace(CFG, max_neighbours=3))
    d = np.linalg.norm(out["neigh_xy"][0, :, -1], axis=-1)
    assert out["neigh_mask"][0, :, -1].all() and np.all(np.diff(d) >= 0)
    full = build_samples(agents, ["1"], polylines, CFG)
    n_valid = full["neigh_mask"][0].any(-1).sum()
    assert n_valid == len(agents) - 1  # everyone else is within 100 m
    late = [a.track_id for a in agents].index("6")
    # the motorcycle (track 6, first frame 41) is masked in the frames before it appears
    row = next(i for i in range(n_valid) if full["neigh_type"][0, i] == 2)
    assert full["neigh_mask"][0, row].tolist() == agents[late].mask.tolist()
    assert not full["neigh_mask"][0, n_valid:].any() and not full["neigh_size"][0, n_valid:].any()


def test_rigid_motion_of_the_world_leaves_features_unchanged(scene):
    agents, polylines = scene
    theta, shift = 0.7, np.array([-350.0, 120.0])
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    moved = [replace(a, xy_m=a.xy_m @ R.T + shift, yaw_rad=a.yaw_rad + theta, vel_mps=a.vel_mps @ R.T) for a in agents]
    moved_map = MapPolylines([p @ R.T + shift for p in polylines.polylines], list(polylines.types))
    a = build_samples(agents, ["1", "2", "6"], polylines, CFG)
    b = build_samples(moved, ["1", "2", "6"], moved_map, CFG)
    for name in a:
        if name not in ("origin_xy", "origin_yaw"):
            np.testing.assert_allclose(a[name], b[name], atol=2e-3, err_msg=name)


def test_map_segments_within_radius(scene):
    agents, polylines = scene
    out = build_samples(agents, ["1"], polylines, replace(CFG, map_radius_m=20.0, max_segments=8))
    m = out["map_mask"][0]
    assert m.any(-1).sum() == 8  # capped
    dmin = np.where(m, np.linalg.norm(out["map_xy"][0], axis=-1), np.inf).min(-1)
    assert np.all(dmin <= 20.0 + 1e-4) and np.all(np.diff(dmin) >= -1e-4)
    none = build_samples(agents, ["1"], None, CFG)
    assert not none["map_mask"].any()


def _agent(tid="a", **kw):
    base = dict(track_id=tid, agent_type="car", xy_m=np.zeros((10, 2)), yaw_rad=np.zeros(10),
                vel_mps=np.zeros((10, 2)), mask=np.ones(10, bool), length_m=4.5, width_m=1.8)
    base.update(kw)
    return AgentHistory(**base)


@pytest.mark.parametrize("agents,targets,needle", [
    ([_agent()], ["b"], "target 'b' is not among the agents"),
    ([_agent(), _agent()], ["a"], "duplicate agent track_id 'a'"),
    ([_agent(xy_m=np.full((10, 2), np.nan))], ["a"], "agent 'a': xy_m has NaN"),
    ([_agent(vel_mps=np.full((10, 2), np.inf))], ["a"], "agent 'a': vel_mps has NaN or infinite"),
    ([_agent(agent_type="ufo")], ["a"], "agent 'a': unknown agent_type 'ufo'"),
    ([_agent(mask=np.r_[np.ones(9, bool), False])], ["a"], "target 'a' is not observed at t0"),
    ([_agent(xy_m=np.zeros((9, 2)))], ["a"], r"agent 'a': xy_m has shape \(9, 2\)"),
    ([_agent(length_m=0.0)], ["a"], "length_m/width_m"),
])
def test_bad_scenes_raise_value_errors_naming_the_agent(agents, targets, needle):
    with pytest.raises(ValueError, match=needle):
        build_samples(agents, targets, None, CFG)


def test_nan_in_masked_frames_is_ignored():
    xy = np.zeros((10, 2))
    xy[:3] = np.nan
    out = build_samples([_agent(xy_m=xy, mask=np.r_[np.zeros(3, bool), np.ones(7, bool)])], ["a"], None, CFG)
    assert np.isfinite(out["hist_xy"]).all() and out["hist_mask"][0].tolist() == [False] * 3 + [True] * 7
    assert not out["hist_actions"][0, :3].any()


def test_no_targets_and_empty_scenes(scene):
    agents, polylines = scene
    out = build_samples(agents, [], polylines, CFG)
    assert all(v.shape[0] == 0 for v in out.values())
    rec = read_recording(MINI / "train" / "DR_Test" / "vehicle_tracks_000.csv")
    assert scene_at(rec, 10_000, CFG) == []
    alone = build_samples([_agent()], ["a"], None, CFG)
    assert not alone["neigh_mask"].any() and alone["speed"][0] == 0.0
