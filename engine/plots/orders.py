"""Plot of an order analysis (:class:`engine.orders.models.OrderSpectrumResult`).

* :func:`plot_order_spectrum` - the averaged order spectrum, with the
  rpm-order map below it when the result has one.
"""

from __future__ import annotations

import numpy as np

from ..orders.models import OrderSpectrumResult

__all__ = ["plot_order_spectrum"]


def _db(m: np.ndarray, kind: str) -> np.ndarray:
    top = max(float(np.max(m)) if m.size else 0.0, 1e-30)
    if kind == "power":
        return 10 * np.log10(np.maximum(m, 1e-12 * top))
    return 20 * np.log10(np.maximum(m, 1e-12 * top))


def plot_order_spectrum(result: OrderSpectrumResult, path: str, *, label_peaks: int = 3) -> str:
    """Write a PNG of the order spectrum (and the rpm-order map when present).

    Parameters
    ----------
    result : OrderSpectrumResult
    path : str
        Output PNG.
    label_peaks : int
        Annotate this many of the highest, mutually distinct peaks (order >= 0.5).

    Returns
    -------
    str
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    orders = np.asarray(result.orders, dtype=float)
    amp = np.asarray(result.amplitude, dtype=float)
    n = 2 if result.map is not None else 1
    fig, axes = plt.subplots(n, 1, figsize=(9, 3.6 * n), squeeze=False)
    ax = axes[0, 0]
    ax.plot(orders, amp, lw=0.9)
    ax.set_xlabel("order (cycles / rev)")
    ax.set_ylabel(f"amplitude ({result.amplitude_kind})")
    ax.set_title(
        f"order spectrum: {result.window}, resolution {result.resolution_orders:.3g}, "
        f"{result.revolutions:.0f} rev, speed from {result.speed_source}"
    )
    ax.grid(alpha=0.3)
    if label_peaks and orders.size:
        keep = np.flatnonzero(orders >= 0.5)
        picked: list[int] = []
        for k in keep[np.argsort(amp[keep])[::-1]]:
            if all(abs(orders[k] - orders[j]) > 0.2 for j in picked):
                picked.append(int(k))
            if len(picked) == label_peaks:
                break
        for k in picked:
            ax.annotate(f"{orders[k]:.3g}", (orders[k], amp[k]), textcoords="offset points", xytext=(3, 3),
                        fontsize=8)
    if result.map is not None:
        ax2 = axes[1, 0]
        m = np.asarray(result.map.amplitude, dtype=float)
        v = np.asarray(result.map.rev_per_s, dtype=float) * 60.0
        o = np.asarray(result.map.orders, dtype=float)
        db = _db(m, result.amplitude_kind)
        top = float(np.max(db)) if db.size else 0.0
        mesh = ax2.pcolormesh(v, o, db, shading="nearest", cmap="viridis", vmin=top - 80, vmax=top)
        fig.colorbar(mesh, ax=ax2, label="dB")
        ax2.set_xlabel("speed (rpm)")
        ax2.set_ylabel("order")
        ax2.set_title("rpm-order map")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path
