"""`cuae train | fit-mixture | evaluate` on an image config, through the real CLI dispatcher (digits set)."""

from __future__ import annotations

import json

import pytest

from cuae_cli.main import main
from model.image.bundle import load_image_bundle


def last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
def test_train_fit_evaluate(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    args = [
        "train",
        "--config",
        "image_digits_cuae",
        "--out",
        str(out),
        "--epochs",
        "1",
        "--max-samples",
        "64",
        "--batch-size",
        "32",
        "--seed",
        "1",
    ]
    assert main(args) == 0
    summary = last_json(capsys)
    assert summary["domain"] == "image" and summary["epochs"] == 1 and summary["mixtures"]
    bundle = out / "bundle"
    assert load_image_bundle(bundle).info["methods"] == ["prior", "xp", "cxp"]
    assert main(["fit-mixture", "--bundle", str(bundle), "--max-samples", "64", "--max-iter", "5",
                 "--encodings", "means"]) == 0
    assert last_json(capsys)["train_images"] == 64
    assert load_image_bundle(bundle).expost_cfg.encodings == "means"
    import model.image.fid as fid_mod

    monkeypatch.setattr(fid_mod, "InceptionFeatures", lambda *a, **k: fid_mod.RandomFeatures(dim=8))
    assert main(["evaluate", "--bundle", str(bundle), "--fid-images", "12", "--methods", "prior,cxp"]) == 0
    result = last_json(capsys)
    assert result["n_images"] == 12 and set(result["sampling"]) == {"prior", "cxp"}
    assert result["fid_recon"] >= 0 and (bundle / "eval_valid.json").is_file()


def test_bad_config_and_bundle(tmp_path, capsys):
    assert main(["train", "--config", "celeba_nope", "--out", str(tmp_path)]) == 2
    assert "unknown image config" in capsys.readouterr().err
    assert main(["train", "--config", "celeba_cvae", "--data", str(tmp_path / "missing")]) == 2
    assert "--data" in capsys.readouterr().err
