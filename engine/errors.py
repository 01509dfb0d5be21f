"""Error types the engine raises for bad input.

The service layer maps :class:`InputError` to a one-line CLI message with exit
status 2 and to an RFC 9457 problem with a 4xx status over HTTP.

Messages name the input and parameters in the engine's own terms (``center``,
``fs``, ``trigger``, ``time_offset_s``), never a front end's spelling (a CLI
flag, a query parameter): ``param`` carries that name, and each front end
adds its own hint from it (the CLI "(use --center X,Y)", the API the query
parameter or JSON field).
"""

from __future__ import annotations


class InputError(ValueError):
    """The caller's input (file, array or parameter) cannot be processed.

    The message names the offending input and the reason, in one line.
    ``param``, when set, is the parameter (engine name, e.g. ``"fs"``) that
    the caller should give or change.
    """

    param: str | None = None

    def __init__(self, message: str = "", *, param: str | None = None):
        super().__init__(message)
        if param is not None:
            self.param = param


class BadParameter(InputError):
    """A parameter's value does not work with this input (out of range, or
    contradicting the file); ``param`` names it."""


class MissingParameter(InputError):
    """The input does not supply something, so a parameter must give it (a
    sample rate for a file without one, say); ``param`` names it."""


class NoRotation(MissingParameter):
    """Nothing turns in the video (or too little of it can be seen): the
    rotation centre cannot be found automatically and must be given."""

    param = "center"


class SignalTooShort(InputError):
    """The signal, or the span of it where the speed is known, is too short to analyse."""


class TrackingError(RuntimeError):
    """Tracking could not produce a result (e.g. a worker died twice)."""
