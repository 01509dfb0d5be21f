"""Public names of a subpackage, imported from their modules on first use.

A pool worker imports ``engine.tacho.chunks``; that must not import the rest
of ``engine.tacho`` (SciPy, pydantic) through the package's ``__init__``.
"""

from __future__ import annotations

from importlib import import_module


def lazy_names(package: str, public: dict[str, str], namespace: dict):
    """``(__getattr__, __dir__)`` for a package whose ``public`` maps each name to its submodule."""

    def __getattr__(name: str):
        if name in public:
            value = getattr(import_module(f".{public[name]}", package), name)
            namespace[name] = value
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
