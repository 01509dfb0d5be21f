"""Angle-domain resampling (computed order tracking).

The time signal x(t) is resampled at uniform shaft-angle increments,
``samples_per_rev`` per revolution, such that no content above the
angle-domain Nyquist order can fold into the analysed orders, at any speed.

How (per block of roughly constant speed, so the filters fit the local speed
instead of the worst case of the whole run):

1. *Band-limited rate change in time.* A Kaiser FIR keeps every order up to
   ``max_order`` at the block's top speed (``F_pass = max_order * f_max``)
   and changes the rate (polyphase, ``upfirdn``) to ``fs2 >= 12.5 F_pass``
   -- decimating a 51.2 kHz signal by a large factor at low speed, or
   upsampling a slow one -- with the stop edge at ``fs2 / 4``. The
   oversampling keeps the local cubic interpolation of step 2 accurate
   (Catmull-Rom at 0.08 cycles/sample: amplitude error ~0.1 %) and its images
   weak, unlike MATLAB's fixed x15 upsampling of the whole signal.
2. *Interpolation at uniform angle* on a finer angle grid ``q x
   samples_per_rev`` whose Nyquist order exceeds ``stop / f_min`` of the
   block, so nothing aliases yet. The sample instants come from inverting the
   (strictly increasing) angle with ``np.interp`` on the fs2 grid, giving the
   fractional sample index directly; the interpolation is a vectorised local
   kernel: 4-point cubic (default), linear, or 16-tap Kaiser-windowed sinc.
3. *Angle-domain anti-aliasing.* A Kaiser FIR in the angle domain (pass
   ``max_order``, stop ``samples_per_rev - max_order`` orders -- a cut-off
   that is constant in orders, i.e. follows the speed in Hz) and decimation
   by q to ``samples_per_rev``. Whatever lies between max_order and the
   angle-domain Nyquist order is junk and is not reported.

Outputs of all blocks sit on one global angle grid (angle j / samples_per_rev
rev), so blocks join without seams (both filters have a passband ripple of
1e-4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import signal

from engine.errors import InputError, SignalTooShort
from engine.orders.speed import ShaftAngle

__all__ = [
    "AngleSignal",
    "resample_to_angle",
    "default_samples_per_rev",
    "interp_linear",
    "interp_cubic",
    "interp_sinc",
    "INTERPOLATORS",
]

#: fs2 / F_pass of step 1 (see module docstring).
OVERSAMPLE = 12.5
#: Stopband attenuation of both FIR stages (dB); ripple is 10**(-A/20).
ATTEN_DB = 80.0
#: Largest speed ratio f_max / f_min inside one processing block.
BLOCK_SPEED_RATIO = 1.5
#: Longest block, in input samples (bounds memory).
BLOCK_MAX_SAMPLES = 1 << 22
#: Half-width (taps each side) of the windowed-sinc interpolator.
SINC_HALF = 8


@dataclass
class AngleSignal:
    """A signal sampled at uniform shaft angle.

    Attributes
    ----------
    x : ndarray, shape (m,)
        Samples; sample j is at angle ``angle0_rev + j / samples_per_rev``.
    samples_per_rev : int
    angle0_rev : float
        Angle of sample 0 (rev), a multiple of 1 / samples_per_rev on the
        shaft-angle clock of the speed source.
    t_s : ndarray, shape (m,)
        Time (s, signal clock) of each sample.
    info : dict
        Processing facts (blocks, rates, filters) for ``meta``.
    """

    x: np.ndarray
    samples_per_rev: int
    angle0_rev: float
    t_s: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def revolutions(self) -> float:
        return self.x.size / self.samples_per_rev

    @property
    def angle_rev(self) -> np.ndarray:
        return self.angle0_rev + np.arange(self.x.size) / self.samples_per_rev


def default_samples_per_rev(max_order: float) -> int:
    """Samples per revolution for ``max_order``: 2.56 x max_order (the
    analyser convention), rounded up to an even number, at least 8."""
    n = int(np.ceil(2.56 * float(max_order) - 1e-9))
    return max(8, n + (n % 2))


# --- interpolation kernels on a fractional sample index -------------------------

def interp_linear(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``x`` at fractional indices ``u`` (0 <= u <= n-2)."""
    i = u.astype(np.intp)
    f = u - i
    x0 = x[i]
    return x0 + f * (x[i + 1] - x0)


def interp_cubic(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """4-point cubic (Catmull-Rom / Keys a = -0.5) interpolation of ``x`` at
    fractional indices ``u`` (1 <= u <= n-3), vectorised."""
    i = u.astype(np.intp)
    f = u - i
    xm1 = x[i - 1]
    x0 = x[i]
    x1 = x[i + 1]
    x2 = x[i + 2]
    # Horner form of the Keys (a = -0.5) kernel; reproduces quadratics exactly
    c1 = x1 - xm1
    c2 = 2.0 * xm1 - 5.0 * x0 + 4.0 * x1 - x2
    c3 = 3.0 * (x0 - x1) + x2 - xm1
    return x0 + 0.5 * f * (c1 + f * (c2 + f * c3))


def interp_sinc(x: np.ndarray, u: np.ndarray, half: int = SINC_HALF) -> np.ndarray:
    """Band-limited interpolation: Kaiser-windowed sinc, 2*half taps, at
    fractional indices ``u`` (half-1 <= u <= n-half-1). Weights are normalised
    so DC passes exactly."""
    i = u.astype(np.intp)
    f = u - i
    beta = 8.0
    acc = np.zeros_like(u)
    wsum = np.zeros_like(u)
    i0 = np.i0(beta)
    for k in range(-half + 1, half + 1):
        d = f - k  # distance from tap i+k
        w = np.sinc(d) * (np.i0(beta * np.sqrt(np.clip(1.0 - (d / half) ** 2, 0.0, None))) / i0)
        acc += w * x[i + k]
        wsum += w
    return acc / wsum


INTERPOLATORS = {"cubic": (interp_cubic, 1, 2), "linear": (interp_linear, 0, 1), "sinc": (interp_sinc, SINC_HALF - 1, SINC_HALF)}


# --- filter design -------------------------------------------------------------

@lru_cache(maxsize=64)
def _lowpass(pass_rel: float, stop_rel: float, atten_db: float = ATTEN_DB) -> np.ndarray:
    """Kaiser low-pass FIR, odd length; edges as fractions of the sample rate."""
    width = 2.0 * (stop_rel - pass_rel)  # kaiserord wants it relative to Nyquist
    numtaps, beta = signal.kaiserord(atten_db, width)
    numtaps |= 1
    return signal.firwin(numtaps, pass_rel + stop_rel, window=("kaiser", beta), fs=2.0)


def _round_rel(v: float) -> float:
    # quantise filter specs so that the design cache hits for similar blocks
    return float(np.round(v, 4))


@dataclass(frozen=True)
class _Design:
    up: int
    down: int
    taps_t: np.ndarray | None  # time-stage filter at rate fs*up (None: no filtering)
    stop_hz: float  # band limit after step 1
    q: int
    taps_a: np.ndarray | None  # angle-stage filter at rate q*spr (None when q == 1)

    @property
    def half_t(self) -> int:
        return 0 if self.taps_t is None else (self.taps_t.size - 1) // 2

    @property
    def half_a(self) -> int:
        return 0 if self.taps_a is None else (self.taps_a.size - 1) // 2


def _design(fs_hz: float, f_min: float, f_max: float, max_order: float, spr: int) -> _Design:
    f_pass = max_order * f_max
    if fs_hz >= OVERSAMPLE * f_pass:
        up, down = 1, int(fs_hz // (OVERSAMPLE * f_pass))
        fs2 = fs_hz / down
        stop = fs2 / 4.0
        taps = _lowpass(_round_rel(f_pass / fs_hz), _round_rel(stop / fs_hz))
    else:
        up, down = int(np.ceil(OVERSAMPLE * f_pass / fs_hz)), 1
        stop = 0.5 * fs_hz  # the original band limit; images start above it
        rate = fs_hz * up
        taps = _lowpass(_round_rel(f_pass / rate), _round_rel(stop / rate)) * up
    q = max(1, int(np.ceil(1.05 * (stop / f_min + max_order) / spr)))
    taps_a = None
    if q > 1:
        rate = q * spr
        taps_a = _lowpass(_round_rel(max_order / rate), _round_rel((spr - max_order) / rate))
    return _Design(up, down, taps, stop, q, taps_a)


def _blocks(t_g: np.ndarray, v_g: np.ndarray) -> list[tuple[int, int]]:
    """Split a speed grid into index ranges with max/min <= BLOCK_SPEED_RATIO."""
    out = []
    start = 0
    lo = hi = v_g[0]
    for k in range(1, v_g.size):
        v = v_g[k]
        nlo, nhi = min(lo, v), max(hi, v)
        if nhi > BLOCK_SPEED_RATIO * nlo:
            out.append((start, k))
            start, lo, hi = k, v, v
        else:
            lo, hi = nlo, nhi
    out.append((start, v_g.size - 1))
    return out


def _time_stage(x: np.ndarray, i_lo: int, i_hi: int, d: _Design) -> tuple[np.ndarray, float, float]:
    """Filter and rate-change x[i_lo:i_hi+1].

    Returns the valid output samples, the fractional input index of the first
    one, and the output spacing in input samples.
    """
    chunk = x[i_lo : i_hi + 1]
    if d.taps_t is None:
        return chunk, float(i_lo), 1.0
    y = signal.upfirdn(d.taps_t, chunk, d.up, d.down)
    n_taps = d.taps_t.size
    n_first = -(-(n_taps - 1) // d.down)
    n_last = ((chunk.size - 1) * d.up) // d.down
    if n_last < n_first + 8:
        raise SignalTooShort("signal: too short for the anti-aliasing filter at this speed")
    u_first = i_lo + (n_first * d.down - (n_taps - 1) / 2.0) / d.up
    return y[n_first : n_last + 1], u_first, d.down / d.up


def resample_to_angle(
    x,
    fs_hz: float,
    shaft: ShaftAngle,
    *,
    max_order: float,
    samples_per_rev: int | None = None,
    method: str = "cubic",
    t0_s: float = 0.0,
    span_s: tuple[float, float] | None = None,
) -> AngleSignal:
    """Resample a time signal at uniform shaft angle (see module docstring).

    Parameters
    ----------
    x : array_like, shape (n,)
        Signal sampled at ``fs_hz``; sample i at time ``t0_s + i / fs_hz``.
    fs_hz : float
        Sample rate (Hz).
    shaft : ShaftAngle
        Angle/speed on the same clock; its speed must be positive over
        ``span_s``.
    max_order : float
        Highest order to keep (orders above it may carry filter junk).
    samples_per_rev : int, optional
        Angle-domain rate; default :func:`default_samples_per_rev`. Must
        exceed 2.1 x max_order (room for the anti-aliasing transition).
    method : {"cubic", "linear", "sinc"}
        Interpolation kernel.
    t0_s : float
        Time of sample 0 (s).
    span_s : (float, float), optional
        Time span to analyse; default the overlap of signal and speed spans.
        A few filter lengths are lost at each end.

    Returns
    -------
    AngleSignal
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise InputError(f"signal: expected one channel, got shape {x.shape}")
    fs_hz = float(fs_hz)
    if not fs_hz > 0:
        raise InputError(f"fs: must be positive, got {fs_hz}")
    if method not in INTERPOLATORS:
        raise InputError(f"interpolation: unknown {method!r} (cubic, linear, sinc)")
    interp, k_lo, k_hi = INTERPOLATORS[method]
    spr = default_samples_per_rev(max_order) if samples_per_rev is None else int(samples_per_rev)
    if spr <= 2.1 * max_order:
        raise InputError(f"samples_per_rev: {spr} is too low for max_order {max_order:g} (need > {2.1 * max_order:g})")
    n = x.size
    sig_a, sig_b = t0_s, t0_s + (n - 1) / fs_hz
    if span_s is None:
        span_s = (max(sig_a, shaft.t_start_s), min(sig_b, shaft.t_end_s))
    ta, tb = float(span_s[0]), float(span_s[1])
    if not tb > ta:
        raise InputError("signal: the speed span does not overlap the signal")

    # speed on a grid fine enough to see its changes (knots + uniform)
    n_grid = int(np.clip((tb - ta) * 200.0, 2001, 200001))
    t_g = np.linspace(ta, tb, n_grid)
    kn = shaft.t_knots_s[(shaft.t_knots_s > ta) & (shaft.t_knots_s < tb)]
    if kn.size and kn.size < 4 * n_grid:
        t_g = np.union1d(t_g, kn)
    v_g = shaft.rev_per_s(t_g)
    if np.any(v_g <= 0):
        raise InputError("speed: not positive over the analysed span")
    th_g = shaft.angle_rev(t_g)
    if np.any(np.diff(th_g) <= 0):
        raise InputError("speed: angle is not increasing over the analysed span")

    # blocks of roughly constant speed, their designs and the margins they need
    ranges = _blocks(t_g, v_g)
    designs = []
    for a, b in ranges:
        f_min = float(v_g[a : b + 1].min()) / 1.02
        f_max = float(v_g[a : b + 1].max()) * 1.02
        designs.append((f_min, _design(fs_hz, f_min, f_max, max_order, spr)))

    inv = lambda phi: np.interp(phi, th_g, t_g)  # noqa: E731  (block bounds only)

    def margins(d: _Design) -> tuple[float, float]:
        # time-stage half-length + interpolator reach (input samples -> s), and
        # the angle-stage half-length (revolutions). The angle margin is taken
        # along the angle itself: converting it with the block's lowest speed
        # would discard seconds of a run-up that starts from near standstill.
        m_in = d.half_t / d.up + (k_hi + 3) * d.down / d.up + 3
        m_ang = (d.half_a + d.q + 2) / (d.q * spr)
        return m_in / fs_hz, m_ang

    m_t0, m_a0 = margins(designs[0][1])
    m_t1, m_a1 = margins(designs[-1][1])
    if tb - m_t1 <= ta + m_t0:
        raise SignalTooShort("signal: too short (after the speed-span trim) for the anti-aliasing filters")
    ta_eff = float(inv(np.interp(ta + m_t0, t_g, th_g) + m_a0))
    tb_eff = float(inv(np.interp(tb - m_t1, t_g, th_g) - m_a1))
    if tb_eff <= ta_eff:
        raise SignalTooShort("signal: too short (after the speed-span trim) for the anti-aliasing filters")
    j_first = int(np.ceil(np.interp(ta_eff, t_g, th_g) * spr))
    j_last = int(np.floor(np.interp(tb_eff, t_g, th_g) * spr))
    if j_last - j_first < spr:
        raise SignalTooShort("signal: less than one revolution to analyse")
    # global angle index at each block boundary
    cuts = [j_first] + [int(np.floor(th_g[a] * spr)) for a, _ in ranges[1:]] + [j_last + 1]
    cuts = np.maximum.accumulate(np.clip(cuts, j_first, j_last + 1))

    i_min = int(np.ceil((ta - t0_s) * fs_hz - 1e-9))
    i_max = int(np.floor((tb - t0_s) * fs_hz + 1e-9))
    xs, ts, blocks_info = [], [], []
    for (f_min, d), ja, jb in zip(designs, cuts[:-1], cuts[1:]):
        if jb <= ja:
            continue
        # split very long blocks (memory): in chunks of angle indices
        est_in = (inv((jb - 1) / spr) - inv(ja / spr)) * fs_hz
        n_split = max(1, int(np.ceil(est_in / BLOCK_MAX_SAMPLES)))
        sub = np.linspace(ja, jb, n_split + 1).round().astype(int)
        for sa, sb in zip(sub[:-1], sub[1:]):
            if sb <= sa:
                continue
            xb, tb_s = _block(x, fs_hz, t0_s, shaft, d, spr, f_min, sa, sb, interp, k_lo, k_hi, inv, i_min, i_max)
            xs.append(xb)
            ts.append(tb_s)
        blocks_info.append(
            {"rev_per_s": [round(f_min * 1.02, 4)], "up": d.up, "down": d.down, "q": d.q,
             "taps_time": 0 if d.taps_t is None else int(d.taps_t.size),
             "taps_angle": 0 if d.taps_a is None else int(d.taps_a.size), "revolutions": (jb - ja) / spr}
        )
    info = {
        "samples_per_rev": spr,
        "interpolation": method,
        "n_blocks": len(blocks_info),
        "blocks": blocks_info if len(blocks_info) <= 20 else blocks_info[:20],
        "span_s": [float(ta), float(tb)],
        "trimmed_for_filters_s": [float(ta_eff - ta), float(tb - tb_eff)],
    }
    return AngleSignal(np.concatenate(xs), spr, j_first / spr, np.concatenate(ts), info)


def _block(x, fs_hz, t0_s, shaft, d: _Design, spr, f_min, ja, jb, interp, k_lo, k_hi, inv, i_min, i_max):
    """Angle samples j in [ja, jb) of one block (see resample_to_angle)."""
    q, h = d.q, d.half_a
    r = (-2 * h) % q
    m0 = ja * q - h - r
    m1 = (jb - 1) * q + h
    spr_w = q * spr
    phi = np.arange(m0, m1 + 1) / spr_w
    # time range the interpolator needs, then the input range the time filter needs
    t_a, t_b = inv(phi[0]), inv(phi[-1])
    pad_in = d.half_t / d.up + (k_hi + 3) * d.down / d.up + 2
    i_lo = max(i_min, int(np.floor((t_a - t0_s) * fs_hz - pad_in)))
    i_hi = min(i_max, int(np.ceil((t_b - t0_s) * fs_hz + pad_in)))
    x2, u_first, du = _time_stage(x, i_lo, i_hi, d)
    t2 = t0_s + (u_first + du * np.arange(x2.size)) / fs_hz
    t2 = np.clip(t2, shaft.t_start_s, shaft.t_end_s)  # float round-off at the span ends only
    th2 = shaft.angle_pp(t2)
    u = np.interp(phi, th2, np.arange(x2.size, dtype=float))
    if u[0] < k_lo or u[-1] > x2.size - 1 - k_hi:
        raise SignalTooShort("signal: internal margin error in angle resampling (span too short?)")
    z = interp(x2, u)
    if q == 1:
        t_out = t2[0] + u * (du / fs_hz)
        return z, t_out
    y = signal.upfirdn(d.taps_a, z, 1, q)
    n0 = (2 * h + r) // q
    out = y[n0 : n0 + (jb - ja)]
    idx = (np.arange(jb - ja) * q) + h + r
    t_out = t2[0] + u[idx] * (du / fs_hz)
    return out, t_out
