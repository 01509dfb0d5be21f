"""Error types the engine raises for bad input.

The service layer maps :class:`InputError` to a one-line CLI message with exit
status 2 and to an RFC 9457 problem with a 4xx status over HTTP.
"""


class InputError(ValueError):
    """The caller's input (file, array or parameter) cannot be processed.

    The message names the offending input and the reason, in one line.
    """


class TrackingError(RuntimeError):
    """Tracking could not produce a result (e.g. a worker died twice)."""
