"""Pictures of results: IAS plot and template overlay (``tacho``), order spectra (``orders``).
"""

from .._lazy import lazy_names

# public name -> submodule; loaded on first use so that importing one submodule
# (e.g. a pool worker importing the chunk task) does not import the rest
_PUBLIC = {
    "plot_ias": "tacho",
    "ias_figure": "tacho",
    "write_overlay": "tacho",
    "plot_order_spectrum": "orders",
    "plot_waterfall": "orders",
    "plot_bode": "orders",
    "plot_polar": "orders",
}

__all__ = sorted(_PUBLIC)


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())
