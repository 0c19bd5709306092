import numpy as np
import pytest

from model.data.batch import SampleConfig
from model.data.cache import build_cache, open_split
from model.data.interaction import read_recording
from model.data.lanelet2 import read_map
from model.data.simulate import simulate
from model.data.split import SplitConfig


@pytest.mark.slow
def test_simulated_root_reads_like_interaction_and_is_seeded(tmp_path):
    kw = dict(minutes=0.5, seed=3, scenarios=("roundabout", "merge"), recording_s=15.0, warmup_s=8.0)
    summary = simulate(tmp_path / "a", **kw)
    assert summary["scenarios"]["merge"]["files"] == 2 and summary["scenarios"]["roundabout"]["tracks"] > 5
    again = simulate(tmp_path / "b", **kw)
    assert again["scenarios"] == summary["scenarios"]
    rel = "train/Sim_Merge/vehicle_tracks_000.csv"
    assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
    for name in ("Sim_Roundabout", "Sim_Merge"):
        m = read_map(tmp_path / "a" / "maps" / f"{name}.osm")
        assert len(m.lanelets) > 3 and 100.0 < m.extent[0] < 1500.0
        for f in sorted((tmp_path / "a" / "train" / name).glob("*.csv")):
            rec = read_recording(f)
            xy = rec.xy[rec.present]
            xmin, ymin, xmax, ymax = m.extent
            assert np.all((xy[:, 0] > xmin - 3) & (xy[:, 0] < xmax + 3) & (xy[:, 1] > ymin - 3) & (xy[:, 1] < ymax + 3))
    manifest = build_cache(tmp_path / "a", tmp_path / "c", SampleConfig(stride=2), SplitConfig(min_val_files=1),
                           workers=1, progress=False)
    assert manifest["counts"]["total"] > 500
    batch = open_split(tmp_path / "c", "train").get_batch(np.arange(32))
    assert bool(batch.map_mask.any(-1).any(-1).all()) and bool(batch.fut_mask.all())


def test_route_draws_match_the_stated_probabilities():
    from model.data.simulate import draw_route

    routes = {"left": {"p": 0.3}, "right": {"p": 0.2}, "straight": {"p": 0.5}}
    rng = np.random.default_rng(12)
    n = 20_000
    draws = [draw_route(routes, rng) for _ in range(n)]
    for label, info in routes.items():
        share = draws.count(label) / n
        sigma = np.sqrt(info["p"] * (1 - info["p"]) / n)
        assert abs(share - info["p"]) < 4 * sigma, (label, share)
    again = [draw_route(routes, np.random.default_rng(12)) for _ in range(3)]
    assert again == [draws[0]] * 3  # a fresh generator with the same seed draws the same first route


def _traffic(scenario: str, seed: int):
    from model.data.simulate import SCENARIOS, _make_road, _Traffic

    env, road = _make_road(SCENARIOS[scenario], seed)
    return env, _Traffic(road, SCENARIOS[scenario], scenario, np.random.default_rng(seed))


@pytest.mark.slow
def test_route_table_labels_turns_geometrically_and_sidecar_records_every_car(tmp_path):
    import json

    from model.data.simulate import ROUTE_PROBS

    for scenario in ("intersection", "roundabout"):
        env, traffic = _traffic(scenario, 0)
        for k, routes in enumerate(traffic.table):
            assert {r: i["p"] for r, i in routes.items()} == ROUTE_PROBS[scenario][k]
            assert len({i["dest"] for i in routes.values()}) == 3  # three different exits
        env.close()
    simulate(tmp_path, minutes=0.5, seed=2, scenarios=("intersection",), recording_s=30.0, warmup_s=5.0)
    doc = json.loads((tmp_path / "train/Sim_Intersection/vehicle_tracks_000_routes.json").read_text())
    rec = read_recording(tmp_path / "train/Sim_Intersection/vehicle_tracks_000.csv")
    assert set(doc["cars"]) == set(rec.track_ids.tolist())
    for car in doc["cars"].values():
        assert car["route"] in car["probabilities"] and abs(sum(car["probabilities"].values()) - 1) < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["intersection", "merge"])
def test_fork_along_the_observed_route_reproduces_the_recorded_future(scenario):
    from model.data.simulate import _state, fork_rollout

    env, traffic = _traffic(scenario, 5)
    for _ in range(150):
        traffic.frame()
    car = max(traffic.road.vehicles, key=lambda v: len(traffic.possible_routes(v)))
    observed = traffic.route_of[car]
    kept = fork_rollout(traffic, car, None, 30)
    replanned = fork_rollout(traffic, car, observed, 30)
    others = {r: fork_rollout(traffic, car, r, 30) for r in traffic.possible_routes(car) if r != observed}
    recorded = np.empty((30, 5))
    for f in range(30):
        traffic.frame(keep=car)
        recorded[f] = _state(car)
    env.close()
    np.testing.assert_array_equal(kept, recorded)
    np.testing.assert_array_equal(replanned, recorded)
    assert traffic.route_of[car] == observed  # the forks left the live scene alone
    for fut in others.values():
        assert fut.shape == (30, 5) and np.isfinite(fut).all()


@pytest.mark.slow
def test_known_truth_root_gives_cache_samples_their_alternatives(tmp_path):
    import json

    summary = simulate(tmp_path / "d", minutes=0.5, seed=4, scenarios=("intersection",), recording_s=15.0,
                       warmup_s=5.0, known_truth=True, test_files=1, stride=10)
    info = summary["scenarios"]["intersection"]
    assert info["forked_samples"] > 0 and info["test_files"] == ["train/Sim_Intersection/vehicle_tracks_001.csv"]
    manifest = build_cache(tmp_path / "d", tmp_path / "c", SampleConfig(stride=10),
                           SplitConfig(val_files=tuple(info["test_files"])), workers=1, progress=False)
    val = next(s for s in manifest["shards"] if s["split"] == "val")
    assert val["alternatives"] == val["count"] > 0  # every test sample is forked
    assert any("_alternatives.npz" in src for src in val["sources"])  # a changed sidecar rebuilds the shard
    ds = open_split(tmp_path / "c", "val")
    idx = ds.alternatives_indices()
    alt, batch = ds.get_alternatives(idx), ds.get_batch(idx)
    assert (alt["alt_observed"].sum(1) == 1).all()
    np.testing.assert_allclose(alt["alt_xy"][alt["alt_observed"]], batch.fut_xy.numpy(), atol=2e-3)  # CSV: 1 mm
    np.testing.assert_allclose(alt["alt_prob"].sum(1), 1.0, atol=1e-6)
    doc = json.loads((tmp_path / "d/train/Sim_Intersection/vehicle_tracks_001_routes.json").read_text())
    for k in range(len(idx)):
        car = doc["cars"][batch.meta["track_id"][k]]
        assert alt["alt_route"][k][alt["alt_observed"][k]][0] == car["route"]
    with pytest.raises(ValueError, match="no known-truth alternatives"):
        open_split(tmp_path / "c", "train").get_alternatives(np.arange(2))


def test_a_car_stopped_longer_than_the_teleport_time_leaves_and_a_moving_one_stays():
    """SUMO-style time-to-teleport: a deadlocked junction must not freeze the recordings (it did at 4 minutes)."""
    from model.data.simulate import STUCK_S

    env, traffic = _traffic("intersection", 3)
    try:
        while len(traffic.road.vehicles) < 2:
            traffic.frame()
        stuck, moving = traffic.road.vehicles[:2]
        stuck.speed, stuck.target_speed = 0.0, 0.0
        traffic.stopped_s[stuck] = STUCK_S  # stopped this long already: one more stopped frame is over the limit
        traffic.stopped_s[moving] = STUCK_S
        moving.speed = 8.0
        tid = traffic.ids[stuck]
        traffic.frame()
        assert not any(v is stuck for v in traffic.road.vehicles)
        assert tid not in traffic.ids.values() and stuck not in traffic.stopped_s
        assert any(v is moving for v in traffic.road.vehicles) and traffic.stopped_s[moving] == 0.0
    finally:
        env.close()


@pytest.mark.slow
def test_redrawn_hidden_behaviour_is_seeded_within_its_priors_and_keeps_what_a_recording_shows():
    import copy

    from model.data.simulate import TARGET_SPEED_FACTOR, fork_rollout, redraw_hidden

    env, traffic = _traffic("intersection", 5)
    for _ in range(150):
        traffic.frame()
    car = max(traffic.road.vehicles, key=lambda v: v.speed)
    twin = copy.deepcopy(car)
    rng = np.random.default_rng(0)
    for _ in range(20):
        redraw_hidden(twin, rng)
        assert TARGET_SPEED_FACTOR[0] <= twin.target_speed / car.spawn_speed_mps <= TARGET_SPEED_FACTOR[1]
        assert twin.DELTA_RANGE[0] <= twin.DELTA <= twin.DELTA_RANGE[1]
    np.testing.assert_array_equal(twin.position, car.position)
    assert twin.speed == car.speed and twin.route == car.route
    first = fork_rollout(traffic, car, None, 30, np.random.default_rng(7))
    again = fork_rollout(traffic, car, None, 30, np.random.default_rng(7))
    kept = fork_rollout(traffic, car, None, 30)
    others = [fork_rollout(traffic, car, None, 30, np.random.default_rng(s)) for s in (8, 9, 10)]
    env.close()
    np.testing.assert_array_equal(first, again)
    assert max(np.abs(o - kept).max() for o in [first, *others]) > 1e-3  # the hidden behaviour moves the future
    only_delta = copy.deepcopy(car)
    redraw_hidden(only_delta, np.random.default_rng(1), which=("delta",))
    assert only_delta.target_speed == car.target_speed and only_delta.DELTA != car.DELTA
    only_speed = copy.deepcopy(car)
    redraw_hidden(only_speed, np.random.default_rng(1), which=("target_speed",))
    assert only_speed.DELTA == car.DELTA and only_speed.target_speed != car.target_speed
    with pytest.raises(ValueError, match="which"):
        redraw_hidden(only_speed, rng, which=("colour",))


@pytest.mark.slow
def test_redraws_leave_the_alternatives_alone_and_cover_every_forked_route():
    from model.data.simulate import forked_test_recording

    kw = dict(minutes=0.25, seed=4, recording_s=7.5, stride=10, warmup_s=5.0)
    plain = forked_test_recording("intersection", 0, **kw)
    redrawn = forked_test_recording("intersection", 0, redraws=2, **kw)
    assert len(plain) == len(redrawn) > 0
    for a, b in zip(plain, redrawn, strict=True):
        assert (a["track_id"], a["t"], a["routes"]) == (b["track_id"], b["t"], b["routes"])
        for r in a["routes"]:
            np.testing.assert_array_equal(a["futures"][r], b["futures"][r])
        assert list(b["redrawn"]) == [b["observed"], *b["forked"]] and "redrawn" not in a
        assert all(x.shape == (2, 30, 5) and np.isfinite(x).all() for x in b["redrawn"].values())
        assert b["hidden"]["speed_mps"] >= 0.0 and b["hidden"]["target_speed_mps"] >= 0.0 and "hidden" not in a


def test_redrawn_rollouts_go_through_the_sidecar_into_the_cache(tmp_path):
    from model.data.cache import ALT_REDRAWN, attach_alternatives
    from model.data.simulate import SimulationRun, _write_alternatives

    F, N = 30, 3
    rng = np.random.default_rng(0)
    fut = {r: rng.normal(size=(F, 5)) for r in ("left", "right", "straight")}
    redrawn = {r: rng.normal(size=(N, F, 5)) for r in ("straight", "left")}
    alt = {"track_id": 7, "t": 19, "observed": "straight", "routes": ["left", "right", "straight"],
           "forked": ["left"], "stated": [0.3, 0.2, 0.5], "prob": [0.3, 0.2, 0.5], "futures": fut,
           "redrawn": redrawn}
    run = SimulationRun(rows=[], cars={}, alternatives=[alt], stated=[])
    (path,) = _write_alternatives(run, tmp_path, recording_frames=300, future_frames=F)
    with np.load(path) as z:
        assert z["redrawn_xy"].shape == (1, 3, N, F, 2)
        np.testing.assert_array_equal(z["redrawn_xy"][0, 0], redrawn["left"][..., :2])
        np.testing.assert_array_equal(z["redrawn_xy"][0, 1], redrawn["straight"][..., :2])  # not forked: observed's
    meta = {"track_id": np.asarray(["7", "8"]), "frame_id": np.asarray([20, 20])}
    out = attach_alternatives(path, meta, np.zeros((2, 2)), np.zeros(2), F)
    assert out[ALT_REDRAWN].shape == (2, 3, N, F, 2) and out[ALT_REDRAWN].dtype == np.float32
    np.testing.assert_allclose(out[ALT_REDRAWN][0, 2], redrawn["straight"][..., :2], atol=1e-5)  # yaw 0: same frame
    assert not out[ALT_REDRAWN][1].any()  # a sample without alternatives gets none
    with pytest.raises(ValueError, match="same number of redraws"):
        _write_alternatives(SimulationRun([], {}, [alt, {**alt, "redrawn": {"straight": redrawn["straight"][:1],
                                                                             "left": redrawn["left"][:1]}}], []),
                            tmp_path, recording_frames=300, future_frames=F)
