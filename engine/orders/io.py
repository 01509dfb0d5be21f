"""File inputs of the order tracker: signal files, rpm profiles, tacho pulse times.

Every signal file becomes a :class:`SignalFile`: its channels (columns) with
their names where the file has names, and the sample rate where the file
states one. Formats, by extension:

- text tables (``.csv``, ``.tsv``, ``.txt``, anything else): ``;``, tab,
  ``,`` or whitespace separated; a header row gives the column names (lines
  before the first numeric one are a header, a leading ``#`` allowed);
  decimal commas (``1,5;2,25``) with a ``;``/tab/whitespace delimiter;
  a trailing delimiter; quoted fields; an empty cell is NaN (a column shorter
  than the others, e.g. tacho pulse times). A short or long row, or a field
  that is not a number, is an :class:`InputError` naming the file's line.
- WAV (its own rate; integer samples scaled to [-1, 1); one channel per
  WAV channel), NPY (1-D, or 2-D samples x channels).
- MATLAB ``.mat`` v4/v5/v7 (``scipy.io.loadmat``; variables by name, struct
  fields as ``rec.acc``, matrix columns as ``data[0]``), v7.3 (HDF5, read
  with h5py).
- HDF5 (``.h5``, ``.hdf5``, ``.hdf``; h5py): datasets by path (``acc``,
  ``run1/acc``; a unique last component is enough).
- TDMS (``.tdms``; npTDMS): channels as ``group/channel`` (a unique channel
  name is enough), fs from ``wf_increment``, t0 from ``wf_start_offset``.
- UFF/UNV (``.uff``, ``.unv``; pyuff): type 58 time responses, named by
  their ID line 1, fs from the abscissa increment.

h5py, npTDMS and pyuff are the optional extra ``ordertrack[formats]``; a
missing one is a one-line :class:`InputError` naming it.

A **time column** (named ``t``, ``time``, ``time_s``, ``t_s``, ``Time (s)``,
``t_ms`` ... or chosen with ``time_column``) gives the sample rate (from its
step; a non-uniform one is rejected) and the time of sample 0, and is never
analysed as a signal: choosing it as the signal is an error naming it.

Every problem is an :class:`InputError` (or a subclass naming the parameter)
naming the file and the reason.
"""

from __future__ import annotations

import importlib
import io
import os
import re
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from engine.errors import BadParameter, InputError, MissingParameter

__all__ = [
    "Channel",
    "SignalFile",
    "SignalChannel",
    "SpeedProfile",
    "read_signal_file",
    "column_index",
    "time_column_index",
    "signal_channel",
    "read_table",
    "read_signal",
    "read_rpm_profile",
    "read_speed_profile",
    "read_pulse_times",
    "split_file_column",
    "FORMATS_EXTRA",
]

#: The pip extra that holds the optional readers (h5py, nptdms, pyuff).
FORMATS_EXTRA = "ordertrack[formats]"
#: Header lines looked at before the first numeric line of a text table.
MAX_HEADER_LINES = 100
#: Relative agreement required between a given fs and the file's own (header values are exact;
#: a time column is printed with finite digits).
FS_TOLERANCE = {"exact": 1e-6, "time column": 1e-3}


# --- the file model ----------------------------------------------------------------------------


@dataclass
class Channel:
    """One channel (column, variable, dataset) of a signal file.

    Attributes
    ----------
    name : str or None
        The file's name for it (header, variable, dataset path, ``group/channel``,
        UFF ID line); None when the file has no names (WAV, NPY, a table without header).
    n : int
        Number of samples.
    fs_hz : float or None
        Its own sample rate when the file states one per channel (WAV, TDMS, UFF).
    t0_s : float
        Time of its sample 0, s, when the file states one (TDMS, UFF); else 0.
    fs_source : str or None
        Where ``fs_hz`` comes from (``"the WAV header"``, ``"wf_increment of rig/acc"`` ...).
    """

    name: str | None
    n: int
    fs_hz: float | None = None
    t0_s: float = 0.0
    fs_source: str | None = None
    _values: np.ndarray | None = field(default=None, repr=False)
    _load: Callable[[], np.ndarray] | None = field(default=None, repr=False)

    @property
    def x(self) -> np.ndarray:
        """The samples, shape (n,), float64 (read on first use for HDF5 and TDMS)."""
        if self._values is None:
            self._values = np.asarray(self._load(), dtype=float).reshape(-1)
        return self._values


@dataclass
class SignalFile:
    """All channels of a signal file.

    Attributes
    ----------
    path : str
    kind : str
        ``text``, ``wav``, ``npy``, ``mat``, ``hdf5``, ``tdms`` or ``uff``.
    channels : list of Channel
    fs_hz : float or None
        A rate the file states for every channel (a ``.mat``/HDF5 ``fs``
        variable or attribute); a channel's own ``fs_hz`` comes first.
    fs_source : str or None
        Where ``fs_hz`` comes from, for messages and the result's meta.
    """

    path: str
    kind: str
    channels: list[Channel]
    fs_hz: float | None = None
    fs_source: str | None = None
    _row_line: Callable[[int], int] | None = field(default=None, repr=False)

    @property
    def names(self) -> list[str | None]:
        return [c.name for c in self.channels]

    def label(self, i: int) -> str:
        """``2 'tacho'`` (index and name), or ``2`` for a file without names."""
        name = self.channels[i].name
        return f"{i} {name!r}" if name else str(i)

    def where(self, row: int) -> str:
        """Where sample ``row`` is in the file: ``line 57`` for a text table, else ``sample 57``."""
        return f"line {self._row_line(row)}" if self._row_line else f"sample {row}"

    def listing(self, limit: int = 12) -> str:
        """The columns for a message: ``0 't', 1 'acc', 2 'tacho'``."""
        k = len(self.channels)
        if not any(self.names):
            return f"0..{k - 1} (no names: the file has no header row)" if k > 1 else "0 (no name)"
        parts = [self.label(i) for i in range(min(k, limit))]
        return ", ".join(parts) + (f", ... ({k} in all)" if k > limit else "")


@dataclass(frozen=True)
class SignalChannel:
    """One channel ready to analyse: samples, rate and clock.

    Attributes
    ----------
    index : int
        Its column in the file (0-based).
    name : str or None
    x : ndarray, shape (n,)
    fs_hz : float
    t0_s : float
        Time of sample 0 on the signal clock, s (the time column's first time, else 0).
    fs_source : str
        ``"fs"`` (given), ``"the WAV header"``, ``"time column 't'"``, ``"wf_increment"`` ...
    time_column : str or None
        The time column's name (its index for a file without names) when it gave fs and t0_s.
    """

    index: int
    name: str | None
    x: np.ndarray
    fs_hz: float
    t0_s: float
    fs_source: str
    time_column: str | None = None


# --- names: time columns, speed units --------------------------------------------------------

_TIME_NAME = re.compile(r"^(?:t|time|zeit|temps|tiempo|tid|x_value)$")
_UNIT_SCALE_S = {"s": 1.0, "sec": 1.0, "secs": 1.0, "seconds": 1.0, "ms": 1e-3, "msec": 1e-3, "us": 1e-6,
                 "µs": 1e-6, "μs": 1e-6, "usec": 1e-6}
_UNIT_SUFFIX = re.compile(r"^(?P<base>.*?)\s*(?:\[(?P<b>[^\]]*)\]|\((?P<p>[^)]*)\)|[_ ](?P<s>[A-Za-zµμ/]+))$")
_RPM_UNITS = {"rpm", "u/min", "1/min", "r/min", "rev/min", "rev_per_min", "min^-1", "min-1", "/min", "upm"}
_REVS_UNITS = {"rev_per_s", "rev/s", "rps", "r/s", "hz", "1/s", "rev_s", "revs", "/s"}


def _split_unit(name: str) -> tuple[str, str | None]:
    """``"Time [ms]"`` -> ``("time", "ms")``; ``"t_s"`` -> ``("t", "s")``; ``"acc"`` -> ``("acc", None)``."""
    s = name.strip().lower()
    m = _UNIT_SUFFIX.match(s)
    if not m or not m.group("base"):
        return s, None
    unit = next(g for g in (m.group("b"), m.group("p"), m.group("s")) if g is not None)
    return m.group("base").strip(), unit.strip()


def _basename(name: str) -> str:
    """The last part of a path-like name (``run1/acc``, ``rec.acc`` -> ``acc``); a ``/`` or ``.``
    inside a unit in brackets (``speed [rev/s]``) does not split."""
    return re.split(r"[/.](?![^\[(]*[\])])", name.strip())[-1] if name else name


def _candidates(name: str) -> list[str]:
    """A column name, and its last part when it is path-like, lower case."""
    full = name.strip().lower()
    base = _basename(full)
    return [full] if base == full else [full, base]


def time_name_scale(name: str | None) -> float | None:
    """Seconds per unit of a column whose name says it is time (``t``, ``time_s``, ``Time [ms]`` ->
    1, 1, 1e-3); None for any other name."""
    if not name:
        return None
    for s in _candidates(name):
        if _TIME_NAME.match(s):
            return 1.0
        stem, unit = _split_unit(s)
        if unit is not None and _TIME_NAME.match(stem) and unit in _UNIT_SCALE_S:
            return _UNIT_SCALE_S[unit]
    return None


def _time_unit_scale(name: str | None) -> float:
    """Seconds per unit stated by a column name's unit suffix (``pulse_ms`` -> 1e-3); 1 without one."""
    if not name:
        return 1.0
    _, unit = _split_unit(_basename(name))
    return _UNIT_SCALE_S.get(unit or "", 1.0)


def speed_name_unit(name: str | None) -> str | None:
    """``"rpm"`` or ``"rev_per_s"`` when a column name states a speed unit (``rpm``, ``speed [rpm]``,
    ``speed_rpm``, ``u/min``, ``rev_per_s``, ``rps``, ``hz``, ``speed_hz`` ...), else None."""
    if not name:
        return None
    for s in _candidates(name):
        _, unit = _split_unit(s)
        for units, kind in ((_RPM_UNITS, "rpm"), (_REVS_UNITS, "rev_per_s")):
            if s in units or unit in units or any(s.endswith("_" + u) for u in units if "_" in u):
                return kind
    return None


# --- helpers ---------------------------------------------------------------------------------


def _optional(module: str, what: str, path: str):
    """Import an optional reader, or a one-line InputError naming the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        pip = {"nptdms": "npTDMS"}.get(module, module)
        raise InputError(f"{path}: reading {what} needs the Python package {pip}, which is not installed: "
                         f"pip install '{FORMATS_EXTRA}'") from None


#: names of scalar variables / attributes that state the sample rate (Hz) or the sample interval (s)
_FS_NAMES = {"fs", "fs_hz", "sample_rate", "samplerate", "sampling_rate", "sampling_frequency", "srate",
             "sample_rate_hz", "sampling_rate_hz", "rate"}
_DT_NAMES = {"dt", "dt_s", "ts", "sample_interval", "sampling_interval", "wf_increment", "increment"}
_T0_NAMES = {"t0", "t0_s", "wf_start_offset", "start_time_s"}


def _rate_from(name: str, value) -> float | None:
    """The sample rate a scalar named ``name`` states (an fs, or 1 / an interval), else None."""
    key = _basename(str(name)).strip().lower()
    try:
        v = float(np.asarray(value, dtype=float).reshape(-1)[0]) if np.size(value) == 1 else None
    except (TypeError, ValueError):
        return None
    if v is None or not np.isfinite(v) or v <= 0:
        return None
    if key in _FS_NAMES:
        return v
    if key in _DT_NAMES:
        return 1.0 / v
    return None


def _orient(a: np.ndarray) -> np.ndarray:
    """A numeric array as samples x channels: the longer dimension is samples (MATLAB saves a vector
    as 1 x n, v7.3 files transposed)."""
    a = np.squeeze(a)
    if a.ndim == 1:
        return a[:, None]
    return a.T if a.shape[0] < a.shape[1] else a


def _is_numeric(a) -> bool:
    return isinstance(a, np.ndarray) and (np.issubdtype(a.dtype, np.number) or a.dtype == bool) \
        and not np.issubdtype(a.dtype, np.complexfloating)


def _matrix_channels(name: str, a: np.ndarray) -> list[Channel]:
    """Channels of a numeric variable: itself when 1-D, ``name[j]`` per column of a matrix."""
    m = _orient(a)
    if m.shape[1] == 1:
        return [Channel(name, m.shape[0], _values=np.asarray(m[:, 0], dtype=float))]
    return [Channel(f"{name}[{j}]", m.shape[0], _values=np.asarray(m[:, j], dtype=float))
            for j in range(m.shape[1])]


def _snap_rate(fs: float) -> float:
    """A rate from a printed interval (UFF writes 6 significant digits: 1/51200 s reads back as
    51199.87 Hz): the nearest whole Hz when within that precision, else unchanged."""
    r = round(fs)
    return float(r) if r > 0 and abs(fs - r) <= 1e-5 * fs else fs


# --- text tables -----------------------------------------------------------------------------

_NUM_START = re.compile(r'^\s*"?[-+]?(\d|[.,]\d|nan\b|inf)', re.IGNORECASE)


@dataclass
class _Text:
    data: np.ndarray  # rows x columns
    names: list[str | None]
    row_line: Callable[[int], int]


def _fields(line: str, delim: str | None, trailing: bool) -> list[str]:
    parts = line.split() if delim is None else line.split(delim)
    if trailing and delim is not None and parts and not parts[-1].strip():
        parts = parts[:-1]
    return [p.strip().strip('"').strip() for p in parts]


def _parse_text(path: str) -> _Text:
    try:
        with open(path, "r", encoding="utf-8-sig", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    lines = text.splitlines()
    start = 0
    while start < len(lines) and start <= MAX_HEADER_LINES and not (lines[start].strip()
                                                                    and _NUM_START.match(lines[start])):
        start += 1
    if start >= len(lines) or start > MAX_HEADER_LINES:
        raise InputError(f"{path}: no numeric data found")
    first = lines[start]
    # ';' and tab before ',' so that a ',' next to them is a decimal comma
    delim = ";" if ";" in first else "\t" if "\t" in first else "," if "," in first else None
    if delim == "," and any(len(f.split()) > 1 for f in first.split(",")):
        delim = None  # "0 1,5 2,25": whitespace between the fields, a decimal comma in them
    trailing = delim is not None and first.rstrip(" \r").endswith(delim)
    ncols = len(_fields(first, delim, trailing))
    body = "\n".join(lines[start:])
    decimal_comma = delim != "," and "," in body
    names: list[str | None] = [None] * ncols
    # the names: the first header line with one field per column, a line that is not a "#" comment
    # first (numpy's savetxt writes "# t,acc"; a DAQ writes "# exported by ..." above its names)
    header = [(ln.lstrip().startswith("#"), _fields(ln.lstrip().lstrip("#"), delim, trailing))
              for ln in lines[:start] if ln.strip()]
    fits = [(comment, f) for comment, f in header if len(f) == ncols and any(f)]
    if fits:
        names = [v or None for v in min(fits, key=lambda cf: cf[0])[1]]

    plain = "\n\n" not in body and "#" not in body and not body.startswith("\n")
    row_line = (lambda i: start + i + 1) if plain else _row_line_map(lines, start)
    fast = body
    if trailing:
        fast = re.sub(re.escape(delim) + r"[ \t]*$", "", fast, flags=re.MULTILINE)
    if decimal_comma:
        fast = fast.replace(",", ".")
    try:
        arr = np.loadtxt(io.StringIO(fast), delimiter=delim, dtype=float, ndmin=2, quotechar='"')
        if arr.shape[1] == ncols:
            return _Text(arr, names, row_line)
    except ValueError:
        pass
    return _Text(_parse_slow(path, lines, start, delim, trailing, ncols, decimal_comma, names), names, row_line)


def _row_line_map(lines: list[str], start: int) -> Callable[[int], int]:
    """Data row -> file line (1-based) of a table with blank or comment lines among its rows."""
    rows = np.array([j + 1 for j in range(start, len(lines))
                     if lines[j].strip() and not lines[j].lstrip().startswith("#")], dtype=np.int64)
    return lambda i: int(rows[i]) if 0 <= i < rows.size else start + i + 1


def _parse_slow(path, lines, start, delim, trailing, ncols, decimal_comma, names) -> np.ndarray:
    """Line by line, when the fast parser refused: empty cells become NaN, and the first row that
    is short, long or not numeric is reported with its line number."""
    rows = []
    for j in range(start, len(lines)):
        ln = lines[j]
        if not ln.strip() or ln.lstrip().startswith("#"):
            continue
        f = _fields(ln, delim, trailing)
        while len(f) > ncols and not f[-1]:  # a trailing delimiter on some lines only
            f.pop()
        if len(f) != ncols:
            kind = "short" if len(f) < ncols else "long"
            last = " (the last row: is the file cut off?)" if all(
                not s.strip() or s.lstrip().startswith("#") for s in lines[j + 1:]) else ""
            raise InputError(f"{path}: not a numeric table (line {j + 1}: {len(f)} field(s), the table has "
                             f"{ncols}: a {kind} row{last})")
        row = []
        for k, v in enumerate(f):
            if not v:
                row.append(np.nan)
                continue
            try:
                row.append(float(v.replace(",", ".") if decimal_comma else v))
            except ValueError:
                col = f"column {k}" + (f" ({names[k]!r})" if names[k] else "")
                raise InputError(f"{path}: not a numeric table (line {j + 1}, {col}: {v[:40]!r} is not a "
                                 f"number)") from None
        rows.append(row)
    return np.asarray(rows, dtype=float).reshape(-1, ncols)


def _read_text(path: str) -> SignalFile:
    t = _parse_text(path)
    chans = [Channel(t.names[j], t.data.shape[0], _values=t.data[:, j]) for j in range(t.data.shape[1])]
    return SignalFile(path, "text", chans, _row_line=t.row_line)


def read_table(path: str) -> np.ndarray:
    """Numeric table of a text file, shape (rows, columns).

    The delimiter is detected from the first data line (``;``, tab, ``,`` or
    whitespace); leading lines that are not numeric are a header. With a
    ``;``, tab or whitespace delimiter a ``,`` is a decimal comma. A trailing
    delimiter is ignored, an empty cell is NaN; a short or long row, or a
    field that is not a number, is an :class:`InputError` naming its line.
    """
    return _parse_text(path).data


# --- binary formats --------------------------------------------------------------------------


def _read_wav(path: str) -> SignalFile:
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
    data = data[:, None] if data.ndim == 1 else data
    chans = [Channel(None, data.shape[0], float(rate), fs_source="the WAV header", _values=data[:, j])
             for j in range(data.shape[1])]
    return SignalFile(path, "wav", chans, float(rate), "the WAV header")


def _read_npy(path: str) -> SignalFile:
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise InputError(f"{path}: not a readable NPY file ({exc})") from None
    if not np.issubdtype(data.dtype, np.number):
        raise InputError(f"{path}: NPY array is not numeric ({data.dtype})")
    data = np.asarray(data, dtype=float)
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2:
        raise InputError(f"{path}: expected samples x channels, got shape {data.shape}")
    if data.shape[0] < data.shape[1] and data.shape[0] <= 16:
        data = data.T  # channels x samples, as some tools save it
    return SignalFile(path, "npy", [Channel(None, data.shape[0], _values=data[:, j]) for j in range(data.shape[1])])


def _read_mat(path: str) -> SignalFile:
    from scipy.io import loadmat

    try:
        m = loadmat(path, simplify_cells=True)
    except NotImplementedError:  # scipy: "Please use HDF reader for matlab v7.3 files"
        if not _is_hdf5_file(path):
            raise InputError(f"{path}: not a MATLAB file scipy can read") from None
        return _read_hdf5(path, matlab=True)
    except Exception as exc:  # scipy's parser fails in many ways on foreign bytes
        raise InputError(f"{path}: not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    chans: list[Channel] = []
    rates: list[tuple[float, str]] = []

    def walk(name: str, v) -> None:
        if isinstance(v, dict):  # a struct: its fields as name.field
            for k, sub in v.items():
                walk(f"{name}.{k}", sub)
            return
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = np.asarray(float(v))
        if not _is_numeric(v):
            return  # strings, cells, objects
        if v.size == 1:
            r = _rate_from(name, v)
            if r is not None:
                rates.append((r, f"variable {name!r}"))
            return
        if np.squeeze(v).ndim <= 2:
            chans.extend(_matrix_channels(name, v))

    for k, v in m.items():
        if not k.startswith("__"):
            walk(k, v)
    return _binary_file(path, "mat", chans, rates, "MATLAB variables")


def _is_hdf5_file(path: str) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(2048 + 8)
    # the HDF5 signature at 0 or a power-of-two user block (512 for MATLAB v7.3)
    return any(head[o:o + 8] == b"\x89HDF\r\n\x1a\n" for o in (0, 512, 1024, 2048))


def _read_hdf5(path: str, matlab: bool = False) -> SignalFile:
    what = "a MATLAB v7.3 file (HDF5)" if matlab else "HDF5"
    h5py = _optional("h5py", what, path)
    chans: list[Channel] = []
    rates: list[tuple[float, str]] = []
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None

    def loader(ds_name: str, j: int | None, transposed: bool):
        def load():
            with h5py.File(path, "r") as g:
                ds = g[ds_name]
                if j is not None and ds.ndim == 2:  # read that column only
                    return ds[j, :] if transposed else ds[:, j]
                a = np.squeeze(np.asarray(ds[()]))
            return a if j is None else (a.T if transposed else a)[:, j]
        return load

    with f:
        for k, v in f.attrs.items():
            r = _rate_from(k, v)
            if r is not None:
                rates.append((r, f"attribute {k!r}"))

        def visit(name: str, obj) -> None:
            if not isinstance(obj, h5py.Dataset) or name.startswith("#"):
                return  # groups; MATLAB's #refs# and #subsystem#
            if matlab and obj.attrs.get("MATLAB_class", b"double") in (b"char", b"cell", b"logical", b"struct"):
                return
            if obj.dtype.kind not in "iuf":
                return
            shown = name.replace("/", ".") if matlab else name  # MATLAB struct fields as in v5 files
            if obj.size == 1:
                r = _rate_from(shown, obj[()])
                if r is not None:
                    rates.append((r, f"dataset {shown!r}"))
                return
            shape = tuple(s for s in obj.shape if s != 1)
            if len(shape) > 2 or not shape:
                return
            ch_fs = None
            for k, v in obj.attrs.items():
                ch_fs = ch_fs or _rate_from(k, v)
            t0 = next((float(np.asarray(v).reshape(-1)[0]) for k, v in obj.attrs.items()
                       if str(k).lower() in _T0_NAMES and np.size(v) == 1), 0.0)
            kw = dict(fs_hz=ch_fs, t0_s=t0, fs_source=f"the attribute of dataset {shown!r}" if ch_fs else None)
            if len(shape) == 1:
                chans.append(Channel(shown, shape[0], _load=loader(name, None, False), **kw))
                return
            transposed = shape[0] < shape[1]
            n, k = (shape[1], shape[0]) if transposed else shape
            chans.extend(Channel(f"{shown}[{j}]", n, _load=loader(name, j, transposed), **kw) for j in range(k))

        f.visititems(visit)
    return _binary_file(path, "hdf5", chans, rates, "HDF5 datasets")


def _read_tdms(path: str) -> SignalFile:
    nptdms = _optional("nptdms", "TDMS", path)
    chans: list[Channel] = []
    try:
        f = nptdms.TdmsFile.open(path)  # metadata only; channel data read on first use
    except Exception as exc:  # npTDMS raises ValueError, KeyError, struct.error on foreign bytes
        raise InputError(f"{path}: not a readable TDMS file ({type(exc).__name__}: {exc})") from None

    def loader(group: str, channel: str):
        def load():
            with nptdms.TdmsFile.open(path) as g:
                return g[group][channel][:]
        return load

    rates: list[tuple[float, str]] = []
    with f:
        for k, v in f.properties.items():
            r = _rate_from(k, v)
            if r is not None:
                rates.append((r, f"property {k!r}"))
        for g in f.groups():
            for c in g.channels():
                try:
                    if not np.issubdtype(np.dtype(c.dtype), np.number) or len(c) == 0:
                        continue  # timestamps, strings, empty channels
                except TypeError:
                    continue
                props = c.properties
                inc = props.get("wf_increment")
                fs = 1.0 / float(inc) if inc is not None and float(inc) > 0 else None
                t0 = props.get("wf_start_offset", 0.0)
                chans.append(Channel(f"{g.name}/{c.name}", len(c), fs, float(t0) if fs else 0.0,
                                     fs_source=f"wf_increment of {g.name}/{c.name}" if fs else None,
                                     _load=loader(g.name, c.name)))
    return _binary_file(path, "tdms", chans, rates, "TDMS channels")


def _read_uff(path: str) -> SignalFile:
    pyuff = _optional("pyuff", "UFF/UNV", path)
    try:
        uff = pyuff.UFF(path)
        types = np.asarray(uff.get_set_types())
        idx = np.flatnonzero(types == 58)
        sets = uff.read_sets(list(idx)) if idx.size else []
    except Exception as exc:  # pyuff raises bare Exceptions on foreign text
        raise InputError(f"{path}: not a readable UFF file ({type(exc).__name__}: {exc})") from None
    sets = [sets] if isinstance(sets, dict) else list(sets)
    chans: list[Channel] = []
    other = 0
    for s in sets:
        data = np.asarray(s.get("data"))
        if int(s.get("func_type", 0)) != 1 or np.iscomplexobj(data):  # 1: time response
            other += 1
            continue
        name = str(s.get("id1", "")).strip()
        if not name or name.upper() == "NONE":
            name = f"{s.get('rsp_node')}:{s.get('rsp_dir')}"
        if int(s.get("abscissa_spacing", 1)):
            fs, t0 = _snap_rate(1.0 / float(s["abscissa_inc"])), float(s.get("abscissa_min", 0.0))
        else:  # uneven abscissa: its times must still be uniform
            x = np.asarray(s["x"], dtype=float)
            fs, t0 = _fs_from_times(x, f"the abscissa of {name!r}", lambda i: f"sample {i}", path)
        chans.append(Channel(name, data.size, fs, t0, fs_source=f"the abscissa increment of {name!r}",
                             _values=np.asarray(data, dtype=float)))
    if not chans:
        raise InputError(f"{path}: no time-response data (UFF type 58, function type 1) in the file"
                         + (f" ({other} other type 58 set(s): spectra or FRFs)" if other else ""))
    names = [c.name for c in chans]
    for c in chans:  # several sets with one ID line: numbered in file order (name#0, name#1, ...)
        if names.count(c.name) > 1:
            c.name = f"{c.name}#{names[:chans.index(c)].count(c.name)}"
    return SignalFile(path, "uff", chans)


def _binary_file(path: str, kind: str, chans: list[Channel], rates, what: str) -> SignalFile:
    if not chans:
        raise InputError(f"{path}: no numeric {what} with more than one sample")
    fs, src = (rates[0][0], rates[0][1]) if rates else (None, None)
    return SignalFile(path, kind, chans, fs, src)


_READERS = {".wav": _read_wav, ".npy": _read_npy, ".mat": _read_mat, ".h5": _read_hdf5, ".hdf5": _read_hdf5,
            ".hdf": _read_hdf5, ".he5": _read_hdf5, ".tdms": _read_tdms, ".uff": _read_uff, ".unv": _read_uff}


def read_signal_file(path: str) -> SignalFile:
    """All channels of a signal file (format by extension; see the module docstring).

    Raises
    ------
    InputError
        The file is missing or unreadable, or its format needs an optional
        package that is not installed (the message names the extra).
    """
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    sf = _READERS.get(ext, _read_text)(path)
    if not sf.channels:
        raise InputError(f"{path}: no channels")
    return sf


# --- choosing channels -----------------------------------------------------------------------


def column_index(sf: SignalFile, spec: int | str, param: str = "column") -> int:
    """The 0-based channel of ``sf`` that ``spec`` names: an index (an int or a string of digits)
    or a name (exact, then ignoring case; for paths such as ``group/channel`` a unique last part is
    enough). :class:`BadParameter` naming ``param`` otherwise, with the file's columns."""
    what = param.replace("_", " ")
    k = len(sf.channels)
    if isinstance(spec, (int, np.integer)) or (isinstance(spec, str) and spec.strip().isdigit()):
        i = int(spec)
        if not 0 <= i < k:
            raise BadParameter(f"{what} {i}: {sf.path} has {k} column(s) (its columns: {sf.listing()})", param=param)
        return i
    name = str(spec).strip()
    names = sf.names
    if not any(names):
        raise BadParameter(f"{what} {name!r}: {sf.path} has no column names (a header row); give a 0-based "
                           f"index (its columns: {sf.listing()})", param=param)
    for match in (lambda n: n == name, lambda n: n.casefold() == name.casefold(),
                  lambda n: _basename(n).casefold() == name.casefold()):
        hits = [i for i, n in enumerate(names) if n and match(n)]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise BadParameter(f"{what} {name!r}: {sf.path} has {len(hits)} columns of that name "
                               f"({', '.join(sf.label(i) for i in hits)}); give the index or the full name",
                               param=param)
    raise BadParameter(f"{what} {name!r}: {sf.path} has no column of that name (its columns: {sf.listing()})",
                       param=param)


def time_column_index(sf: SignalFile, spec: int | str | None = None) -> int | None:
    """The time column: ``spec`` when given, else the first column whose name says time (``t``,
    ``time``, ``time_s``, ``t_s``, ``Time [ms]`` ...); None when there is none."""
    if spec is not None:
        return column_index(sf, spec, "time_column")
    return next((i for i, c in enumerate(sf.channels) if time_name_scale(c.name) is not None), None)


def _fs_from_times(t_s: np.ndarray, what: str, where: Callable[[int], str], path: str) -> tuple[float, float]:
    """Sample rate and the time of sample 0 from a column of sample times (s).

    The step is checked against the median step: every step within 0.5..1.5 of it and every time
    within half a step of the uniform grid (a gap, a repeated time or a rate change fails). The
    rate is that of the least-squares grid (more exact than one rounded step).
    """
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        raise InputError(f"{path}: {what} has {t.size} sample(s)")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(f"{path}: {what} is empty or NaN at {where(int(bad[0]))}")
    dt = np.diff(t)
    med = float(np.median(dt))
    if not med > 0:
        raise InputError(f"{path}: {what} does not increase (median step {med:.4g}): not sample times")
    off = np.flatnonzero((dt < 0.5 * med) | (dt > 1.5 * med))
    if off.size:
        j = int(off[0])
        raise InputError(f"{path}: {what} is not uniform: it steps {dt[j]:.6g} s from {where(j)} to the next "
                         f"row, its median step is {med:.6g} s (a gap, a repeated time or a rate change); "
                         f"resample it, or give fs and a column without times")
    i = np.arange(t.size, dtype=float)
    slope, icpt = np.polyfit(i, t, 1)
    resid = t - (icpt + slope * i)
    worst = int(np.argmax(np.abs(resid)))
    if abs(resid[worst]) > 0.5 * slope:
        raise InputError(f"{path}: {what} is not uniform: at {where(worst)} it is {resid[worst] / slope:+.2f} "
                         f"samples off the uniform grid of step {slope:.6g} s (a rate change or drift)")
    return 1.0 / slope, float(icpt)


def signal_channel(
    sf: SignalFile,
    column: int | str | None = None,
    *,
    fs_hz: float | None = None,
    time_column: int | str | None = None,
    exclude: tuple[int, ...] = (),
    param: str = "column",
) -> SignalChannel:
    """One channel of ``sf`` with its sample rate and clock, ready to analyse.

    Parameters
    ----------
    column : int or str, optional
        Index or name (:func:`column_index`). None: the first column that is
        neither the time column nor in ``exclude``.
    fs_hz : float, optional
        Sample rate, Hz: required when the file states none; when it does
        (a WAV header, ``wf_increment``, an ``fs`` variable, a time column)
        it must agree (:class:`BadParameter` ``fs`` otherwise).
    time_column : int or str, optional
        The column of sample times; default: one named as time
        (:func:`time_column_index`). It gives fs and the time of sample 0
        when the channel has no rate of its own; choosing it as ``column``
        is a :class:`BadParameter`.
    param : str
        The parameter ``column`` stands for in messages (``column``, ``tacho_column``).

    Returns
    -------
    SignalChannel
    """
    ti = time_column_index(sf, time_column)
    what = param.replace("_", " ")
    if column is None:
        free = [i for i in range(len(sf.channels)) if i != ti and i not in exclude]
        if not free:
            raise BadParameter(f"{what}: {sf.path} has no signal column besides the time column "
                               f"{sf.label(ti)} (its columns: {sf.listing()})", param=param)
        i = free[0]
    else:
        i = column_index(sf, column, param)
    if i == ti:
        others = ", ".join(sf.label(j) for j in range(len(sf.channels)) if j != ti) or "none"
        raise BadParameter(f"{what} {column!r}: column {sf.label(i)} of {sf.path} is its time column (it gives "
                           f"the sample times, not a signal); choose a signal column: {others}", param=param)
    fs, t0, src, tcol = _channel_rate(sf, i, fs_hz, ti)
    x = sf.channels[i].x
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        kind = "empty or NaN" if sf.kind == "text" else "NaN or infinite"
        raise InputError(f"{sf.path}: {what} {sf.label(i)} is {kind} at {sf.where(int(bad[0]))}")
    return SignalChannel(i, sf.channels[i].name, x, fs, t0, src, tcol)


def _channel_rate(sf: SignalFile, i: int, fs_hz: float | None, ti: int | None) -> tuple[float, float, str, str | None]:
    """Sample rate (Hz), time of sample 0 (s), where the rate comes from, and the time column used
    (None) of channel ``i``: its own rate, else the file's, else the time column ``ti`` (when as
    long), else ``fs_hz``; a given ``fs_hz`` must agree with the file's."""
    ch = sf.channels[i]
    t0, tcol = ch.t0_s, None
    file_fs, src, tol = None, None, FS_TOLERANCE["exact"]
    if ch.fs_hz is not None:
        file_fs, src = ch.fs_hz, ch.fs_source or "the file"
    elif sf.fs_hz is not None:
        file_fs, src = sf.fs_hz, sf.fs_source or "the file"
    elif ti is not None and ti != i and sf.channels[ti].n == ch.n:
        tc = sf.channels[ti]
        tcol = tc.name or str(ti)
        scale = time_name_scale(tc.name) or 1.0
        file_fs, t0 = _fs_from_times(tc.x * scale, f"time column {sf.label(ti)}", sf.where, sf.path)
        src, tol = f"time column {tcol!r}", FS_TOLERANCE["time column"]
    if fs_hz is not None and file_fs is not None and abs(float(fs_hz) - file_fs) > tol * file_fs:
        raise BadParameter(f"{sf.path}: fs {float(fs_hz):g} contradicts {src} ({file_fs:.8g} Hz)", param="fs")
    fs = file_fs if file_fs is not None else fs_hz
    if fs is None:
        raise MissingParameter(f"{sf.path}: the file has no sample rate (no time column, no fs)", param="fs")
    fs = float(fs)
    if not (np.isfinite(fs) and fs > 0):
        raise InputError(f"{sf.path}: sample rate must be positive, got {fs}")
    return fs, float(t0), (src if file_fs is not None else "fs"), tcol


def read_signal(path: str, fs_hz: float | None = None) -> tuple[np.ndarray, float]:
    """All channels of a signal file and its sample rate.

    Parameters
    ----------
    path : str
        Any format of :func:`read_signal_file`.
    fs_hz : float, optional
        Sample rate; required unless the file carries one (WAV, a time
        column, ...). Given for such a file it must match the file's.

    Returns
    -------
    data : ndarray, shape (n, channels), float64
        Every column, the time column too (:func:`signal_channel` picks one).
    fs_hz : float
    """
    sf = read_signal_file(path)
    lengths = {c.n for c in sf.channels}
    if len(lengths) > 1:
        raise InputError(f"{path}: its channels differ in length ({sorted(lengths)}); choose one by name")
    ti = time_column_index(sf)
    first = next((i for i in range(len(sf.channels)) if i != ti), 0)
    fs, _, _, _ = _channel_rate(sf, first, fs_hz, ti)
    return np.column_stack([c.x for c in sf.channels]), fs


# --- speed inputs ----------------------------------------------------------------------------


def split_file_column(spec: str) -> tuple[str, str | None]:
    """``"rec.csv:tacho_times"`` -> ``("rec.csv", "tacho_times")``; a path that exists as given (or
    without a column, e.g. ``C:\\data\\rec.csv``) is kept whole."""
    if os.path.exists(spec) or ":" not in spec:
        return spec, None
    path, col = spec.rsplit(":", 1)
    if not path or (len(path) == 1 and path.isalpha() and col.startswith(("\\", "/"))):
        return spec, None  # a drive letter
    return path, col or None


@dataclass(frozen=True)
class SpeedProfile:
    """A speed profile read from a file.

    Attributes
    ----------
    t_s : ndarray, shape (k,)
        Times, s, strictly increasing.
    rev_per_s : ndarray, shape (k,)
        Speed, rev/s.
    unit : str
        ``"rpm"`` or ``"rev_per_s"``: the unit of the file's column.
    unit_from : str
        Why that unit: its column name, or the default (rpm) for a name without one.
    column : str
        The speed column's label.
    """

    t_s: np.ndarray
    rev_per_s: np.ndarray
    unit: str
    unit_from: str
    column: str


def read_speed_profile(path: str, column: int | str | None = None) -> SpeedProfile:
    """A speed profile file: a time column and a speed column.

    The time column is the one named as time (else column 0; a unit such as
    ``t_ms`` or ``time [ms]`` is honoured). The speed column is ``column``,
    else the first whose name states a speed unit, else (two columns) the
    other one. Its unit comes from its name: ``rpm``, ``speed [rpm]``,
    ``u/min`` are rpm; ``rev_per_s``, ``rps``, ``hz``, ``speed_hz`` are rev/s;
    a name without a unit (or no header) is rpm. Any format of
    :func:`read_signal_file`; the times need not be uniform.
    """
    sf = read_signal_file(path)
    if len(sf.channels) < 2:
        raise InputError(f"{path}: a speed profile needs two columns (time s, speed rpm or rev/s)")
    ti = time_column_index(sf)
    ti = 0 if ti is None else ti
    if column is not None:
        si = column_index(sf, column, "rpm_column")
    else:
        named = [i for i, c in enumerate(sf.channels) if i != ti and speed_name_unit(c.name)]
        if named:
            si = named[0]
        elif len(sf.channels) == 2:
            si = 1 - ti
        else:
            raise BadParameter(f"{path}: which column is the speed? none is named rpm, rev_per_s, rps or hz "
                               f"(its columns: {sf.listing()}); give FILE:COLUMN", param="rpm_column")
    if si == ti:
        raise BadParameter(f"{path}: column {sf.label(si)} is the time column, not a speed", param="rpm_column")
    tch, sch = sf.channels[ti], sf.channels[si]
    if tch.n != sch.n:
        raise InputError(f"{path}: the time ({tch.n}) and speed ({sch.n}) columns differ in length")
    t = tch.x * (time_name_scale(tch.name) or _time_unit_scale(tch.name))
    v = sch.x
    bad = np.flatnonzero(~(np.isfinite(t) & np.isfinite(v)))
    if bad.size:
        raise InputError(f"{path}: rpm profile contains NaN or infinity (or an empty cell) at {sf.where(int(bad[0]))}")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise InputError(f"{path}: time is not strictly increasing (row {i}, {sf.where(i)})")
    unit = speed_name_unit(sch.name)
    unit_from = f"column name {sch.name!r}" if unit else "default (the column name states no unit)"
    unit = unit or "rpm"
    return SpeedProfile(t, v / 60.0 if unit == "rpm" else v.copy(), unit, unit_from, sch.name or str(si))


def read_rpm_profile(path: str, column: int | str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A speed profile file (see :func:`read_speed_profile`): time (s) and speed.

    Returns
    -------
    t_s : ndarray, shape (k,)
    rev_per_s : ndarray, shape (k,)
    """
    p = read_speed_profile(path, column)
    return p.t_s, p.rev_per_s


def read_pulse_times(path: str, column: int | str | None = None) -> tuple[np.ndarray, str]:
    """Tacho pulse (event) times from a file: a list, or one column of a table.

    ``column``: index or name; default the file's only column (or its only
    column that is not a time column). Values in s (``_ms``/``[ms]`` in the
    name: ms). Empty cells or NaN after the last time are a column shorter
    than the others and are dropped; one before it is an error, and so are
    times that do not increase (both with the file's line).

    Returns
    -------
    t_pulse_s : ndarray, shape (p,)
    label : str
        The column's name or index, for the result's meta.
    """
    sf = read_signal_file(path)
    if column is not None:
        i = column_index(sf, column, "pulse_times")
    elif len(sf.channels) == 1:
        i = 0
    else:
        ti = time_column_index(sf)
        rest = [j for j in range(len(sf.channels)) if j != ti]
        if len(rest) != 1:
            raise BadParameter(f"pulse times: {path} has {len(sf.channels)} columns; say which holds the pulse "
                               f"times with FILE:COLUMN (its columns: {sf.listing()})", param="pulse_times")
        i = rest[0]
    ch = sf.channels[i]
    t = ch.x * _time_unit_scale(ch.name)
    ok = np.isfinite(t)
    if not ok.any():
        raise InputError(f"{path}: pulse times column {sf.label(i)} is empty")
    last = int(np.flatnonzero(ok)[-1])
    hole = np.flatnonzero(~ok[: last + 1])
    if hole.size:
        raise InputError(f"{path}: pulse times column {sf.label(i)} is empty or NaN at {sf.where(int(hole[0]))}, "
                         f"before its last time")
    t = t[: last + 1]
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        j = int(back[0]) + 1
        raise InputError(f"{path}: pulse times are not strictly increasing at {sf.where(j)} "
                         f"({t[j - 1]:.9g} s then {t[j]:.9g} s); pulse times are event times in s (a sampled "
                         f"tacho signal is a tacho column)")
    return t, ch.name or str(i)
