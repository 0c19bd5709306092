import json

import numpy as np

from cuae_cli.main import main
from model.data.batch import SampleConfig
from model.data.cache import build_cache
from model.data.split import SplitConfig


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_viz_from_cache_with_predictions_and_from_recording(mini_root, tmp_path, capsys):
    cache = tmp_path / "c"
    build_cache(mini_root, cache, SampleConfig(stride=5), SplitConfig(val_fraction=0.0), workers=1, progress=False)
    pred = tmp_path / "pred.npz"
    np.savez(pred, xy=np.zeros((2, 4, 30, 2), np.float32), prob=np.full((2, 4), 0.25, np.float32))
    assert main(["viz", "--cache", str(cache), "--split", "train", "--index", "0", "3", "--predictions", str(pred),
                 "--out", str(tmp_path / "figs")]) == 0
    figs = _last_json(capsys)["figures"]
    assert len(figs) == 2 and all(p.endswith(".png") for p in figs)
    assert main(["viz", "--root", str(mini_root), "--file", "train/DR_Test/vehicle_tracks_000.csv", "--frame", "40",
                 "--track", "2", "--out", str(tmp_path / "one.png")]) == 0
    assert _last_json(capsys)["figures"] == [str(tmp_path / "one.png")]


def test_viz_bad_input(mini_root, tmp_path, capsys):
    assert main(["viz", "--out", str(tmp_path / "x.png")]) == 2
    assert main(["viz", "--root", str(mini_root), "--file", "train/DR_Test/vehicle_tracks_000.csv", "--frame", "5",
                 "--out", str(tmp_path / "x.png")]) == 2
    assert "no fully observed target" in capsys.readouterr().err
    assert main(["viz", "--root", str(mini_root), "--file", "nope.csv", "--frame", "5", "--out", "x.png"]) == 2
    assert main(["viz", "--cache", str(tmp_path), "--out", "x.png"]) == 2


def test_viz_with_a_bundle_draws_its_modes(mini_root, tmp_path, capsys):
    from model.trajectory.bundle import make_random_bundle

    bundle = make_random_bundle(tmp_path / "bundle", "tiny", seed=0)
    assert main(["viz", "--root", str(mini_root), "--file", "train/DR_Test/vehicle_tracks_000.csv", "--frame", "40",
                 "--track", "2", "--bundle", str(bundle), "--out", str(tmp_path / "b.png")]) == 0
    assert _last_json(capsys)["figures"] == [str(tmp_path / "b.png")]
    assert main(["viz", "--root", str(mini_root), "--file", "train/DR_Test/vehicle_tracks_000.csv", "--frame", "40",
                 "--bundle", str(tmp_path / "missing"), "--out", str(tmp_path / "c.png")]) == 2
