"""What the subcommands share: the help layout and the up-front check of output paths."""

from __future__ import annotations

import argparse
import os
import tempfile


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and examples as written; every option's default appended to its help.

    An option whose help already says what its default is (``default: ...``) and
    one without a default (None, a flag) are left as they are.
    """

    def __init__(self, prog: str, **kw):
        kw.setdefault("max_help_position", 32)
        super().__init__(prog, **kw)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if not action.option_strings or any(action.default is v for v in (None, False, True, argparse.SUPPRESS)):
            return text
        if "%(default)" in text or "default" in text.lower():
            return text
        return f"{text} (default: %(default)s)"


def examples(*lines: str) -> str:
    """An epilog of example command lines."""
    return "example" + ("s" if len(lines) > 1 else "") + ":\n" + "\n".join(f"  {ln}" for ln in lines)


def _reason(path: str) -> str | None:
    """Why ``path`` cannot be written, or None when it can (found without writing ``path`` itself)."""
    if path.endswith(("/", os.sep)) or os.path.isdir(path):
        return "it is a directory"
    parent = os.path.dirname(path) or "."
    if not os.path.exists(parent):
        return f"directory {parent} does not exist"
    if not os.path.isdir(parent):
        return f"{parent} is not a directory"
    if os.path.exists(path) and not os.access(path, os.W_OK):
        return "the file is read-only"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"directory {parent} is not writable"
    try:  # what the permission bits do not tell: a read-only file system, a full disk, ...
        fd, probe = tempfile.mkstemp(prefix=".ordertrack-", dir=parent)
    except OSError as exc:
        return f"directory {parent}: {exc.strerror or exc}"
    os.close(fd)
    os.remove(probe)
    return None


def check_outputs(outputs: dict[str, str | None]) -> None:
    """Raise :class:`~service.jobs.base.CannotWrite` for the first output that cannot be written.

    ``outputs`` maps an output's name (``result``, ``plot``, ... as
    :data:`service.cli.main.OUTPUT_FLAGS` names its flag) to its path; None and
    ``-`` (stdout) are skipped. Called before any work starts, so that a typo
    in a folder name costs nothing.
    """
    from ..jobs.base import CannotWrite

    seen: dict[str, str] = {}
    for name, path in outputs.items():
        if path is None or path == "-":
            continue
        key = os.path.realpath(path)
        if key in seen:
            from .main import OUTPUT_FLAGS

            raise CannotWrite(name, path, f"{OUTPUT_FLAGS.get(seen[key], seen[key])} writes the same file")
        seen[key] = name
        reason = _reason(path)
        if reason is not None:
            raise CannotWrite(name, path, reason)
