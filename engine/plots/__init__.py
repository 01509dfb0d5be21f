"""Pictures of results: IAS plot and template overlay (``tacho``), order spectra (``orders``).
"""

from importlib import import_module

# public name -> submodule; loaded on first use so that importing one submodule
# (e.g. a pool worker importing the chunk task) does not import the rest
_PUBLIC = {
    "plot_ias": "tacho",
    "ias_figure": "tacho",
    "write_overlay": "tacho",
    "plot_order_spectrum": "orders",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(import_module(f".{_PUBLIC[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
