"""Rows 1-2 of "the first hour of a plant engineer": ``--help`` of every command explains it,
``--version`` prints the version."""

from __future__ import annotations

import argparse
import re

import pytest

from service.cli.main import build_parser

from .conftest import cli

COMMANDS = ("track", "orders", "synth", "serve", "demo")


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_command_is_covered():
    assert set(_subparsers()) == set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_is_explained_with_its_default(command):
    sub = _subparsers()[command]
    assert sub.description and len(sub.description) > 80, "a description of what the command does"
    assert sub.epilog and re.search(rf"^  ordertrack {command} ", sub.epilog, re.M), "an example command line"
    fmt = sub._get_formatter()
    for action in sub._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        name = action.option_strings[-1]
        assert action.help and len(action.help) > 12, f"{command} {name}: no help"
        text = fmt._expand_help(action) if action.help else ""
        takes_value = action.nargs != 0
        if takes_value:
            assert re.search(r"default|required", text), f"{command} {name}: no default in {text!r}"


#: what the help of these track options must say (their unit or range)
TRACK_UNITS = {
    "--center": "pixels", "--size": "pixels", "--stages": "1 outer hexagon", "--profile": "paper",
    "--seed": "same seed", "--lowpass-order": "taps", "--lowpass-cutoff": "fs/2", "--threshold": "adaptive",
    "--sensitivity": "0..1", "--method": "hexagonal", "--workers": "processes", "--readout-s": "seconds",
    "--units": "rpm", "--csv": "rev_per_s", "--out": "stdout",
}


def _entries(help_text: str) -> dict[str, str]:
    """Option -> its help text (joined lines), from ``--help`` output."""
    out, current = {}, None
    for line in help_text.splitlines():
        m = re.match(r"^  (--[a-z][a-z0-9-]*)(?: \S+)?(?:\s{2,}(.*))?$", line)
        if m:
            current = m.group(1)
            out[current] = m.group(2) or ""
        elif current and line.startswith("    ") and line.strip():
            out[current] += " " + line.strip()
        else:
            current = None
    return out


def test_track_help():
    r = cli("track", "--help")
    assert r.returncode == 0 and r.stderr == ""
    out = r.stdout
    assert "instantaneous angular speed" in out and "examples:" in out
    assert "ordertrack track fan.mp4 --out result.json" in out
    entries = _entries(out)
    for flag, needle in TRACK_UNITS.items():
        assert needle in entries[flag], (flag, needle, entries[flag])
    for flag, default in (("--stages", "3"), ("--profile", "fast"), ("--seed", "0"), ("--lowpass-order", "50"),
                          ("--lowpass-cutoff", "0.1"), ("--threshold", "auto"), ("--sensitivity", "0.7"),
                          ("--method", "auto"), ("--readout-s", "0.0"), ("--units", "rpm")):
        assert f"(default: {default})" in entries[flag], (flag, entries[flag])
    for flag in ("--workers", "--center", "--size", "--out", "--csv", "--plot", "--overlay"):
        assert "default: " in entries[flag], (flag, entries[flag])


@pytest.mark.parametrize("command", [c for c in COMMANDS if c != "track"])
def test_other_commands_help(command):
    r = cli(command, "--help")
    assert r.returncode == 0 and r.stderr == ""
    assert f"usage: ordertrack {command}" in r.stdout and "example" in r.stdout
    assert "(default: " in r.stdout


def test_top_level_help_lists_the_commands():
    r = cli("--help")
    assert r.returncode == 0
    for command in COMMANDS:
        assert re.search(rf"^    {command}\s+\S", r.stdout, re.M), command
    assert "--version" in r.stdout


def test_version():
    from importlib import metadata

    import engine

    r = cli("--version")
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"ordertrack {engine.__version__}\n"
    try:
        assert metadata.version("ordertrack") == engine.__version__  # the installed package says the same
    except metadata.PackageNotFoundError:  # pragma: no cover - run from a checkout without install
        pass
