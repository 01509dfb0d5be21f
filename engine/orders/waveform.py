"""Time-domain waveforms of chosen orders (as MATLAB's ``orderwaveform``).

Each order ``o`` is taken out of the angle-domain signal by complex demodulation: the signal
times ``exp(-2j pi o theta)`` (theta the shaft angle, rev) puts the order at 0 cycles/rev, a
zero-phase low-pass in the angle domain keeps it and its slow amplitude and phase changes, and
removes every other order and what is not locked to the shaft. The component at the signal's
own sample instants is then ``2 Re(Z(theta(t)) exp(2j pi o theta(t)))``, with theta(t) from the
speed source: ``A(t) cos(2 pi o theta(t) + phi(t))``, on the signal clock, in the signal's
(calibrated) units.

The low-pass is a Kaiser FIR of ``bandwidth_orders`` (full width of the kept band, orders): it
passes modulations up to ``bandwidth_orders / 4`` cycles/rev within 1e-4 and attenuates
content ``3 bandwidth_orders / 4`` or more away from the order by 80 dB (a neighbour order,
the order's own negative-frequency image, DC). Within half its length (``~5 /
bandwidth_orders`` revolutions) of a run's ends there is no waveform: a kernel cut short there
would let the neighbour orders in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.errors import BadParameter

__all__ = ["OrderWaveform", "order_waveforms", "order_waveform", "waveform_filter", "ATTEN_DB"]

#: Stop-band attenuation of the demodulation low-pass, dB.
ATTEN_DB = 80.0


@dataclass
class OrderWaveform:
    """Reconstructed orders on the signal clock.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Sample times inside the analysed spans (where the speed is known and positive), s.
    orders : list of float
    x : ndarray, shape (len(orders), n)
        ``x[i]`` is order ``orders[i]`` at ``t_s``, in the signal's units.
    bandwidth_orders : float
    """

    t_s: np.ndarray
    orders: list[float]
    x: np.ndarray
    bandwidth_orders: float


def waveform_filter(samples_per_rev: int, bandwidth_orders: float) -> np.ndarray:
    """The demodulation low-pass: odd-length, symmetric (zero phase), unit DC gain.

    Pass edge ``bandwidth_orders / 4``, stop edge ``3 bandwidth_orders / 4`` cycles/rev at
    ``samples_per_rev`` samples per revolution.
    """
    from scipy import signal

    spr = int(samples_per_rev)
    width = 0.5 * float(bandwidth_orders) / (0.5 * spr)  # transition, as a fraction of Nyquist
    numtaps, beta = signal.kaiserord(ATTEN_DB, width)
    numtaps += 1 - numtaps % 2
    h = signal.firwin(numtaps, 0.5 * float(bandwidth_orders), window=("kaiser", beta), fs=spr)
    return h / h.sum()


def order_waveforms(angle_signals, shaft, orders, t_s, *, bandwidth_orders: float = 0.5,
                    max_order: float | None = None) -> np.ndarray:
    """Orders ``orders`` of the angle-domain signals, at the times ``t_s``.

    Parameters
    ----------
    angle_signals : list of AngleSignal
        One per analysed run (:func:`engine.orders.analysis.analyse_orders`).
    shaft : ShaftAngle
        The speed source they were resampled with (its angle gives theta(t)).
    orders : sequence of float
        Orders to reconstruct, each at least ``0.75 bandwidth_orders`` and at most ``max_order``.
    t_s : array_like, shape (n,)
        Times, s (signal clock).
    bandwidth_orders : float
        Full width of the band kept around each order, orders (module docstring).
    max_order : float, optional
        Highest order the angle signals hold (the analysis's max_order_used).

    Returns
    -------
    ndarray, shape (len(orders), n)
        NaN at times outside every run, and within half the filter's length of a run's ends.
    """
    bw = float(bandwidth_orders)
    if not (bw > 0):
        raise BadParameter(f"waveform_bandwidth: {bw:g} must be positive", param="waveform_bandwidth")
    for o in orders:
        if o < 0.75 * bw:
            raise BadParameter(f"waveform_orders: order {o:g} is closer to 0 than 3/4 of the waveform bandwidth "
                               f"{bw:g}: lower waveform_bandwidth", param="waveform_orders")
        if max_order is not None and o > max_order + 1e-9:
            raise BadParameter(f"waveform_orders: order {o:g} is above the analysed orders (max_order_used "
                               f"{max_order:g})", param="waveform_orders")
    t = np.asarray(t_s, dtype=float)
    out = np.full((len(orders), t.size), np.nan)
    from scipy.signal import oaconvolve

    if not any(s.x.size > 2 * (waveform_filter(s.samples_per_rev, bw).size // 2) for s in angle_signals):
        n_rev = waveform_filter(angle_signals[0].samples_per_rev, bw).size / angle_signals[0].samples_per_rev
        raise BadParameter(f"waveform_bandwidth: {bw:g} orders needs runs longer than its filter, {n_rev:.3g} "
                           "revolutions: raise it", param="waveform_bandwidth")

    for s in angle_signals:
        h = waveform_filter(s.samples_per_rev, bw)
        half = h.size // 2
        if s.x.size <= 2 * half:
            continue
        # only where the whole filter lies inside the run: a kernel cut short at an end lets the
        # neighbour orders in (by tens of per cent of their amplitude)
        ta, tb = s.t_s[half], s.t_s[-1 - half]
        inside = np.flatnonzero((t >= ta) & (t <= tb))
        if not inside.size:
            continue
        theta = s.angle_rev
        th_t = shaft.angle_rev(t[inside])
        for i, o in enumerate(orders):
            # the turn of order o at each angle sample, from the angle modulo 1/o (exact however long)
            base = np.exp(-2j * np.pi * ((o * theta) % 1.0))
            z = oaconvolve(s.x * base, h, mode="same")
            zr = np.interp(th_t, theta, z.real)
            zi = np.interp(th_t, theta, z.imag)
            carrier = np.exp(2j * np.pi * ((o * th_t) % 1.0))
            out[i, inside] = 2.0 * (zr * carrier.real - zi * carrier.imag)
    return out


def order_waveform(x, fs_hz: float, shaft, orders, params=None, *, t0_s: float = 0.0,
                   bandwidth_orders: float | None = None) -> OrderWaveform:
    """Time-domain waveforms of ``orders`` in ``x`` (as MATLAB ``orderwaveform``).

    Parameters
    ----------
    x : array_like, shape (n,)
        Signal, sample i at ``t0_s + i / fs_hz`` s.
    fs_hz : float
        Sample rate, Hz.
    shaft : ShaftAngle
        Shaft angle on the signal clock.
    orders : sequence of float
    params : OrderParams, optional
        Resampling and conditioning (max_order, interpolation, sensitivity, detrend,
        highpass_hz); ``waveform_bandwidth`` when ``bandwidth_orders`` is not given.

    Returns
    -------
    OrderWaveform
        Rows only where the speed is known and positive.
    """
    from engine.orders.analysis import analyse_orders
    from engine.orders.models import OrderParams

    p = params or OrderParams()
    bw = p.waveform_bandwidth if bandwidth_orders is None else float(bandwidth_orders)
    an = analyse_orders(x, fs_hz, shaft, p, t0_s=t0_s)
    return waveform_from_analysis(an, shaft, orders, fs_hz=fs_hz, t0_s=t0_s, n_samples=np.asarray(x).size,
                                  bandwidth_orders=bw)


def waveform_from_analysis(analysis, shaft, orders, *, fs_hz: float, t0_s: float, n_samples: int,
                           bandwidth_orders: float) -> OrderWaveform:
    """:class:`OrderWaveform` of an :class:`~engine.orders.analysis.OrderAnalysis` (its angle
    signals): the signal's samples ``t0_s + i / fs_hz`` where every order is defined (inside
    the analysed spans, away from their ends by half the filter)."""
    t_all = t0_s + np.arange(int(n_samples)) / float(fs_hz)
    keep = np.zeros(t_all.size, bool)
    for s in analysis.angle_signals:
        keep |= (t_all >= s.t_s[0]) & (t_all <= s.t_s[-1])
    t = t_all[keep]
    orders = [float(o) for o in orders]
    xs = order_waveforms(analysis.angle_signals, shaft, orders, t, bandwidth_orders=bandwidth_orders,
                         max_order=analysis.result.max_order_used)
    ok = np.all(np.isfinite(xs), axis=0)
    return OrderWaveform(t[ok], orders, xs[:, ok], float(bandwidth_orders))
