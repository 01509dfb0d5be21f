"""``ordertrack`` command line.

Each subcommand lives in its own module exposing ``add_parser(subparsers)``;
the parser sets ``func``, which returns an exit status. Bad input of any kind
(:class:`engine.errors.InputError`, argparse errors) ends with a one-line
message on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from engine.errors import InputError, MissingParameter

from .common import HelpFormatter, examples

# Subcommand modules, in the order ``ordertrack --help`` lists them.
_SUBCOMMANDS = ("service.cli.demo", "service.cli.track", "service.cli.synth", "service.cli.orders", "service.cli.serve")


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kw):
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kw)

    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"ordertrack: error: {message}\n")
        raise SystemExit(2)


def version() -> str:
    """``engine.__version__``: what every result records as ``meta.engine_version``
    (pyproject.toml gives the package the same number)."""
    from engine import __version__

    return __version__


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ordertrack",
        description="Video tachometer and computed order tracking: the speed of a shaft from a phone video\n"
                    "of its screw head, and the order spectrum of a vibration signal resampled at that speed.",
        epilog=examples("ordertrack track fan.mp4 --out result.json --csv speed.csv --plot ias.png",
                        "ordertrack orders acc.wav --speed result.json --plot spectrum.png",
                        "ordertrack COMMAND --help   (the options of one command)"),
    )
    parser.add_argument("--version", action="version", version=f"ordertrack {version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND",
                                title="commands")
    for name in _SUBCOMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # subcommand not built yet
                continue
            raise
        module.add_parser(sub)
    return parser


#: An engine parameter (``InputError.param``) as the command line gives it.
FLAGS = {
    "center": "--center X,Y",
    "fs": "--fs",
    "column": "--column",
    "columns": "--column",
    "tacho_column": "--tacho-column",
    "time_column": "--time-column",
    "rpm_column": "--rpm FILE:COLUMN",
    "pulse_times": "--pulse-times FILE:COLUMN",
    "missing_teeth": "--missing-teeth",
    "trigger": "--trigger",
    "time_offset_s": "--time-offset-s",
    "window": "--window",
    "track_orders": "--tracks",
    "sensitivity": "--sensitivity",
    "detrend": "--detrend",
    "highpass_hz": "--highpass-hz",
    "freq_resolution_hz": "--freq-resolution",
    "freq_max_hz": "--freq-max",
    "fixed_hz": "--fixed-hz",
    "map": "--map",
    "waveform_orders": "--waveform",
    "waveform_bandwidth": "--waveform-bandwidth",
    "map_rpm_step": "--rpm-step",
    "track_time_step_s": "--time-step",
    "average": "--average",
}
#: An output of a job (``CannotWrite.output``) as the command line names it.
OUTPUT_FLAGS = {"result": "--out", "plot": "--plot", "overlay": "--overlay", "angle": "--angle-out",
                "csv": "--csv", "video": "OUT", "tracks_csv": "--tracks-csv",
                "speed_csv": "--speed-csv", "waveform_csv": "--waveform-csv", "waterfall": "--waterfall",
                "bode": "--bode", "polar": "--polar"}


def error_message(exc: InputError) -> str:
    """The one-line message of a bad input, with the flag to give or check."""
    flag = FLAGS.get(exc.param or "")
    if flag is None:
        return str(exc)
    return f"{exc}; give {flag}" if isinstance(exc, MissingParameter) else f"{exc} (check {flag})"


def main(argv: list[str] | None = None) -> int:
    from ..jobs import CannotWrite

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        sys.stderr.write(f"ordertrack: error: {error_message(exc)}\n")
        return 2
    except CannotWrite as exc:
        sys.stderr.write(f"ordertrack: error: {OUTPUT_FLAGS.get(exc.output, exc.output)} {exc.path}: "
                         f"cannot write ({exc.reason})\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("ordertrack: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
