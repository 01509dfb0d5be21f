"""Plots of an order analysis (:class:`engine.orders.models.OrderSpectrumResult`).

* :func:`plot_order_spectrum` - the averaged order spectrum, with the rpm-order map and the
  rpm-frequency (Campbell) map below it when the result has them (the fixed-frequency lines
  marked on both, the orders drawn on the Campbell map).
* :func:`plot_waterfall` - the maps as waterfalls: one spectrum per speed bin, stacked by rpm.
* :func:`plot_bode` - order tracks against rpm: amplitude over phase.
* :func:`plot_polar` - order tracks as polar (Nyquist) plots: amplitude at its phase, by rpm.
"""

from __future__ import annotations

import numpy as np

from ..orders.models import OrderSpectrumResult

__all__ = ["plot_order_spectrum", "plot_waterfall", "plot_bode", "plot_polar", "bode_figure", "polar_figure",
           "order_spectrum_figure"]


def _db(m: np.ndarray, kind: str) -> np.ndarray:
    top = max(float(np.max(m)) if m.size else 0.0, 1e-30)
    if kind == "power":
        return 10 * np.log10(np.maximum(m, 1e-12 * top))
    return 20 * np.log10(np.maximum(m, 1e-12 * top))


def _map_db(m, result: OrderSpectrumResult) -> tuple[np.ndarray, str]:
    """A map's values in dB and their label: as they are when the result is in dB re its
    reference, else relative to 1 signal unit."""
    m = np.asarray(m, dtype=float)
    if result.amplitude_scale == "db":
        return m, result.amplitude_unit
    return _db(m, result.amplitude_kind), f"dB re 1 {result.units or 'signal unit'}"


def _linear(values, result: OrderSpectrumResult) -> np.ndarray:
    """Amplitudes as linear values (undoing dB re db_ref), for a polar plot's radius."""
    from ..orders.conditioning import from_db

    v = np.asarray(values, dtype=float)
    return from_db(v, result.db_ref, result.amplitude_kind) if result.amplitude_scale == "db" else v


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str) -> str:
    import matplotlib.pyplot as plt

    try:
        fig.savefig(path, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path


def _fixed_freqs(result: OrderSpectrumResult) -> list[tuple[float, str]]:
    """(Hz, label) of the fixed-frequency lines found on the Campbell map."""
    if result.freq_map is None:
        return []
    return [(ln.freq_hz, f"{ln.freq_hz:.4g} Hz" + ("" if ln.stated_hz is None else f" (stated {ln.stated_hz:g})"))
            for ln in result.freq_map.fixed_lines if ln.freq_hz is not None]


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
    return _save(order_spectrum_figure(result, label_peaks=label_peaks), path)


def order_spectrum_figure(result: OrderSpectrumResult, *, label_peaks: int = 3):
    """The figure of :func:`plot_order_spectrum`: spectrum, rpm-order map, Campbell map."""
    plt = _pyplot()
    orders = np.asarray(result.orders, dtype=float)
    amp = np.asarray(result.amplitude, dtype=float)
    n = 1 + (result.map is not None) + (result.freq_map is not None)
    fig, axes = plt.subplots(n, 1, figsize=(9, 3.6 * n), squeeze=False)
    ax = axes[0, 0]
    ax.plot(orders, amp, lw=0.9)
    ax.set_xlabel("order (cycles / rev)")
    ax.set_ylabel(f"amplitude ({result.amplitude_unit})")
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
    row = 1
    fixed = _fixed_freqs(result)
    if result.map is not None:
        ax2 = axes[row, 0]
        row += 1
        v = np.asarray(result.map.rev_per_s, dtype=float) * 60.0
        o = np.asarray(result.map.orders, dtype=float)
        db, label = _map_db(result.map.amplitude, result)
        top = float(np.max(db)) if db.size else 0.0
        mesh = ax2.pcolormesh(v, o, db, shading="nearest", cmap="viridis", vmin=top - 80, vmax=top)
        fig.colorbar(mesh, ax=ax2, label=label)
        # a fixed frequency f is the curve order = f / speed on this map
        for f, text in fixed:
            vv = np.linspace(v.min(), v.max(), 200) if v.size else np.zeros(0)
            ax2.plot(vv, f / (vv / 60.0), "w--", lw=0.8)
            if vv.size:
                ax2.annotate(text, (vv[-1], f / (vv[-1] / 60.0)), color="w", fontsize=7, ha="right", va="bottom")
        ax2.set_ylim(o.min() if o.size else 0, o.max() if o.size else 1)
        ax2.set_xlabel("speed (rpm)")
        ax2.set_ylabel("order")
        ax2.set_title("rpm-order map")
    if result.freq_map is not None:
        ax3 = axes[row, 0]
        fm = result.freq_map
        v = np.asarray(fm.rev_per_s, dtype=float) * 60.0
        f = np.asarray(fm.freq_hz, dtype=float)
        db, label = _map_db(fm.amplitude, result)
        top = float(np.max(db)) if db.size else 0.0
        mesh = ax3.pcolormesh(v, f, db, shading="nearest", cmap="viridis", vmin=top - 80, vmax=top)
        fig.colorbar(mesh, ax=ax3, label=label)
        # the orders are the lines through the origin: the tracked ones, else the whole orders
        shown = (result.tracks.orders if result.tracks is not None else
                 [float(k) for k in range(1, int(min(result.max_order_used or 10, 10)) + 1)])
        for o in shown:
            ax3.plot(v, o * v / 60.0, color="w", lw=0.5, alpha=0.6)
            if v.size and o * v[-1] / 60.0 <= f[-1]:
                ax3.annotate(f"{o:g}", (v[-1], o * v[-1] / 60.0), color="w", fontsize=7)
        for fr, text in fixed:
            ax3.axhline(fr, color="r", ls="--", lw=0.9)
            ax3.annotate(text, (v[0] if v.size else 0, fr), color="r", fontsize=7, va="bottom")
        ax3.set_ylim(0, f[-1] if f.size else 1)
        ax3.set_xlabel("speed (rpm)")
        ax3.set_ylabel("frequency (Hz)")
        ax3.set_title(f"rpm-frequency (Campbell) map: resolution {fm.resolution_hz:.3g} Hz, {fm.segments} segments")
    fig.tight_layout()
    return fig


def plot_waterfall(result: OrderSpectrumResult, path: str) -> str:
    """Write a PNG of the maps as waterfalls: one spectrum per speed bin, stacked by rpm (the
    rpm-order map's, and the rpm-frequency map's beside it when the result has one).

    Raises
    ------
    ValueError
        The result has neither map.
    """
    maps = [(m, x, lab) for m, x, lab in ((result.map, "orders", "order"), (result.freq_map, "freq_hz",
                                                                            "frequency (Hz)")) if m is not None]
    if not maps:
        raise ValueError("waterfall: the result has no map (ask for map or freq_map)")
    plt = _pyplot()
    fig = plt.figure(figsize=(7 * len(maps), 5.5))
    for i, (m, xname, xlabel) in enumerate(maps):
        ax = fig.add_subplot(1, len(maps), i + 1, projection="3d")
        x = np.asarray(getattr(m, xname), dtype=float)
        rpm = np.asarray(m.rev_per_s, dtype=float) * 60.0
        z, label = _map_db(m.amplitude, result)  # rows x, columns speeds
        floor = float(np.max(z)) - 80 if z.size else 0.0
        z = np.maximum(z, floor)
        cmap = plt.get_cmap("viridis")
        for j in range(rpm.size):
            ax.plot(x, np.full(x.size, rpm[j]), z[:, j], lw=0.7, color=cmap(j / max(1, rpm.size - 1)))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("speed (rpm)")
        ax.set_zlabel(label, fontsize=8)
        ax.set_title(f"waterfall: {'rpm-order' if xname == 'orders' else 'rpm-frequency'} map")
        ax.view_init(elev=28, azim=-60)
    fig.tight_layout()
    return _save(fig, path)


def _tracks(result: OrderSpectrumResult):
    if result.tracks is None or result.tracks.vs_time is None:
        raise ValueError("the result has no order tracks (ask for track_orders)")
    vt = result.tracks.vs_time
    rpm = np.asarray(vt.rev_per_s, dtype=float) * 60.0
    amp = np.asarray(vt.amplitude, dtype=float)
    ph = np.array([[np.nan if v is None else v for v in row] for row in vt.phase_deg], dtype=float)
    return result.tracks.orders, rpm, amp, ph


def plot_bode(result: OrderSpectrumResult, path: str) -> str:
    """Write a PNG of the order tracks against rpm as a Bode plot (:func:`bode_figure`)."""
    return _save(bode_figure(result), path)


def plot_polar(result: OrderSpectrumResult, path: str) -> str:
    """Write a PNG of the order tracks as polar (Nyquist) plots (:func:`polar_figure`)."""
    return _save(polar_figure(result), path)


def bode_figure(result: OrderSpectrumResult):
    """The order tracks against rpm as a Bode plot: amplitude above, phase below (cosine phase
    relative to shaft angle 0, degrees; gaps where the phase means nothing), one curve per
    tracked order, point by point in time (a run-up and a coast-down both show)."""
    orders, rpm, amp, ph = _tracks(result)
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for i, o in enumerate(orders):
        a1.plot(rpm, amp[i], lw=1.0, label=f"order {o:g}")
        a2.plot(rpm, ph[i], ".", ms=3)
    a1.set_ylabel(f"amplitude ({result.amplitude_unit})")
    a1.set_title(f"Bode plot of the order tracks ({result.meta.get('average', 'rms')} average)")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a2.set_ylabel("phase (deg)")
    a2.set_ylim(-180, 180)
    a2.set_yticks([-180, -90, 0, 90, 180])
    a2.set_xlabel("speed (rpm)")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def polar_figure(result: OrderSpectrumResult):
    """The order tracks as polar (Nyquist) plots: each point the linear amplitude (dB undone) at
    its phase, the curve running with time and a few points labelled with their rpm; one panel
    per tracked order (at most 4)."""
    orders, rpm, amp, ph = _tracks(result)
    lin = _linear(amp, result)
    plt = _pyplot()
    n = min(4, len(orders))
    fig = plt.figure(figsize=(4.2 * n, 4.6))
    unit = f"{result.units or 'signal units'} {result.amplitude_kind}"
    for i in range(n):
        ax = fig.add_subplot(1, n, i + 1, projection="polar")
        ok = np.isfinite(ph[i])
        th = np.radians(ph[i][ok])
        ax.plot(th, lin[i][ok], lw=0.9)
        ax.plot(th, lin[i][ok], ".", ms=3)
        idx = np.flatnonzero(ok)
        for k in idx[:: max(1, idx.size // 6)]:
            ax.annotate(f"{rpm[k]:.0f}", (np.radians(ph[i][k]), lin[i][k]), fontsize=7)
        ax.set_title(f"order {orders[i]:g} ({unit}; labels rpm)", fontsize=9)
    fig.tight_layout()
    return fig
