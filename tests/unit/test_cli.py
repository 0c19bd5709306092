from cuae_cli.main import SUBCOMMANDS, main


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_every_subcommand_is_listed():
    expected = {"data", "train", "fit-mixture", "calibrate", "evaluate", "viz", "serve", "predict", "demo"}
    assert expected <= set(SUBCOMMANDS)


def test_train_compile_without_a_compiler_exits_2_before_touching_data(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", "")
    monkeypatch.delenv("CXX", raising=False)
    cache = tmp_path / "no-cache-here"
    assert main(["train", "--config", "tiny", "--cache", str(cache), "--out", str(tmp_path / "run"), "--compile"]) == 2
    assert "--compile" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_demo_note_on_the_faces_counts_a_partial_epoch():
    from cuae_cli.commands.demo import image_note

    note = image_note({"epochs": 0, "images_seen": 1216, "train_seconds": 48.3}, 3000, 0.0625)
    assert "48 s" in note and "1,216 training images seen, 0.41 epochs of 3000 CelebA faces" in note
    assert "2.00 epochs" in image_note({"epochs": 2, "train_seconds": 30.0}, 3000, 0.0625)  # older bundles


def test_simulate_redraws_need_the_known_truth(tmp_path, capsys):
    assert main(["data", "simulate", "--out", str(tmp_path / "sim"), "--redraws", "4"]) == 2
    assert "--redraws" in capsys.readouterr().err
    assert not (tmp_path / "sim").exists()
