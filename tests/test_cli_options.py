"""Options where users type them: -q/--quiet and --debug after the subcommand too;
``ptv analyze --help`` gives every option's default and unit."""

import argparse

import pytest

from ptv import _progress
from ptv.cli import build_parser, main


@pytest.fixture(autouse=True)
def _loud(monkeypatch):
    monkeypatch.setattr(_progress, "_quiet", False)


@pytest.mark.parametrize("argv", [
    ["-q", "analyze", "v.avi", "-o", "out"],
    ["analyze", "v.avi", "-q", "-o", "out"],
    ["analyze", "v.avi", "--quiet", "-o", "out"],
    ["analyze", "-q", "v.avi", "-o", "out"],
])
def test_quiet_before_or_after_the_subcommand(argv):
    args = build_parser().parse_args(argv)
    assert args.quiet is True and args.debug is False


def test_quiet_before_is_not_reset_by_the_subcommand():
    # the subcommand's parser must not write its own default over the top level's value
    args = build_parser().parse_args(["-q", "--debug", "info", "v.avi"])
    assert args.quiet is True and args.debug is True
    args = build_parser().parse_args(["info", "v.avi"])
    assert args.quiet is False and args.debug is False


@pytest.mark.parametrize("command", ["info", "analyze", "synth", "simulate"])
def test_every_subcommand_takes_the_general_options(command):
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    flags = {s for a in sub._actions for s in a.option_strings}
    assert {"-q", "--quiet", "--debug"} <= flags


def test_quiet_after_the_subcommand_silences_progress(tmp_path):
    code = main(["analyze", str(tmp_path / "missing.avi"), "--quiet", "-o", str(tmp_path / "out")])
    assert code == 2  # a missing file: bad input, not a usage error about --quiet
    assert _progress._quiet is True


def test_debug_after_the_subcommand_is_not_a_usage_error(tmp_path, capsys):
    code = main(["info", str(tmp_path / "missing.avi"), "--debug"])
    assert code == 2
    assert "unrecognized arguments" not in capsys.readouterr().err


def test_analyze_help_gives_every_default_and_unit(capsys):
    assert main(["analyze", "--help"]) == 0
    text = capsys.readouterr().out
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["analyze"]
    general = {"-h", "-q", "--debug"}
    for action in sub._actions:
        if not action.option_strings or general & set(action.option_strings):
            continue
        name = action.option_strings[-1]
        assert name in text
        assert "default" in action.help or "required" in action.help, name
        if action.type in (float, int):
            # a number's unit: in its metavar (PX, FRAMES, N) or its help (frames/s, um/px)
            metavar = " ".join(action.metavar) if isinstance(action.metavar, tuple) else (action.metavar or "")
            unit = metavar + " " + action.help
            assert any(u in unit for u in ("PX", "FRAMES", "N", "frames/s", "um/px", "um", "mm/s")), name
