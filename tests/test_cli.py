"""The `lego-min` dispatcher: every registered command imports and parses --help; unknown ones are named."""

import pytest

from lego_min import cli


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, "--help"])
    assert exit_info.value.code == 0
    assert "usage" in capsys.readouterr().out.lower()


def test_unknown_command_is_named_with_the_list(capsys):
    assert cli.main(["colect"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'colect'" in err and "collect" in err


def test_no_command_prints_usage(capsys):
    assert cli.main([]) == 0
    assert "usage: lego-min <command>" in capsys.readouterr().out


def test_bad_input_prints_the_message_without_a_traceback(tmp_path, capsys):
    assert cli.main(["eval", "--checkpoint", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lego-min eval: error:") and "run `lego-min train` first" in err
    assert "Traceback" not in err
