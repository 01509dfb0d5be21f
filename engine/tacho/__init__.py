"""Video tachometer: video -> ROI -> per-frame template fits -> angle -> IAS.

Modules: ``video`` (probe, streamed cropped frames), ``roi`` (rotation centre),
``preprocess``, ``templates``, ``ga``, ``kernels`` (compiled GA and scores),
``tracker`` (three stages), ``chunks`` (what a pool worker runs), ``ias``,
``pipeline`` (file -> :class:`TrackResult`), ``baseline`` (non-GA comparison),
``evidence`` and ``quality`` (the image's own rotation; the verdict), ``polar``
(any rotating part: the rotation of an annulus), ``calibrate``,
``models`` (the result contract).
"""

from .._lazy import lazy_names

# public name -> submodule; loaded on first use so that importing one submodule
# (e.g. a pool worker importing the chunk task) does not import the rest
_PUBLIC = {
    "track_video": "pipeline",
    "track_polar": "polar",
    "PolarResult": "polar",
    "assess": "quality",
    "Assessment": "quality",
    "assemble_result": "pipeline",
    "track_frames_parallel": "pipeline",
    "WorkerPool": "pipeline",
    "TrackParams": "models",
    "TrackResult": "models",
    "TrackMeta": "models",
    "FrameResult": "models",
    "Ias": "models",
    "VideoInfo": "models",
    "probe": "video",
    "iter_frames": "video",
    "crop_for": "video",
    "Crop": "video",
    "sniff_container": "video",
    "auto_center": "roi",
    "default_size": "roi",
    "FrameTracker": "tracker",
    "TrackerConfig": "tracker",
    "track_baseline": "baseline",
    "resolve_angles": "ias",
    "ias_hilbert": "ias",
    "ias_lowpassed": "ias",
    "lowpass": "ias",
}

__all__ = sorted(_PUBLIC)


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())
