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
