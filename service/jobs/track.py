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

#: the frames are tracked in chunks, which an executor (a Dask cluster) can run
CHUNKED = True


@dataclass(frozen=True)
class TrackOutputs:
    """The files to write (None: not wanted)."""

    result: str | None = None  # the result JSON
    plot: str | None = None  # the IAS plot, PNG
    overlay: str | None = None  # the templates over the frames: a .png contact sheet or an .mp4


def run(video: str, params: TrackParams, outputs: TrackOutputs = TrackOutputs(), *,
        progress: Progress | None = None, workers: int = 1, executor: Executor | None = None,
        max_frames: int | None = None, video_name: str | None = None) -> TrackResult:
    """Track ``video`` and write ``outputs``; returns the result.

    ``video_name`` replaces the path in ``meta.video`` (the service shows the
    client's file name, never its own path).
    """
    from engine.tacho.pipeline import track_video

    result = track_video(video, params, workers=workers, progress=progress, executor=executor,
                         max_frames=max_frames)
    if video_name and result.meta.video is not None:
        result.meta.video = video_name
    write_outputs(video, result, outputs)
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
                 progress=job.progress, workers=job.workers, executor=job.executor, video_name=job.input_filename)
    quality = result.meta.quality
    return {**files, "quality": quality.model_dump(mode="json") if quality is not None else None}
