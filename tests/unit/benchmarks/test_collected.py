"""benchmarks.collected: --bundles items, and the per-bundle collection cache (one prediction pass, then reads)."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
import torch

from benchmarks import collected
from benchmarks.collected import cached_collection, parse_bundles
from benchmarks.mode_merge import gather_modes
from model.trajectory.bundle import load_bundle, make_random_bundle, save_bundle
from tests.unit.trajectory.conftest import SyntheticSplit


def test_bundles_are_label_equals_a_bundle_directory(tmp_path, capsys):
    (tmp_path / "config.json").write_text("{}")
    assert parse_bundles([f"a={tmp_path}"], "calibration_fit") == {"a": tmp_path}
    best = tmp_path / "job" / "checkpoints" / "best"
    best.mkdir(parents=True)
    (best / "config.json").write_text("{}")
    # a job directory: the model table1_report scores
    assert parse_bundles([f"j={tmp_path / 'job'}"], "calibration_fit") == {"j": best}
    for bad in (str(tmp_path), f"={tmp_path}", f"a={tmp_path / 'missing'}"):
        with pytest.raises(SystemExit) as exc:
            parse_bundles([bad], "mode_merge")
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.startswith("mode_merge: --bundles")


@pytest.fixture()
def split(monkeypatch):
    ds = SyntheticSplit(12, seed=5)
    monkeypatch.setattr(collected, "open_split", lambda cache, name, sample: ds)
    return ds


def test_one_prediction_pass_then_the_cache_serves_it_and_fewer(tmp_path, split):
    torch.set_num_threads(1)
    bundle = make_random_bundle(tmp_path / "b", "tiny")
    args = argparse.Namespace(work=str(tmp_path / "work"), cache="unused")
    calls = []

    def gather(predictor, ds, n):
        calls.append(n)
        return gather_modes(predictor, ds, n)

    first = cached_collection(bundle, "val", 10**9, args, gather)
    again = cached_collection(bundle, "val", 10**9, args, gather)
    fewer = cached_collection(bundle, "val", 5, args, gather)
    assert calls == [10**9] and len(first["prob"]) == len(split)  # the second and third calls read the cache
    assert set(again) == set(first) and all(np.array_equal(again[k], first[k]) for k in first)
    assert all(np.array_equal(fewer[k], first[k][:5]) for k in first)
    other = cached_collection(bundle, "selection", 3, args, gather)  # its own file per split
    assert calls == [10**9, 3] and len(other["prob"]) == 3
    make_random_bundle(bundle, "tiny", seed=1)  # retrained at the same path: collected again
    cached_collection(bundle, "val", 10**9, args, gather)
    assert calls == [10**9, 3, 10**9]


def test_a_tempered_or_merged_bundle_is_refused(tmp_path, split):
    predictor = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))
    args = argparse.Namespace(work=str(tmp_path / "work"), cache="unused")
    cfg = predictor.model.cfg
    for change in ({"weight_temperature": 2.0}, {"merge_radius_m": 0.5}):
        changed = cfg.replace(inference=dataclasses.replace(cfg.inference, **change))
        path = save_bundle(tmp_path / f"changed_{next(iter(change))}", predictor.model, changed)
        with pytest.raises(ValueError, match="tempered or merged already"):
            cached_collection(path, "val", 10, args, gather_modes)


def test_the_benchmarks_refuse_a_tempered_bundle_with_exit_2_and_one_line(tmp_path, split, monkeypatch, capsys):
    from benchmarks import mode_merge

    predictor = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))
    cfg = predictor.model.cfg
    tempered = save_bundle(tmp_path / "tempered", predictor.model,
                           cfg.replace(inference=dataclasses.replace(cfg.inference, weight_temperature=2.0)))
    monkeypatch.setattr(collected, "standing", lambda name, cache: np.zeros(len(split), dtype=bool))
    with pytest.raises(SystemExit) as exc:
        mode_merge.main(["--bundles", f"t={tempered}", "--work", str(tmp_path / "work"), "--name", "unused"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and err[0].startswith("mode_merge: --bundles t: "), err
    assert "tempered or merged already" in err[0]
