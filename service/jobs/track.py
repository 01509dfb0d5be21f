"""The tracking job: a video and :class:`~engine.tacho.models.TrackParams` ->
the result JSON, the IAS plot and (on request) the template overlay.

``ordertrack track`` calls :func:`run` with the user's paths; the worker calls
:func:`run_job` for a stored video job (its files in the attempt's folder).
"""

from __future__ import annotations

import os
from concurrent.futures import Executor
from dataclasses import dataclass

from engine.tacho.models import TrackParams, TrackResult

from .base import PLOT_LOCK, JobRun, Progress, publish, write_text

#: the frames are tracked in chunks, which an executor (the local pool, a Dask cluster) can run
CHUNKED = True


def n_tasks(params: dict, n_frames: int) -> int:
    """How many chunk tasks a job of ``n_frames`` frames splits into: the engine's chunk grid,
    one for the polar method (its track is one task whatever the video's length)."""
    if TrackParams(**params).method == "polar":
        return 1
    from engine.tacho.pipeline import chunk_bounds

    return max(1, len(chunk_bounds(n_frames)))


@dataclass(frozen=True)
class TrackOutputs:
    """The files to write (None: not wanted)."""

    result: str | None = None  # the result JSON
    plot: str | None = None  # the IAS plot, PNG
    overlay: str | None = None  # the templates over the frames: a .png contact sheet or an .mp4


def run(video: str, params: TrackParams, outputs: TrackOutputs = TrackOutputs(), *,
        progress: Progress | None = None, workers: int = 1, executor: Executor | None = None,
        max_frames: int | None = None, video_name: str | None = None,
        local_executor: Executor | None = None) -> TrackResult:
    """Track ``video`` and write ``outputs``; returns the result.

    ``video_name`` replaces the path in ``meta.video`` (the service shows the
    client's file name, never its own path). ``local_executor`` (the service's
    pool) runs what the server's thread should not: calibration's candidate
    fits and the writing of the outputs (the plot takes longer than the rest of
    a short job, the overlay decodes the whole video again).
    """
    from engine.tacho.pipeline import track_video

    result = track_video(video, params, workers=workers, progress=progress, executor=executor,
                         max_frames=max_frames, calibration_executor=local_executor)
    if video_name and result.meta.video is not None:
        result.meta.video = video_name
    if local_executor is None:
        write_outputs(video, result, outputs)
    else:
        local_executor.submit(write_outputs, video, result, outputs).result()
    return result


def write_outputs(video: str, result: TrackResult, outputs: TrackOutputs) -> None:
    if outputs.result:
        publish("result", outputs.result, lambda tmp: write_text(tmp, result.model_dump_json()))
    if outputs.plot:
        from engine.plots.tacho import plot_ias

        with PLOT_LOCK:
            publish("plot", outputs.plot, lambda tmp: plot_ias(result, tmp))
    if outputs.overlay:
        from engine.plots.tacho import write_overlay

        publish("overlay", outputs.overlay, lambda tmp: write_overlay(video, result, tmp))


def run_job(job: JobRun) -> dict:
    """A stored video job: ``result.json``, ``plot.png`` (and ``overlay.mp4``) in ``job.out_dir``;
    returns their paths by store column, and ``quality``: the result's verdict
    (``meta.quality`` as a dict, None for a result without one) for the job's status."""
    files = {"result_path": os.path.join(job.out_dir, "result.json"),
             "plot_path": os.path.join(job.out_dir, "plot.png")}
    if job.options.get("overlay"):
        files["overlay_path"] = os.path.join(job.out_dir, "overlay.mp4")
    result = run(job.input_path, TrackParams(**job.params),
                 TrackOutputs(result=files["result_path"], plot=files["plot_path"],
                              overlay=files.get("overlay_path")),
                 progress=job.progress, workers=job.workers, executor=job.executor, video_name=job.input_filename,
                 local_executor=job.local_executor)
    quality = result.meta.quality
    return {**files, "quality": quality.model_dump(mode="json") if quality is not None else None}


#: the methods of ``--csv``, after t_s, rev_per_s, rpm, valid (the first four columns of the web page's CSV)
CSV_METHODS = ("differencing", "hilbert", "correlation")


def speed_csv(result) -> str:
    """The speed samples as CSV (``ordertrack track --csv``, ``GET /v1/jobs/{id}/result.csv``): one row per
    sample; empty cells where a value is unknown, valid as 1/0."""
    ias = result.ias

    def num(v) -> str:
        return "" if v is None else f"{v:.10g}"

    def flag(v) -> str:
        return "" if v is None else ("1" if v else "0")

    n = len(ias.t_s)
    cols = [[num(v) for v in ias.t_s], [num(v) for v in ias.rev_per_s], [num(v) for v in ias.rpm],
            [flag(v) for v in ias.valid]]
    header = ["t_s", "rev_per_s", "rpm", "valid"]
    for name in CSV_METHODS:
        series = getattr(ias.methods, name, None)
        header += [f"{name}_rev_per_s", f"{name}_valid"]
        if series is None:
            cols += [[""] * n, [""] * n]
            continue
        cols.append([num(v) for v in series.rev_per_s])
        cols.append([flag(v) for v in series.valid] if series.valid is not None else [""] * n)
    lines = [",".join(header)] + [",".join(row) for row in zip(*cols)]
    return "\n".join(lines) + "\n"
