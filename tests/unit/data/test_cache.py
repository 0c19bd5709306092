import json
import shutil

import numpy as np
import pytest
import torch

from model.data.batch import SampleConfig, TrajectoryBatch
from model.data.cache import build_cache, open_split
from model.data.features import future_features
from model.data.interaction import futures, read_recording, scene_at
from model.data.lanelet2 import read_map
from model.data.scene import build_samples
from model.data.split import SplitConfig

CFG = SampleConfig(stride=5)


@pytest.fixture()
def two_file_root(mini_root):
    folder = mini_root / "train" / "DR_Test"
    shutil.copy(folder / "vehicle_tracks_000.csv", folder / "vehicle_tracks_001.csv")
    return mini_root


def test_build_open_and_batch(two_file_root, tmp_path):
    manifest = build_cache(two_file_root, tmp_path / "c", CFG, SplitConfig(), workers=1, progress=False)
    assert manifest["counts"]["total"] == 94 and manifest["counts"]["files_by_split"] == {"train": 1, "val": 1}
    assert manifest["sample_config"]["stride"] == 5 and len(manifest["shards"][0]["sources"]) == 2  # + pedestrians
    assert {s["skipped_short_tracks"] for s in manifest["shards"]} == {1} and manifest["unused_files"] == []
    on_disk = json.loads((tmp_path / "c" / "manifest.json").read_text())
    assert on_disk["counts"] == manifest["counts"]
    ds = open_split(tmp_path / "c", "train")
    assert len(ds) == 47 and set(ds.scenarios) == {"DR_Test"}
    batch = ds.get_batch(np.array([5, 0, 46]))
    assert isinstance(batch, TrajectoryBatch) and batch.batch_size == 3
    assert batch.hist_xy.dtype == torch.float32 and batch.fut_mask.all() and batch.origin_xy.dtype == torch.float64
    assert batch.meta["scenario"] == ["DR_Test"] * 3 and len(batch.meta["track_id"]) == 3
    with pytest.raises(IndexError):
        ds.get_batch(np.array([47]))
    with pytest.raises(ValueError, match="no split 'test'"):
        open_split(tmp_path / "c", "test")


def test_cached_samples_equal_the_serving_path(mini_root, tmp_path):
    build_cache(mini_root, tmp_path / "c", CFG, SplitConfig(val_fraction=0.0), workers=1, progress=False)
    ds = open_split(tmp_path / "c", "train")
    arrays, meta = ds.get_arrays(np.arange(len(ds)))
    rec = read_recording(mini_root / "train" / "DR_Test" / "vehicle_tracks_000.csv")
    polylines = read_map(mini_root / "maps" / "DR_Test.osm").polylines
    j = meta["track_id"].index("2", 20)
    t0, tid = meta["frame_id"][j], meta["track_id"][j]
    served = build_samples(scene_at(rec, t0, CFG), [tid], polylines, CFG)
    for name, val in served.items():
        if not name.startswith("fut_"):
            np.testing.assert_array_equal(arrays[name][j], val[0], err_msg=name)
    k = np.flatnonzero(rec.track_ids == tid)
    fut = future_features(*futures(rec, k, t0, CFG), served["origin_xy"], served["origin_yaw"],
                          served["speed"].astype(float), served["size"][:, 0].astype(float), CFG.dt_s)
    np.testing.assert_array_equal(arrays["fut_xy"][j], fut["fut_xy"][0])


def test_incremental_rebuild(two_file_root, tmp_path):
    out = tmp_path / "c"
    build_cache(two_file_root, out, CFG, SplitConfig(), workers=1, progress=False)
    again = build_cache(two_file_root, out, CFG, SplitConfig(), workers=1, progress=False)
    assert again["build"]["rebuilt_files"] == 0 and again["counts"]["total"] == 94
    folder = two_file_root / "train" / "DR_Test"
    shutil.copy(folder / "vehicle_tracks_000.csv", folder / "vehicle_tracks_002.csv")
    added = build_cache(two_file_root, out, CFG, SplitConfig(), workers=1, progress=False)
    assert added["build"]["rebuilt_files"] == 1 and added["counts"]["total"] == 141
    (folder / "vehicle_tracks_001.csv").unlink()
    removed = build_cache(two_file_root, out, CFG, SplitConfig(), workers=1, progress=False)
    assert removed["build"]["rebuilt_files"] == 0 and removed["counts"]["total"] == 94
    assert not (out / "shards" / "DR_Test" / "vehicle_tracks_001").exists()
    changed = build_cache(two_file_root, out, SampleConfig(stride=10), SplitConfig(), workers=1, progress=False)
    assert changed["build"]["rebuilt_files"] == 2  # a new sample config rebuilds everything


def test_worker_processes_give_the_same_cache(two_file_root, tmp_path):
    a = build_cache(two_file_root, tmp_path / "a", CFG, SplitConfig(), workers=1, progress=False)
    b = build_cache(two_file_root, tmp_path / "b", CFG, SplitConfig(), workers=2, progress=False)
    assert a["counts"] == b["counts"]
    xa = open_split(tmp_path / "a", "val").get_arrays(np.arange(47))[0]
    xb = open_split(tmp_path / "b", "val").get_arrays(np.arange(47))[0]
    assert all(np.array_equal(xa[k], xb[k]) for k in xa)


def test_refusals(mini_root, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no INTERACTION track files"):
        build_cache((tmp_path / "empty").resolve(), tmp_path / "c", CFG, SplitConfig(), progress=False)
    (mini_root / "maps" / "DR_Test.osm").unlink()
    with pytest.raises(ValueError, match=r"no map for scenario\(s\) \['DR_Test'\]"):
        build_cache(mini_root, tmp_path / "c", CFG, SplitConfig(), progress=False)


def test_bad_recording_fails_the_build_naming_the_line(mini_root, tmp_path):
    path = mini_root / "train" / "DR_Test" / "vehicle_tracks_000.csv"
    lines = path.read_text().splitlines()
    lines[7] = lines[7].replace("car", "hovercraft")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"vehicle_tracks_000.csv:8: unknown agent_type 'hovercraft'"):
        build_cache(mini_root, tmp_path / "c", CFG, SplitConfig(), progress=False)


def test_manifest_field_mismatch_is_refused(mini_root, tmp_path):
    build_cache(mini_root, tmp_path / "c", CFG, SplitConfig(val_fraction=0.0), workers=1, progress=False)
    mpath = tmp_path / "c" / "manifest.json"
    m = json.loads(mpath.read_text())
    m["fields"]["hist_xy"] = [[9, 2], "float32"]
    mpath.write_text(json.dumps(m))
    with pytest.raises(ValueError, match="field 'hist_xy'.*rebuild"):
        open_split(tmp_path / "c", "train")
    m["format"] = 99
    mpath.write_text(json.dumps(m))
    with pytest.raises(ValueError, match="cache format 99"):
        open_split(tmp_path / "c", "train")


@pytest.mark.realdata
def test_real_build_of_two_recordings(interaction_root, tmp_path):
    root = tmp_path / "root"
    (root / "maps").mkdir(parents=True)
    (root / "maps" / "DR_USA_Roundabout_EP.osm").symlink_to(interaction_root / "maps" / "DR_USA_Roundabout_EP.osm")
    (root / "train" / "DR_USA_Roundabout_EP").mkdir(parents=True)
    for f in sorted((interaction_root / "train" / "DR_USA_Roundabout_EP").glob("vehicle_tracks_00[12].csv.gz")):
        (root / "train" / "DR_USA_Roundabout_EP" / f.name).symlink_to(f)
    orphan = interaction_root / "train" / "DR_DEU_Roundabout_OF" / "pedestrian_tracks_001.csv.gz"
    (root / "train" / "DR_USA_Roundabout_EP" / "pedestrian_tracks_009.csv.gz").symlink_to(orphan)
    m = build_cache(root, tmp_path / "c", SampleConfig(stride=10), SplitConfig(), workers=2, progress=False)
    assert m["unused_files"] == ["train/DR_USA_Roundabout_EP/pedestrian_tracks_009.csv.gz"]  # reported, not dropped
    assert m["counts"]["files_by_split"] == {"train": 1, "val": 1} and m["counts"]["total"] > 500
    batch = open_split(tmp_path / "c", "val").get_batch(np.arange(64))
    assert batch.map_mask.any(-1).sum(-1).min() > 0  # every real target has map segments around it
    assert float(batch.hist_xy[:, -1].abs().max()) == 0.0 and bool(batch.fut_mask.all())


def test_narrowed_batches_equal_samples_built_with_the_narrow_config(mini_root, tmp_path):
    """A cache cut with the paper's counts and radii, narrowed to a compact config, gives what the sample builder
    gives with that config directly (the serving path of a compact bundle)."""
    narrow = SampleConfig(stride=5, max_neighbours=2, neighbour_radius_m=12.0, map_radius_m=8.0, max_segments=5)
    build_cache(mini_root, tmp_path / "c", CFG, SplitConfig(val_fraction=0.0), workers=1, progress=False)
    ds = open_split(tmp_path / "c", "train", sample=narrow)
    arrays, meta = ds.get_arrays(np.arange(len(ds)))
    rec = read_recording(mini_root / "train" / "DR_Test" / "vehicle_tracks_000.csv")
    polylines = read_map(mini_root / "maps" / "DR_Test.osm").polylines
    checked = 0
    for j in range(0, len(ds), 7):
        t0, tid = meta["frame_id"][j], meta["track_id"][j]
        direct = build_samples(scene_at(rec, t0, narrow), [tid], polylines, narrow)
        for name in ("neigh_xy", "neigh_mask", "neigh_type", "neigh_size", "map_xy", "map_mask", "map_type"):
            np.testing.assert_allclose(arrays[name][j], direct[name][0], atol=1e-5, err_msg=f"{name} sample {j}")
        checked += int(direct["neigh_mask"].any() or direct["map_mask"].any())
    assert checked > 0
    full, _ = open_split(tmp_path / "c", "train").get_arrays(np.arange(len(ds)))
    assert full["map_mask"].any(-1).sum() > arrays["map_mask"].any(-1).sum()  # the narrowing removed something


def test_narrowing_refuses_a_wider_config(mini_root, tmp_path):
    build_cache(mini_root, tmp_path / "c", CFG, SplitConfig(val_fraction=0.0), workers=1, progress=False)
    with pytest.raises(ValueError, match="max_segments"):
        open_split(tmp_path / "c", "train", sample=SampleConfig(stride=5, max_segments=256))
    with pytest.raises(ValueError, match="future_frames"):
        open_split(tmp_path / "c", "train", sample=SampleConfig(stride=5, future_frames=20))
