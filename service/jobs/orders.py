"""The order-spectrum job: a signal file and :class:`~engine.orders.models.OrderParams`
-> the spectrum JSON, its plot and (on request) the angle-domain signal.

``ordertrack orders`` calls :func:`run` with the user's paths; the worker calls
:func:`run_job` for a stored order job, whose IAS speed source (a video job's
result) the API copied next to it at submission (:func:`speed_result_path`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from engine.errors import BadParameter, InputError
from engine.orders.models import IasSpeed, OrderParams, TachoSpeed

from .base import PLOT_LOCK, JobRun, Progress, no_progress, publish, write_text

#: Steps of an order job's progress: read the signal, analyse, write.
STEPS = 3
#: one analysis in the worker's process (no chunks for an executor)
CHUNKED = False
#: A stored order job's waveform table, next to its result.json.
WAVEFORM_CSV = "waveform.csv"


def n_tasks(params: dict, n_frames: int) -> int:
    """An order analysis is one task."""
    return 1


@dataclass(frozen=True)
class OrderOutputs:
    """The files to write (None: not wanted)."""

    result: str | None = None  # the spectrum JSON
    plot: str | None = None  # the spectrum (and rpm-order map), PNG
    angle: str | None = None  # the angle-domain signal (angle rev, t s, x): .npy, else CSV
    tracks_csv: str | None = None  # the order tracks versus time (t_s, rpm, amplitude and phase per order), CSV
    speed_csv: str | None = None  # the derived speed versus time (t_s, rev_per_s, rpm), CSV
    waveform_csv: str | None = None  # the reconstructed orders versus time (t_s, one column per order), CSV
    waterfall: str | None = None  # the maps as waterfalls, PNG
    bode: str | None = None  # the order tracks' amplitude and phase against rpm, PNG
    polar: str | None = None  # the order tracks as polar (Nyquist) plots, PNG


def speed_result_path(jobs_dir: str, job_id: str) -> str:
    """An order job's copy of the video result it takes its speed from (made at submission)."""
    return os.path.join(jobs_dir, job_id, "speed_result.json")


def read_input(signal: str):
    """The channels of a signal file (:class:`~engine.orders.io.SignalFile`); every failure is an InputError."""
    from engine.orders.io import read_signal_file

    return _as_input_error(read_signal_file, signal)


def _as_input_error(fn, *args, **kw):
    """``fn(*args, **kw)``, a parser's failure on hostile bytes (h5py, npTDMS, pyuff raise their own
    types) becoming a bad input, not a crash."""
    try:
        return fn(*args, **kw)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"the signal cannot be read ({type(exc).__name__}: {exc})") from None


def select_channels(sf, params: OrderParams, *, column_given: bool = True):
    """The signal channels and (for a tacho speed source) the tacho channel of ``sf``.

    ``params.columns`` (several) or ``params.column``; ``column_given`` False: ``params.column``
    was left at its default, so the signal is the first column that is neither the time column
    nor the tacho column. Returns ``(signals, tacho)``: a list of
    :class:`~engine.orders.io.SignalChannel` (one unless ``columns``) and the tacho's (None
    without a tacho source). Several channels must share their rate, length and clock.
    """
    from engine.orders.io import column_index, signal_channel

    tacho_i = None
    if isinstance(params.speed, TachoSpeed):
        tacho_i = column_index(sf, params.speed.tacho_column, "tacho_column")
    specs = params.columns or [params.column if column_given else None]
    sigs = [_as_input_error(signal_channel, sf, spec, fs_hz=params.fs, time_column=params.time_column,
                            exclude=() if tacho_i is None else (tacho_i,), param="columns" if params.columns
                            else "column") for spec in specs]
    _check_same_clock(sf, sigs)
    tacho = None
    if tacho_i is not None:
        # a channel with a rate of its own (TDMS, UFF) keeps it; fs is the signal's
        own = sf.channels[tacho_i].fs_hz is not None
        tacho = _as_input_error(signal_channel, sf, tacho_i, fs_hz=None if own else params.fs,
                                time_column=params.time_column, param="tacho_column")
    return sigs, tacho


def _check_same_clock(sf, sigs) -> None:
    """Several channels of one run share the shaft's segments, so their samples must line up."""
    seen = {}
    for s in sigs:
        if s.index in seen:
            raise BadParameter(f"columns: {sf.label(s.index)} is given twice", param="columns")
        seen[s.index] = s
        first = sigs[0]
        if (s.fs_hz, s.x.size, s.t0_s) != (first.fs_hz, first.x.size, first.t0_s):
            raise BadParameter(
                f"columns: {sf.label(s.index)} ({s.fs_hz:g} Hz, {s.x.size} samples from {s.t0_s:g} s) and "
                f"{sf.label(first.index)} ({first.fs_hz:g} Hz, {first.x.size} samples from {first.t0_s:g} s) do not "
                "line up: analyse them in separate runs", param="columns")


def channel_key(sig) -> str:
    """A channel's key in the result's ``channels``: its name, else its index."""
    return sig.name if sig.name else str(sig.index)


def run(signal: str, params: OrderParams, outputs: OrderOutputs = OrderOutputs(), *,
        progress: Progress | None = None, track_result: bytes | str | None = None,
        signal_name: str | None = None, meta: dict | None = None, max_analysis_bytes: int | None = None):
    """Order spectrum of ``signal`` (column ``params.column``, or each of ``params.columns``);
    writes ``outputs`` and returns the :class:`~engine.orders.analysis.OrderAnalysis` (of the
    first column; the others are in its result's ``channels``).

    ``track_result``: the IAS speed source's result JSON when the caller resolved it (the
    service); otherwise ``params.speed.path`` is read. ``signal_name`` goes into
    ``meta.signal``, ``meta`` into the result's meta. ``max_analysis_bytes``: the memory
    budget of each channel's analysis (a :class:`~engine.errors.BadParameter` naming the
    parameter when its estimate is over it, before it allocates). ``params.column`` left
    unset (not in ``model_fields_set``) means the first column that is neither time nor tacho.
    """
    from engine.orders.analysis import analyse_orders, shaft_from_params
    from engine.orders.models import ChannelSpectrum

    progress = progress or no_progress
    check_outputs_need(params, outputs)  # before the work, not after it
    progress(0, STEPS)
    sf = read_input(signal)
    sigs, tacho = select_channels(sf, params, column_given="column" in params.model_fields_set)
    progress(1, STEPS)
    first = sigs[0]
    shaft = shaft_from_params(params, fs_hz=first.fs_hz, track_result=track_result, tacho=tacho, t0_s=first.t0_s)
    analyses = [analyse_orders(s.x, s.fs_hz, shaft, params, t0_s=s.t0_s, max_bytes=max_analysis_bytes)
                for s in sigs]
    analysis = analyses[0]
    result = analysis.result
    result.meta["signal"] = signal_name
    result.meta.update(channel_meta(first, tacho))
    if params.columns:
        result.channels = {
            channel_key(s): ChannelSpectrum(column=s.index, amplitude=a.result.amplitude,
                                            phase_deg=a.result.phase_deg, map=a.result.map,
                                            freq_map=a.result.freq_map, tracks=a.result.tracks, tsa=a.result.tsa)
            for s, a in zip(sigs, analyses)
        }
        result.meta["columns"] = [channel_key(s) for s in sigs]
    result.meta.update(meta or {})
    progress(2, STEPS)
    keys = [channel_key(s) for s in sigs] if params.columns else None
    if outputs.angle:
        angles = [a.angle_signals for a in analyses] if keys else analysis.angle_signals
        publish("angle", outputs.angle, lambda tmp: write_angle(tmp, angles, keys))
    if outputs.tracks_csv:
        tracks = [a.result.tracks for a in analyses] if keys else result.tracks
        publish("tracks_csv", outputs.tracks_csv, lambda tmp: write_tracks_csv(tmp, tracks, keys))
    if outputs.speed_csv:
        publish("speed_csv", outputs.speed_csv, lambda tmp: write_speed_csv(tmp, shaft))
    if outputs.waveform_csv:
        from engine.orders.waveform import waveform_from_analysis

        waves = [waveform_from_analysis(a, shaft, params.waveform_orders, fs_hz=s.fs_hz, t0_s=s.t0_s,
                                        n_samples=s.x.size, bandwidth_orders=params.waveform_bandwidth)
                 for s, a in zip(sigs, analyses)]
        result.meta["waveform"] = {"orders": waves[0].orders, "bandwidth_orders": params.waveform_bandwidth,
                                   "samples": int(waves[0].t_s.size)}
        publish("waveform_csv", outputs.waveform_csv, lambda tmp: write_waveform_csv(tmp, waves, keys))
    if outputs.result:  # after the waveform, whose facts it carries
        publish("result", outputs.result, lambda tmp: write_text(tmp, result.model_dump_json()))
    if outputs.plot or outputs.waterfall or outputs.bode or outputs.polar:
        from engine.plots import orders as plots

        with PLOT_LOCK:
            for name, path, draw in (("plot", outputs.plot, plots.plot_order_spectrum),
                                     ("waterfall", outputs.waterfall, plots.plot_waterfall),
                                     ("bode", outputs.bode, plots.plot_bode), ("polar", outputs.polar, plots.plot_polar)):
                if path:
                    publish(name, path, lambda tmp, draw=draw: draw(result, tmp))
    return analysis


def check_outputs_need(params: OrderParams, outputs: OrderOutputs) -> None:
    """An output that needs a part of the analysis nobody asked for is refused before the work:
    :class:`~engine.errors.BadParameter` naming the parameter to give."""
    if outputs.tracks_csv and not params.track_orders:
        raise BadParameter("track_orders: the tracks table needs orders to track", param="track_orders")
    for out, what in ((outputs.bode, "the Bode plot"), (outputs.polar, "the polar plot")):
        if out and not params.track_orders:
            raise BadParameter(f"track_orders: {what} needs orders to track", param="track_orders")
    if outputs.waveform_csv and not params.waveform_orders:
        raise BadParameter("waveform_orders: the waveform table needs orders to reconstruct", param="waveform_orders")
    if outputs.waterfall and not (params.map or params.freq_map or params.fixed_hz):
        raise BadParameter("map: the waterfall needs the rpm-order map or the rpm-frequency map", param="map")


def channel_meta(sig, tacho=None) -> dict:
    """What the result's meta says about the channels read: the signal's column (name, else index),
    where its rate comes from, its time column; the tacho's column."""
    out = {"signal_column": sig.name if sig.name else sig.index, "fs_source": sig.fs_source}
    if sig.time_column is not None:
        out["time_column"] = sig.time_column
    if tacho is not None:
        out["tacho_column"] = tacho.name if tacho.name else tacho.index
        if tacho.fs_hz != sig.fs_hz:
            out["tacho_fs_hz"] = tacho.fs_hz
    return out


def write_angle(path: str, signals, keys: list[str] | None = None) -> None:
    """The angle-domain signal of every analysed run: rows (angle rev, t s, x); NPY by extension, else CSV.

    ``signals``: the :class:`~engine.orders.resample.AngleSignal` list of one channel, or (with
    ``keys``, several channels) one such list per channel, written as one x column each (the
    channels share the angles and times).
    """
    per_channel = signals if keys else [signals]
    first = per_channel[0]
    rows = np.concatenate([np.column_stack([s.angle_rev, s.t_s, *(ch[i].x for ch in per_channel)])
                           for i, s in enumerate(first)])
    if path.lower().endswith(".npy"):
        np.save(path, rows)
    else:
        header = ",".join(["angle_rev", "t_s", *(keys or ["x"])])
        np.savetxt(path, rows, delimiter=",", header=header, comments="", fmt="%.10g")


def tracks_csv_header(tracks, prefix: str = "") -> list[str]:
    """The tracks table's columns: t_s, rpm, then ``order_<o>_amplitude`` and ``order_<o>_phase_deg`` per order
    (each after ``prefix``, e.g. ``ay:`` for a channel of a several-channel run)."""
    cols = ["t_s", "rpm"]
    for o in tracks.orders:
        cols += [f"{prefix}order_{o:g}_amplitude", f"{prefix}order_{o:g}_phase_deg"]
    return cols


def write_tracks_csv(path: str, tracks, keys: list[str] | None = None) -> None:
    """The order tracks versus time (:class:`~engine.orders.models.OrderTracks` ``vs_time``) as CSV:
    one row per analysis segment (t_s its middle, rpm the speed there), amplitude in the result's
    amplitude kind, phase in degrees (empty where the phase means nothing).

    ``tracks``: one channel's, or (with ``keys``) one per channel, whose columns are prefixed
    ``<key>:`` (the channels share the segments, so the rows line up).
    """
    import csv

    per_channel = tracks if keys else [tracks]
    vt = per_channel[0].vs_time
    fmt = lambda v: "" if v is None else f"{v:.10g}"  # noqa: E731
    with open(path, "w", encoding="utf-8", newline="") as fh:
        out = csv.writer(fh, lineterminator="\n")
        header = tracks_csv_header(per_channel[0])
        if keys:
            header = header[:2] + [c for key, tr in zip(keys, per_channel)
                                   for c in tracks_csv_header(tr, f"{key}:")[2:]]
        out.writerow(header)
        for j, (t, v) in enumerate(zip(vt.t_s, vt.rev_per_s)):
            row = [fmt(t), fmt(60.0 * v)]
            for tr in per_channel:
                for amp, ph in zip(tr.vs_time.amplitude, tr.vs_time.phase_deg):
                    row += [fmt(amp[j]), fmt(ph[j])]
            out.writerow(row)
        fh.flush()
        os.fsync(fh.fileno())


def write_waveform_csv(path: str, waves, keys: list[str] | None = None) -> None:
    """Reconstructed orders (:class:`~engine.orders.waveform.OrderWaveform`, as MATLAB's
    ``orderwaveform``) as CSV: t_s, then ``order_<o>`` per order (``<key>:order_<o>`` per channel
    of a several-channel run, whose samples line up), in the signal's (calibrated) units; one row
    per signal sample where every order is defined."""
    per_channel = waves if keys else waves[:1]
    header = ["t_s"] + [f"{key + ':' if keys else ''}order_{o:g}" for key, w in zip(keys or [""], per_channel)
                        for o in w.orders]
    write_table(path, header, [per_channel[0].t_s, *(row for w in per_channel for row in w.x)])


def write_speed_csv(path: str, shaft) -> None:
    """The derived speed versus time (as MATLAB's ``tachorpm``) as CSV: t_s, rev_per_s, rpm, one row
    per sample of the speed curve (:func:`engine.orders.speed.speed_samples`)."""
    from engine.orders.speed import speed_samples

    t, v = speed_samples(shaft)
    write_table(path, ["t_s", "rev_per_s", "rpm"], [t, v, 60.0 * v])


def write_table(path: str, header: list[str], columns) -> None:
    """A CSV of equally long numeric ``columns`` under a ``header`` row (10 significant digits),
    flushed to disk before it is published."""
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(header) + "\n")
        np.savetxt(fh, np.column_stack(list(columns)), delimiter=",", fmt="%.10g")
        fh.flush()
        os.fsync(fh.fileno())


def run_job(job: JobRun) -> dict[str, str]:
    """A stored order job: ``result.json``, ``plot.png`` (and ``waveform.csv`` for waveform_orders) in
    ``job.out_dir``; returns the paths of the store's columns (result, plot)."""
    params = OrderParams.model_validate(job.params)
    track_result, meta = None, {}
    if isinstance(params.speed, IasSpeed):
        try:
            with open(speed_result_path(job.jobs_dir, job.id), "rb") as fh:
                track_result = fh.read()
        except OSError:
            raise InputError(f"speed: the result of video job {params.speed.job_id} is gone") from None
        meta["speed_job_id"] = params.speed.job_id
    files = {"result_path": os.path.join(job.out_dir, "result.json"),
             "plot_path": os.path.join(job.out_dir, "plot.png")}
    budget_mb = job.options.get("max_analysis_mb")
    # the waveform table beside the result (GET /v1/jobs/{id}/waveform.csv), when orders were asked for
    waveform = os.path.join(job.out_dir, WAVEFORM_CSV) if params.waveform_orders else None
    run(job.input_path, params, OrderOutputs(result=files["result_path"], plot=files["plot_path"],
                                             waveform_csv=waveform),
        progress=job.progress, track_result=track_result, signal_name=job.input_filename, meta=meta,
        max_analysis_bytes=int(budget_mb * 2**20) if budget_mb else None)
    return files
