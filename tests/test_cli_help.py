"""`smppi-gym <command> --help`: every option has a help text, shows its default, and the
options that take presets list the shipped ones."""

import argparse

import pytest

from smppi_gym.cli import build_parser
from smppi_gym.presets import preset_names

PRESET_OPTIONS = {
    "--env-preset": "envs",
    "--methods": "agents",
    "--agents": "agents",
    "--preset": "agents",
}


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


@pytest.mark.parametrize("command", sorted(_commands()))
def test_every_option_has_help_and_shows_its_default(command):
    parser = _commands()[command]
    text = " ".join(parser.format_help().split())
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        flag = action.option_strings[0]
        assert action.help, f"{command} {flag} has no help"
        if action.default is not None and action.default is not False:
            formatter = parser._get_formatter()
            shown = " ".join(formatter._expand_help(action).split())
            assert "default" in shown, f"{command} {flag}: {shown!r} shows no default"
            assert shown in text
        kind = PRESET_OPTIONS.get(flag)
        if kind is not None:
            for name in preset_names(kind):
                assert name in action.help, f"{command} {flag} does not list {name}"


def test_defaults_read_as_argparse_writes_them():
    text = " ".join(_commands()["kart-study"].format_help().split())
    assert "(default: 2)" in text and "(default: runs/kart_study)" in text
    assert "(default: local)" in text and "where episodes run" in text
    # an option without a default (None) or a flag gets no "(default: None/False)"
    assert "(default: None)" not in text and "(default: False)" not in text
    seed = " ".join(_commands()["train-rl"].format_help().split())
    assert "(default: 0)" in seed
