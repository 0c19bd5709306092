from cuae_cli.main import SUBCOMMANDS, main


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_every_subcommand_is_listed():
    expected = {"data", "train", "fit-mixture", "calibrate", "evaluate", "viz", "serve", "predict", "demo"}
    assert expected <= set(SUBCOMMANDS)
