import pytest

from model.data.split import SplitConfig, assign_splits

FILES = {f"train/S{s}/vehicle_tracks_{i:03d}.csv.gz": f"S{s}" for s in range(4) for i in range(s * 3 + 2)}


def test_split_is_by_file_deterministic_and_stratified():
    a = assign_splits(FILES, SplitConfig())
    assert a == assign_splits(dict(reversed(list(FILES.items()))), SplitConfig())
    val = [f for f, s in a.items() if s == "val"]
    assert len(val) == 10 and {FILES[f] for f in val} == {"S0", "S1", "S2", "S3"}
    for scen in ("S0", "S1", "S2", "S3"):  # every scenario keeps training files
        assert any(a[f] == "train" for f in FILES if FILES[f] == scen)
    assert assign_splits(FILES, SplitConfig(seed=1)) != a


def test_adding_files_keeps_earlier_assignments_mostly():
    a = assign_splits(FILES, SplitConfig(min_val_files=0, val_fraction=0.25))
    more = dict(FILES) | {"train/S3/vehicle_tracks_100.csv.gz": "S3"}
    b = assign_splits(more, SplitConfig(min_val_files=0, val_fraction=0.25))
    assert sum(a[f] != b[f] for f in a) <= 1


def test_explicit_and_official_splits():
    held = ("train/S1/vehicle_tracks_000.csv.gz",)
    a = assign_splits(FILES, SplitConfig(val_files=held))
    assert [f for f, s in a.items() if s == "val"] == list(held)
    with pytest.raises(ValueError, match="not among the data files"):
        assign_splits(FILES, SplitConfig(val_files=("nope.csv",)))
    v12 = {"DR_X_train.csv": "DR_X", "DR_X_val.csv": "DR_X"}
    assert assign_splits(v12, SplitConfig()) == {"DR_X_train.csv": "train", "DR_X_val.csv": "val"}
    assert set(assign_splits(FILES, SplitConfig(val_fraction=0.0)).values()) == {"train"}
    with pytest.raises(ValueError, match="val_fraction"):
        assign_splits(FILES, SplitConfig(val_fraction=1.0))
