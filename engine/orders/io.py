"""File inputs of the order tracker: signal files and rpm profiles.

Signals: WAV (its own rate; integer samples scaled to [-1, 1)), CSV/TXT
(comma, semicolon, tab or whitespace separated, optional header lines), NPY
(1-D, or 2-D samples x channels). Every problem is an :class:`InputError`
naming the file and the reason.
"""

from __future__ import annotations

import io
import os
import re

import numpy as np

from engine.errors import BadParameter, InputError, MissingParameter

__all__ = ["read_table", "read_signal", "read_rpm_profile"]


def read_table(path: str) -> np.ndarray:
    """Numeric table of a CSV/TXT file, shape (rows, columns).

    The delimiter is detected from the first data line (``;``, ``,``, tab or
    whitespace); leading lines that are not numeric are a header. A decimal
    comma is not supported (use ``;`` with a decimal point).
    """
    try:
        with open(path, "r", encoding="utf-8-sig", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    lines = text.splitlines()
    num = re.compile(r"^\s*[-+]?(\d|\.\d|nan|inf)", re.IGNORECASE)
    start = 0
    while start < len(lines) and (not lines[start].strip() or not num.match(lines[start])):
        start += 1
        if start > 50:
            break
    if start >= len(lines) or start > 50:
        raise InputError(f"{path}: no numeric data found")
    first = lines[start]
    delim = ";" if ";" in first else "," if "," in first else "\t" if "\t" in first else None
    try:
        arr = np.loadtxt(io.StringIO("\n".join(lines[start:])), delimiter=delim, dtype=float, ndmin=2)
    except ValueError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else "parse error"
        raise InputError(f"{path}: not a numeric table ({msg})") from None
    return arr


def read_signal(path: str, fs_hz: float | None = None) -> tuple[np.ndarray, float]:
    """All channels of a signal file and its sample rate.

    Parameters
    ----------
    path : str
        ``.wav``, ``.npy``, or a text table (``.csv``, ``.txt``, anything else).
    fs_hz : float, optional
        Sample rate; required unless the file carries one (WAV). Given for a
        WAV it must match the file's.

    Returns
    -------
    data : ndarray, shape (n, channels), float64
    fs_hz : float
    """
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".wav":
        from scipy.io import wavfile

        try:
            rate, data = wavfile.read(path)
        except (ValueError, OSError) as exc:
            raise InputError(f"{path}: not a readable WAV file ({exc})") from None
        if np.issubdtype(data.dtype, np.integer):
            info = np.iinfo(data.dtype)
            # uint8 WAV is offset binary; signed types are two's complement
            off = (info.max + 1) / 2.0 if info.min == 0 else 0.0
            data = (data.astype(float) - off) / (info.max + 1 - off)
        data = np.asarray(data, dtype=float)
        if fs_hz is not None and abs(float(fs_hz) - rate) > 1e-6 * rate:
            raise BadParameter(f"{path}: fs {fs_hz:g} contradicts the WAV rate {rate} Hz", param="fs")
        fs = float(rate)
    elif ext == ".npy":
        try:
            data = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(f"{path}: not a readable NPY file ({exc})") from None
        if not np.issubdtype(data.dtype, np.number):
            raise InputError(f"{path}: NPY array is not numeric ({data.dtype})")
        data = np.asarray(data, dtype=float)
        fs = fs_hz
    else:
        data = read_table(path)
        fs = fs_hz
    if fs is None:
        raise MissingParameter(f"{path}: the file has no sample rate", param="fs")
    if not (np.isfinite(fs) and fs > 0):
        raise InputError(f"{path}: sample rate must be positive, got {fs}")
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2:
        raise InputError(f"{path}: expected samples x channels, got shape {data.shape}")
    if data.shape[0] < data.shape[1] and data.shape[0] <= 16 and ext == ".npy":
        data = data.T  # channels x samples, as some tools save it
    return data, float(fs)


def read_rpm_profile(path: str) -> tuple[np.ndarray, np.ndarray]:
    """A speed profile file: two columns, time (s) and speed (rpm).

    Returns
    -------
    t_s : ndarray, shape (k,)
    rev_per_s : ndarray, shape (k,)
    """
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if path.lower().endswith(".npy"):
        try:
            arr = np.asarray(np.load(path, allow_pickle=False), dtype=float)
        except (ValueError, OSError) as exc:
            raise InputError(f"{path}: not a readable NPY file ({exc})") from None
    else:
        arr = read_table(path)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise InputError(f"{path}: rpm profile needs two columns (time s, speed rpm)")
    t, rpm = arr[:, 0], arr[:, 1]
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(rpm))):
        raise InputError(f"{path}: rpm profile contains NaN or infinity")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise InputError(f"{path}: time is not strictly increasing (row {i})")
    return t, rpm / 60.0
