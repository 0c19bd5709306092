import json

from cuae_cli.main import main


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_build_then_stats(mini_root, tmp_path, capsys):
    out = tmp_path / "cache"
    rc = main(["data", "build", "--root", str(mini_root), "--out", str(out), "--stride", "5", "--workers", "1",
               "--val-fraction", "0", "--no-progress"])
    assert rc == 0
    res = _last_json(capsys)
    assert res["counts"]["total"] == 47 and res["samples_per_s"] > 0
    assert main(["data", "stats", "--cache", str(out)]) == 0
    assert _last_json(capsys)["splits"]["train"]["count"] == 47


def test_bad_flags_exit_2_with_a_message(tmp_path, capsys):
    assert main(["data", "build", "--root", str(tmp_path / "nope"), "--out", str(tmp_path / "c")]) == 2
    assert "--root" in capsys.readouterr().err
    assert main(["data", "build", "--root", str(tmp_path), "--out", str(tmp_path / "c"), "--stride", "0"]) == 2
    assert main(["data", "build", "--root", str(tmp_path), "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    assert "no INTERACTION track files" in capsys.readouterr().err
    assert main(["data", "stats", "--cache", str(tmp_path)]) == 2
    assert main(["data", "simulate", "--out", str(tmp_path / "s"), "--scenarios", "highway"]) == 2
    assert "unknown ['highway']" in capsys.readouterr().err
    assert main(["data", "simulate", "--out", str(tmp_path / "s"), "--minutes", "0"]) == 2
    assert main(["data", "simulate", "--out", str(tmp_path / "s"), "--known-truth", "--test-files", "0"]) == 2
    assert "--test-files" in capsys.readouterr().err
    assert main(["data", "simulate", "--out", str(tmp_path / "s"), "--recording-s", "-1"]) == 2
