"""The `faithpilot` command's usage: every group of commands answers --help with its own subcommands."""

import argparse
import importlib

import pytest

from faithpilot.cli import COMMANDS, main


@pytest.mark.parametrize("group", ["bench", "devices"])
def test_group_help_lists_its_own_subcommands_and_exits_0(group, capsys):
    assert main([group, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: faithpilot {group} SUBCOMMAND")
    expected = [" ".join(words) for words in COMMANDS if words[0] == group]
    assert expected and all(name in out for name in expected)
    assert "check-config" not in out and "replay" not in out  # not the top-level list


def test_a_group_without_subcommand_or_with_an_unknown_one_is_a_usage_error(capsys):
    assert main(["bench"]) == 2
    assert "usage: faithpilot bench SUBCOMMAND" in capsys.readouterr().err
    assert main(["bench", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'bench nope'" in err and "bench decode" in err


def test_top_level_help_still_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(" ".join(words) in out for words in COMMANDS)
    assert main([]) == 2


@pytest.mark.parametrize("words", list(COMMANDS), ids=" ".join)
def test_every_option_has_help_text(words):
    module_name, text = COMMANDS[words]
    parser = argparse.ArgumentParser(prog="faithpilot " + " ".join(words), description=text)
    importlib.import_module(module_name).add_arguments(parser)
    bare = [action.option_strings or [action.dest] for action in parser._actions if not action.help]
    assert not bare, f"{' '.join(words)}: options without help text: {bare}"
