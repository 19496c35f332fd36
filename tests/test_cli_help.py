"""`vmr COMMAND --help` for every (sub)command: each option's default shown once, never a "(default: None)"."""

import argparse
import re

import pytest

from vmr.cli import build_parser, main


def _parsers(parser, path=("vmr",)):
    """(command path, parser) of the command line and every subcommand under it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def _option_helps(parser):
    """(option, its help as --help prints it, the action) of each option with a help."""
    fmt = parser._get_formatter()
    for action in parser._actions:
        if action.option_strings and action.help not in (None, argparse.SUPPRESS):
            yield action.option_strings[-1], " ".join(fmt._expand_help(action).split()), action


def test_every_option_states_its_default_at_most_once():
    checked = 0
    for path, parser in _parsers(build_parser()):
        for option, text, action in _option_helps(parser):
            where = f"{' '.join(path)} {option}: {text!r}"
            assert len(re.findall("default", text, re.IGNORECASE)) <= 1, where
            assert "(default: None)" not in text, where
            if action.default not in (None, argparse.SUPPRESS) and not isinstance(action, argparse._HelpAction):
                assert "default" in text.lower(), where  # a real default is shown
            checked += 1
    assert checked > 100  # every subcommand was walked, not just the top level


def test_train_help_shows_the_training_defaults_once(capsys):
    from vmr.model.train import TrainConfig

    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert exc.value.code == 0
    cfg = TrainConfig()
    for flag, field in (("--stage1-steps", "stage1_steps"), ("--lr", "lr"), ("--renderer", "renderer")):
        text = out.split(flag + " ", 2)[-1]  # the help follows the second mention (the first is the usage); the
        # space keeps --lr from matching --lr-steps
        assert text.split("--", 1)[0].count("default") == 1, (flag, text[:120])
        assert f"(default {getattr(cfg, field)!r})" in text.split("--", 1)[0]
    assert "(default: None)" not in out
