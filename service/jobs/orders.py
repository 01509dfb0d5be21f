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
