"""The ``ordertrack`` command line: one module per subcommand (``track``, ``orders``,
``synth``, ``serve``, ``demo``), the parser in ``main``."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
