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


def test_a_bug_in_training_keeps_its_traceback_and_bad_input_stays_one_line(tmp_path, monkeypatch, capsys):
    """Issue 41 §7: `lego-min train` caught every ValueError, so a bug in training printed one line and lost its
    traceback, even under LEGO_DEBUG. It goes through cli.main's boundary now, as every command does."""
    import lego_min.policy.cli as policy_cli

    def buggy(config):
        raise ValueError("operands could not be broadcast together")  # numpy's words: ours to fix

    monkeypatch.setattr(policy_cli, "train", buggy)
    with pytest.raises(ValueError, match="broadcast"):
        cli.main(["train", "--features", str(tmp_path), "--out", str(tmp_path / "out")])
    monkeypatch.undo()
    assert cli.main(["train", "--features", str(tmp_path), "--out", str(tmp_path / "out")]) == 2  # no cache there
    err = capsys.readouterr().err
    assert err.startswith("lego-min train: error:") and "lego-min features" in err and "Traceback" not in err
