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
from engine.orders.models import IasSpeed, OrderParams

from .base import PLOT_LOCK, JobRun, Progress, no_progress, publish, write_text

#: Steps of an order job's progress: read the signal, analyse, write.
STEPS = 3
#: one analysis in the worker's process (no chunks for an executor)
CHUNKED = False


@dataclass(frozen=True)
class OrderOutputs:
    """The files to write (None: not wanted)."""

    result: str | None = None  # the spectrum JSON
    plot: str | None = None  # the spectrum (and rpm-order map), PNG
    angle: str | None = None  # the angle-domain signal (angle rev, t s, x): .npy, else CSV
    tracks_csv: str | None = None  # the order tracks versus time (t_s, rpm, amplitude and phase per order), CSV


def speed_result_path(jobs_dir: str, job_id: str) -> str:
    """An order job's copy of the video result it takes its speed from (made at submission)."""
    return os.path.join(jobs_dir, job_id, "speed_result.json")


def read_input(signal: str, fs: float | None) -> tuple[np.ndarray, float]:
    """The samples (n x channels) and sample rate of a signal file; every failure is an InputError."""
    from engine.orders.io import read_signal

    try:
        return read_signal(signal, fs)
    except InputError:
        raise
    except Exception as exc:  # a parser failing on hostile bytes is a bad input, not a crash
        raise InputError(f"the signal cannot be read ({type(exc).__name__}: {exc})") from None


def run(signal: str, params: OrderParams, outputs: OrderOutputs = OrderOutputs(), *,
        progress: Progress | None = None, track_result: bytes | str | None = None,
        signal_name: str | None = None, meta: dict | None = None, max_analysis_bytes: int | None = None):
    """Order spectrum of ``signal`` (column ``params.column``); writes ``outputs`` and returns the
    :class:`~engine.orders.analysis.OrderAnalysis`.

    ``track_result``: the IAS speed source's result JSON when the caller resolved it (the
    service); otherwise ``params.speed.path`` is read. ``signal_name`` goes into
    ``meta.signal``, ``meta`` into the result's meta. ``max_analysis_bytes``: the memory
    budget of the analysis (a :class:`~engine.errors.BadParameter` naming the parameter
    when its estimate is over it, before it allocates).
    """
    from engine.orders.analysis import analyse_orders, shaft_from_params

    progress = progress or no_progress
    if outputs.tracks_csv and not params.track_orders:  # before the work, not after it
        raise BadParameter("track_orders: the tracks table needs orders to track", param="track_orders")
    progress(0, STEPS)
    data, fs = read_input(signal, params.fs)
    if params.column >= data.shape[1]:
        raise BadParameter(f"column {params.column}: {signal} has {data.shape[1]} column(s)", param="column")
    progress(1, STEPS)
    shaft = shaft_from_params(params, data=data, fs_hz=fs, track_result=track_result)
    analysis = analyse_orders(data[:, params.column], fs, shaft, params, max_bytes=max_analysis_bytes)
    result = analysis.result
    result.meta["signal"] = signal_name
    result.meta.update(meta or {})
    progress(2, STEPS)
    if outputs.result:
        publish("result", outputs.result, lambda tmp: write_text(tmp, result.model_dump_json()))
    if outputs.angle:
        publish("angle", outputs.angle, lambda tmp: write_angle(tmp, analysis.angle_signals))
    if outputs.tracks_csv:
        publish("tracks_csv", outputs.tracks_csv, lambda tmp: write_tracks_csv(tmp, result.tracks))
    if outputs.plot:
        from engine.plots.orders import plot_order_spectrum

        with PLOT_LOCK:
            publish("plot", outputs.plot, lambda tmp: plot_order_spectrum(result, tmp))
    return analysis


def write_angle(path: str, signals) -> None:
    """The angle-domain signal of every analysed run: rows (angle rev, t s, x); NPY by extension, else CSV."""
    rows = np.concatenate([np.column_stack([s.angle_rev, s.t_s, s.x]) for s in signals])
    if path.lower().endswith(".npy"):
        np.save(path, rows)
    else:
        np.savetxt(path, rows, delimiter=",", header="angle_rev,t_s,x", comments="", fmt="%.10g")


def tracks_csv_header(tracks) -> list[str]:
    """The tracks table's columns: t_s, rpm, then ``order_<o>_amplitude`` and ``order_<o>_phase_deg`` per order."""
    cols = ["t_s", "rpm"]
    for o in tracks.orders:
        cols += [f"order_{o:g}_amplitude", f"order_{o:g}_phase_deg"]
    return cols


def write_tracks_csv(path: str, tracks) -> None:
    """The order tracks versus time (:class:`~engine.orders.models.OrderTracks` ``vs_time``) as CSV:
    one row per analysis segment (t_s its middle, rpm the speed there), amplitude in the result's
    amplitude kind, phase in degrees (empty where the phase means nothing)."""
    import csv

    vt = tracks.vs_time
    fmt = lambda v: "" if v is None else f"{v:.10g}"  # noqa: E731
    with open(path, "w", encoding="utf-8", newline="") as fh:
        out = csv.writer(fh, lineterminator="\n")
        out.writerow(tracks_csv_header(tracks))
        for j, (t, v) in enumerate(zip(vt.t_s, vt.rev_per_s)):
            row = [fmt(t), fmt(60.0 * v)]
            for amp, ph in zip(vt.amplitude, vt.phase_deg):
                row += [fmt(amp[j]), fmt(ph[j])]
            out.writerow(row)
        fh.flush()
        os.fsync(fh.fileno())


def run_job(job: JobRun) -> dict[str, str]:
    """A stored order job: ``result.json`` and ``plot.png`` in ``job.out_dir``; returns their paths by store column."""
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
    run(job.input_path, params, OrderOutputs(result=files["result_path"], plot=files["plot_path"]),
        progress=job.progress, track_result=track_result, signal_name=job.input_filename, meta=meta,
        max_analysis_bytes=int(budget_mb * 2**20) if budget_mb else None)
    return files
