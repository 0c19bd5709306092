"""End to end on simulated scenes: simulate -> cache -> `cuae train` -> `cuae fit-mixture` -> `cuae evaluate`."""

from __future__ import annotations

import json

import pytest
import torch

from cuae_cli.main import main


@pytest.fixture(scope="module")
def sim_cache(tmp_path_factory):
    from model.data.batch import SampleConfig
    from model.data.cache import build_cache
    from model.data.simulate import simulate
    from model.data.split import SplitConfig

    root = tmp_path_factory.mktemp("sim")
    simulate(root / "data", minutes=0.5, seed=0, recording_s=15)
    build_cache(root / "data", root / "cache", SampleConfig(stride=4), SplitConfig(min_val_files=2), workers=1,
                progress=False)
    return root


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.integration
def test_train_fit_evaluate_on_simulated_scenes(sim_cache, capsys):
    threads = torch.get_num_threads()
    cache, runs = sim_cache / "cache", sim_cache / "runs"
    try:
        assert main(["train", "--config", "tiny", "--cache", str(cache), "--out", str(runs / "tiny"),
                     "--epochs", "1", "--max-samples", "256", "--no-progress"]) == 0
        summary = _last_json(capsys)
        assert summary["epochs"] == 1 and summary["train_samples"] == 256

        assert main(["train", "--config", "tiny", "--cache", str(cache), "--out", str(runs / "warm"), "--epochs",
                     "1", "--max-samples", "64", "--no-progress", "--init-from", str(runs / "tiny" / "bundle")]) == 0
        assert _last_json(capsys)["epochs"] == 1
        assert main(["train", "--config", "tiny_cvae", "--cache", str(cache), "--out", str(runs / "cold"),
                     "--epochs", "1", "--no-progress", "--init-from", str(runs / "tiny" / "bundle")]) == 2
        assert "another architecture" in capsys.readouterr().err
        assert main(["train", "--config", "tiny", "--cache", str(cache), "--out", str(runs / "cold"),
                     "--epochs", "1", "--no-progress", "--init-from", str(runs / "missing")]) == 2
        assert "--init-from" in capsys.readouterr().err

        assert main(["train", "--config", "tiny_cxp", "--cache", str(cache), "--out", str(runs / "cxp"),
                     "--epochs", "1", "--max-samples", "128", "--no-progress", "--no-fit-mixture"]) == 0
        _last_json(capsys)
        assert main(["fit-mixture", "--bundle", str(runs / "cxp" / "bundle"), "--cache", str(cache),
                     "--max-samples", "64", "--max-iter", "10", "--no-progress"]) == 0
        fit = _last_json(capsys)
        assert fit["components"] == 4 and fit["pairs"] == 64 * 17 and len(fit["loglik_history"]) >= 1

        assert main(["calibrate", "--bundle", str(runs / "tiny" / "bundle"), "--cache", str(cache), "--split",
                     "train", "--samples", "64"]) == 0
        cal = _last_json(capsys)
        assert cal["samples"] == 64 and cal["temperature"] > 0 and cal["winner_nll_after"] <= cal["winner_nll_before"]
        config = json.loads((runs / "tiny" / "bundle" / "config.json").read_text())
        assert config["inference"]["weight_temperature"] == cal["temperature"]

        for bundle in (runs / "tiny" / "bundle", runs / "cxp" / "bundle"):
            assert main(["evaluate", "--bundle", str(bundle), "--cache", str(cache), "--max-samples", "64",
                         "--no-progress"]) == 0
            res = _last_json(capsys)
            assert res["count"] == 64 and set(res["per_scenario"]) <= {"Sim_Intersection", "Sim_Roundabout",
                                                                        "Sim_Merge"}
            for key in ("minADE", "minFDE", "miss", "nll_mix_3s", "nll_win_1s", "ece"):
                assert key in res["overall"]
        assert main(["evaluate", "--baseline", "constant_velocity", "--cache", str(cache), "--max-samples", "64",
                     "--no-progress"]) == 0
        assert _last_json(capsys)["model"]["name"] == "constant_velocity"
    finally:
        torch.set_num_threads(threads)


@pytest.mark.integration
def test_bad_input_exits_with_code_2(tmp_path, capsys):
    assert main(["train", "--config", "no_such_variant", "--cache", str(tmp_path)]) == 2
    assert "unknown trajectory config" in capsys.readouterr().err
    assert main(["train", "--config", "tiny", "--cache", str(tmp_path)]) == 2
    assert "not a sample cache" in capsys.readouterr().err
    assert main(["evaluate", "--bundle", str(tmp_path), "--cache", str(tmp_path)]) == 2
    assert "manifest.json missing" in capsys.readouterr().err
    assert main(["train", "--config", "tiny", "--epochs", "0", "--cache", str(tmp_path)]) == 2


@pytest.mark.integration
def test_the_cli_narrows_a_cache_to_the_model_sample_config(sim_cache):
    """A model built for fewer neighbours / segments (the `_compact` configs) reads them narrowed, as in training;
    a model that wants more than the cache holds reads it as stored."""
    import dataclasses

    from cuae_cli.commands.model_flags import open_split

    cache = sim_cache / "cache"
    stored = open_split(cache, "train")
    narrow = dataclasses.replace(stored.cfg, max_neighbours=4, neighbour_radius_m=30.0, max_segments=6)
    batch = open_split(cache, "train", narrow).get_batch([0, 1])
    assert batch.neigh_xy.shape[1] == 4 and batch.map_xy.shape[1] == 6
    wide = dataclasses.replace(stored.cfg, max_neighbours=stored.cfg.max_neighbours + 1)
    assert open_split(cache, "train", wide).get_batch([0]).neigh_xy.shape[1] == stored.cfg.max_neighbours


@pytest.mark.integration
def test_calibrate_refuses_bad_input_with_code_2(sim_cache, tmp_path, capsys):
    from model.trajectory.bundle import make_random_bundle

    cache = sim_cache / "cache"
    raw = make_random_bundle(tmp_path / "raw", "tiny_cvae")
    assert main(["calibrate", "--bundle", str(raw), "--cache", str(cache), "--split", "train"]) == 2
    assert "uniform weights" in capsys.readouterr().err
    assert main(["calibrate", "--bundle", str(raw), "--cache", str(cache), "--split", "train", "--samples", "0"]) == 2
    assert "--samples" in capsys.readouterr().err
    assert main(["calibrate", "--bundle", str(raw), "--cache", str(cache), "--split", "train", "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err
    for bad in ("-0.5", "nan"):
        assert main(["calibrate", "--bundle", str(raw), "--cache", str(cache), "--split", "train",
                     "--merge-radius-m", bad]) == 2
        assert "--merge-radius-m" in capsys.readouterr().err
        assert main(["calibrate", "--bundle", str(raw), "--cache", str(cache), "--split", "train",
                     "--sigma-spread", bad]) == 2
        assert "--sigma-spread" in capsys.readouterr().err
    assert main(["calibrate", "--bundle", str(tmp_path), "--cache", str(cache), "--split", "train"]) == 2
    assert "manifest.json missing" in capsys.readouterr().err
