"""Signal conditioning before the order analysis: calibration, detrend, zero-phase high-pass, dB.

* :func:`parse_sensitivity` reads a transducer sensitivity such as ``"100mV/g"`` or
  ``"10.2 mV/(m/s^2)"``: volts per engineering unit and the unit's name.
* :func:`condition_signal` converts a signal recorded in volts to engineering units (divides by
  the sensitivity), removes a constant or linear trend and high-passes it with a zero-phase
  Butterworth filter (applied forward and backward, so the orders keep their phase).
* :func:`to_db` turns amplitudes into decibels re a stated reference.

The order is calibration, detrend, high-pass: the trend is removed in engineering units and
the filter sees a signal without the step an offset would make at its ends.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from engine.errors import BadParameter

__all__ = [
    "Sensitivity",
    "parse_sensitivity",
    "sensitivity_text",
    "condition_signal",
    "highpass_zero_phase",
    "to_db",
    "from_db",
    "amplitude_unit",
    "HIGHPASS_ORDER",
    "DB_FLOOR_RATIO",
]

#: Order of the Butterworth high-pass; applied twice (forward and backward) its gain is
#: 1 / (1 + (f_c / f)^8): -6 dB at the cut-off, -0.4 % at twice it, -0.015 % at three times it.
HIGHPASS_ORDER = 4
#: Amplitudes below this fraction of the dB reference read as that (-300 dB): JSON has no -inf.
DB_FLOOR_RATIO = 1e-15

#: Volts per unit of the sensitivity's electrical side, as SI spells them (case matters: MV would
#: be megavolts, mv nothing); micro as u, the micro sign or the Greek mu.
_ELECTRICAL = {"V": 1.0, "mV": 1e-3, "uV": 1e-6, "µV": 1e-6, "μV": 1e-6}
_SENS_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Zµμ]+)\s*/\s*(.+?)\s*$")
_EXAMPLES = "e.g. 100mV/g, 10.2 mV/(m/s^2), 1 V/g, 50 uV/Pa"


@dataclass(frozen=True)
class Sensitivity:
    """A transducer sensitivity: ``volts_per_unit`` V per one ``units`` (the engineering unit)."""

    volts_per_unit: float
    units: str
    text: str  # as given, canonical spacing ("100 mV/g"), the value exactly (shortest round-trip text)


def parse_sensitivity(spec: str) -> Sensitivity:
    """Read ``VALUE UNIT/ENG_UNIT``: ``"100mV/g"``, ``"10.2 mV/(m/s^2)"``, ``"1V/g"``.

    Parameters
    ----------
    spec : str
        A positive number, an electrical unit (V, mV, uV or µV, case-sensitive), a slash and the
        engineering unit (anything: g, m/s^2, mm/s, Pa, N; parentheses around all of it are
        dropped, those of ``(m)/(s)`` kept; they must match).

    Returns
    -------
    Sensitivity

    Raises
    ------
    BadParameter
        ``param="sensitivity"``: not of that form, not positive, or an unknown electrical unit.
    """
    m = _SENS_RE.match(str(spec))
    if not m:
        raise BadParameter(f"sensitivity: {spec!r}: expected VALUE UNIT/ENG_UNIT ({_EXAMPLES})", param="sensitivity")
    value, elec, eng = float(m.group(1)), m.group(2), m.group(3).strip()
    if elec not in _ELECTRICAL:
        hint = ""
        near = [u for u in _ELECTRICAL if u.lower() == elec.lower()]
        if near:
            hint = f" (units are case-sensitive: did you mean {near[0]}?"
            hint += " MV would be megavolts)" if elec.startswith("M") else ")"
        raise BadParameter(f"sensitivity: {spec!r}: {elec!r} is not V, mV, uV or µV{hint} (the signal is in volts; "
                           f"{_EXAMPLES})", param="sensitivity")
    if not (np.isfinite(value) and value > 0):
        raise BadParameter(f"sensitivity: {spec!r}: the value must be positive", param="sensitivity")
    if not _balanced(eng):
        raise BadParameter(f"sensitivity: {spec!r}: the parentheses of the engineering unit {eng!r} do not match",
                           param="sensitivity")
    while eng.startswith("(") and _closing(eng, 0) == len(eng) - 1:  # outer brackets only: not (m)/(s)
        eng = eng[1:-1].strip()
    if not eng or len(eng) > 32:
        raise BadParameter(f"sensitivity: {spec!r}: the engineering unit after '/' must have 1 to 32 characters",
                           param="sensitivity")
    unit_text = f"({eng})" if "/" in eng else eng
    return Sensitivity(value * _ELECTRICAL[elec], eng, f"{_exact(value)} {elec}/{unit_text}")


def _exact(value: float) -> str:
    """The shortest text that reads back as exactly ``value`` (``10.23456789``, ``250``, ``1e-05``)."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _closing(text: str, i: int) -> int:
    """Index of the parenthesis closing the one at ``text[i]`` (-1: none)."""
    depth = 0
    for j in range(i, len(text)):
        depth += {"(": 1, ")": -1}.get(text[j], 0)
        if depth == 0:
            return j
    return -1


def _balanced(text: str) -> bool:
    depth = 0
    for c in text:
        depth += {"(": 1, ")": -1}.get(c, 0)
        if depth < 0:
            return False
    return depth == 0


def sensitivity_text(spec: str) -> str:
    """The canonical spelling of a sensitivity (``"100mV/(g)"`` -> ``"100 mV/g"``, the value as
    exactly as given); checks it."""
    return parse_sensitivity(spec).text


def highpass_zero_phase(x: np.ndarray, fs_hz: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase high-pass: a HIGHPASS_ORDER Butterworth run forward and backward (sosfiltfilt).

    Parameters
    ----------
    x : ndarray, shape (n,)
    fs_hz : float
        Sample rate, Hz.
    cutoff_hz : float
        -6 dB frequency of the forward-backward filter, Hz; below ``0.5 fs_hz``.

    Returns
    -------
    ndarray, shape (n,)
        No phase shift at any frequency; gain ``1 / (1 + (cutoff_hz / f)^8)``.
    """
    from scipy import signal

    nyq = 0.5 * float(fs_hz)
    if not (0 < cutoff_hz < nyq):
        raise BadParameter(f"highpass_hz: {cutoff_hz:g} Hz must be between 0 and the Nyquist frequency "
                           f"{nyq:g} Hz", param="highpass_hz")
    # the design's -3 dB point, so that the forward-backward pair is -6 dB at cutoff_hz
    sos = signal.butter(HIGHPASS_ORDER, cutoff_hz, btype="highpass", fs=fs_hz, output="sos")
    return signal.sosfiltfilt(sos, x)


def condition_signal(x, fs_hz: float, *, sensitivity: str | None = None, detrend: str = "none",
                     highpass_hz: float | None = None) -> tuple[np.ndarray, dict]:
    """Calibrate, detrend and high-pass a signal.

    Parameters
    ----------
    x : array_like, shape (n,)
        The signal; in volts when ``sensitivity`` is given.
    fs_hz : float
        Sample rate, Hz.
    sensitivity : str, optional
        :func:`parse_sensitivity` text; the result is ``x / volts_per_unit`` in its units.
    detrend : {"none", "constant", "linear"}
        Remove the mean, or the least-squares line (:func:`scipy.signal.detrend`).
    highpass_hz : float, optional
        :func:`highpass_zero_phase` cut-off, Hz.

    Returns
    -------
    x : ndarray, shape (n,)
    info : dict
        What was done (``units``, ``volts_per_unit``, ``detrend``, ``highpass_hz``), for ``meta``.
    """
    from scipy import signal

    y = np.asarray(x, dtype=float)
    info: dict = {}
    if sensitivity is not None:
        s = parse_sensitivity(sensitivity)
        y = y / s.volts_per_unit
        info.update(sensitivity=s.text, volts_per_unit=s.volts_per_unit, units=s.units)
    if detrend not in ("none", "constant", "linear"):
        raise BadParameter(f"detrend: {detrend!r} is not none, constant or linear", param="detrend")
    if detrend != "none":
        y = signal.detrend(y, type=detrend)
        info["detrend"] = detrend
    if highpass_hz is not None:
        y = highpass_zero_phase(y, fs_hz, float(highpass_hz))
        info["highpass_hz"] = float(highpass_hz)
        info["highpass"] = (f"Butterworth order {HIGHPASS_ORDER}, forward and backward (zero phase): -6 dB at "
                            f"{float(highpass_hz):g} Hz, within 0.4 % above {2 * float(highpass_hz):g} Hz")
    return y, info


def to_db(a, ref: float, kind: str) -> np.ndarray:
    """Amplitudes in dB re ``ref`` (in the signal's units): ``20 log10(a / ref)``; a power
    (units squared) ``10 log10(a / ref^2)``, the same number. Below DB_FLOOR_RATIO x ref: -300 dB."""
    a = np.asarray(a, dtype=float)
    if kind == "power":
        return 10.0 * np.log10(np.maximum(a / float(ref) ** 2, DB_FLOOR_RATIO**2))
    return 20.0 * np.log10(np.maximum(a / float(ref), DB_FLOOR_RATIO))


def from_db(db, ref: float, kind: str) -> np.ndarray:
    """The inverse of :func:`to_db` (linear amplitudes, or powers for ``kind="power"``)."""
    db = np.asarray(db, dtype=float)
    if kind == "power":
        return float(ref) ** 2 * 10.0 ** (db / 10.0)
    return float(ref) * 10.0 ** (db / 20.0)


def amplitude_unit(kind: str, units: str | None, db_ref: float | None) -> str:
    """What an amplitude is in words: ``"g rms"``, ``"g^2 (power)"``, ``"dB re 1e-06 g rms"``.
    ``units`` None: the signal's own units."""
    u = units or "signal units"
    if db_ref is not None:
        return f"dB re ({db_ref:g} {u})^2 (power)" if kind == "power" else f"dB re {db_ref:g} {u} {kind}"
    if kind == "power":
        return f"({u})^2 (power)" if " " in u or "/" in u else f"{u}^2 (power)"
    return f"{u} {kind}"
