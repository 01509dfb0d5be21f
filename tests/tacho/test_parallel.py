"""Chunked tracking on a process pool: seeks, overlap, 1-vs-N agreement, worker death, progress."""

import inspect
import os

import numpy as np
import pytest

from engine.errors import TrackingError
from engine.tacho.models import TrackParams
from engine.tacho import pipeline
from engine.tacho.pipeline import (
    CHUNK_FRAMES, MIN_CHUNK_FRAMES, WARMUP_FRAMES, chunk_bounds, track_chunks, track_frames_parallel, track_range,
    tracker_config,
)
from engine.tacho.video import crop_for, iter_frames, open_at, packet_timestamps, read_timestamps


def test_chunk_bounds_cover_every_frame_once():
    for n, k in [(10, 3), (100, 4), (5, 8), (1, 2), (1200, None), (1210, None), (210, None), (90, None)]:
        b = chunk_bounds(n, k)
        assert b[0][0] == 0 and b[-1][1] == n
        assert all(x[1] == y[0] for x, y in zip(b, b[1:]))


def test_the_chunk_grid_depends_on_the_video_alone():
    # no worker count goes in: 1 and N workers track the same chunks (each after the same warm-up)
    assert list(inspect.signature(chunk_bounds).parameters) == ["n_frames", "chunk_frames"]
    assert [b - a for a, b in chunk_bounds(4 * CHUNK_FRAMES)] == [CHUNK_FRAMES] * 4
    assert len(chunk_bounds(2 * MIN_CHUNK_FRAMES - 1)) == 1 and len(chunk_bounds(2 * MIN_CHUNK_FRAMES)) == 2
    for n in (2 * MIN_CHUNK_FRAMES, 750, 751, 900, 1210, 3000, 10_000):
        b = chunk_bounds(n)
        sizes = [y - x for x, y in b]
        assert len(b) % 2 == 0 and max(sizes) - min(sizes) <= 1 and min(sizes) >= MIN_CHUNK_FRAMES
        assert max(sizes) <= 1.5 * CHUNK_FRAMES + 1


@pytest.mark.parametrize("vfr", [False, True])
def test_seek_lands_on_the_same_frame_as_a_linear_read(tmp_path, vfr):
    from engine.synth.video import preset, render_video

    path = str(tmp_path / "seek.mp4")
    render_video(path, preset("phone", width=320, height=240, seconds=3.0, seed=5,
                              vfr_jitter=0.3 if vfr else 0.0, drop_fraction=0.05 if vfr else 0.0))
    linear = list(iter_frames(path))
    np.testing.assert_allclose(packet_timestamps(path), read_timestamps(path), atol=1e-6)
    for k in (1, 7, 31, 64, len(linear) - 1):
        first = next(iter_frames(path, start=k))
        assert first.index == k
        assert first.t_s == pytest.approx(linear[k].t_s, abs=1e-6)
        np.testing.assert_array_equal(first.image, linear[k].image)


def test_a_file_rewritten_in_place_gets_its_new_timestamps(tmp_path):
    # the times are read once per process (every chunk seeks with them): a new file at the same path
    # must not get the old file's
    from engine.synth.video import preset, render_video

    path = str(tmp_path / "again.mp4")
    render_video(path, preset("phone", width=160, height=120, seconds=1.0, fps=30.0, seed=1))
    first = packet_timestamps(path)
    assert first.size == 30 and not first.flags.writeable  # (shared: nobody may change them)
    assert packet_timestamps(path) is first
    render_video(path, preset("phone", width=160, height=120, seconds=1.5, fps=20.0, seed=1))
    again = packet_timestamps(path)
    np.testing.assert_allclose(again, read_timestamps(path), atol=1e-6)
    assert again.size == 30 and np.median(np.diff(again)) == pytest.approx(0.05, abs=1e-3)


def test_a_failed_seek_falls_back_to_decoding(tmp_path, phone_clip):
    # timestamps that do not match what the seek lands on force the exact path
    path = phone_clip[0]
    fake = np.arange(200) * 10.0
    cap, index = open_at(path, 9, timestamps=fake)
    assert index == 9 and type(cap).__name__ == "VideoCapture"
    ok, img = cap.read()
    cap.release()
    linear = [f for f in iter_frames(path, gray=False, stop=10)]
    np.testing.assert_array_equal(img, linear[9].image)


def test_one_and_two_workers_agree(phone_clip, monkeypatch):
    from engine.tacho.pipeline import track_video

    path, cfg, _ = phone_clip
    monkeypatch.setattr(pipeline, "CHUNK_FRAMES", 48)  # the 4 s clip in 2 chunks: the pool path
    assert len(chunk_bounds(120)) == 2
    params = TrackParams(readout_s=0.02)
    seen, seen1 = [], []
    a = track_video(path, params, workers=1, progress=lambda d, t: seen1.append((d, t)))
    b = track_video(path, params, workers=2, progress=lambda d, t: seen.append((d, t)))
    va = np.array(a.ias.rev_per_s, float)
    vb = np.array(b.ias.rev_per_s, float)
    assert np.nanmax(np.abs(va - vb)) <= 0.0005 * np.nanmax(np.abs(va))
    d = np.degrees(np.array([f.angle_rad for f in a.frames]) - np.array([f.angle_rad for f in b.frames]))
    assert np.abs(d).max() <= 0.1
    assert [f.index for f in b.frames] == list(range(len(a.frames)))
    # by construction the same chunks: bit-identical, not just close
    a.meta.elapsed_s = b.meta.elapsed_s = 0.0
    assert a.model_dump_json() == b.model_dump_json()
    # progress reached the end and never went backwards, with 1 worker as with 2
    for s in (seen, seen1):
        done = [x for x, _ in s]
        assert done[-1] == len(a.frames) and done == sorted(done)
        assert {t for _, t in s} == {len(a.frames)}


def _dies_once(path, crop, config, start, stop, warmup):
    # a chunk function whose worker is killed the first time the second chunk runs
    marker = path + ".killed"
    if start > 0 and not os.path.exists(marker):
        open(marker, "w").close()
        os.kill(os.getpid(), 9)
    from engine.tacho.pipeline import chunk_task

    return chunk_task(path, crop, config, start, stop, warmup)


def _always_dies(path, crop, config, start, stop, warmup):
    if start > 0:
        os.kill(os.getpid(), 9)
    from engine.tacho.pipeline import chunk_task

    return chunk_task(path, crop, config, start, stop, warmup)


def test_a_killed_worker_is_retried_then_fails_clearly(phone_clip, tmp_path, monkeypatch):
    import shutil

    path = str(tmp_path / "clip.mp4")
    shutil.copy(phone_clip[0], path)
    crop = crop_for(640, 360, 127, 1280, 720)
    cfg = tracker_config(TrackParams())
    n = 4 * WARMUP_FRAMES
    monkeypatch.setattr(pipeline, "CHUNK_FRAMES", n // 2)  # two chunks: the second one's worker is killed
    recs = track_frames_parallel(path, crop, cfg, n, workers=2, task=_dies_once)
    assert [r.index for r in recs] == list(range(n))
    assert os.path.exists(path + ".killed")
    ref = track_range(path, crop, cfg, 0, n)
    assert [r.inner for r in recs[: n // 2]] == [r.inner for r in ref[: n // 2]]
    # the retried chunk is the chunk: the same records as the same chunks tracked here
    assert repr(recs) == repr(track_chunks(path, crop, cfg, chunk_bounds(n)))
    with pytest.raises(TrackingError, match="died twice"):
        track_frames_parallel(path, crop, cfg, n, workers=2, task=_always_dies)


class _Recording:
    """An executor that runs each task on a spawn pool and notes the task's name."""

    def __init__(self, pool):
        self.pool, self.names = pool, []

    def submit(self, fn, *args, **kwargs):
        self.names.append(fn.__name__)
        return self.pool.submit(fn, *args, **kwargs)


@pytest.mark.parametrize("method", ["hex", "polar"])
def test_an_executor_gets_every_frame_and_gives_the_same_result(phone_clip, method):
    # the service's pool drives a job from a thread of the server: no frame may be tracked there,
    # a video of one chunk and the polar method's track included
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from engine.tacho.pipeline import track_video

    path = phone_clip[0]
    params = TrackParams(method=method, readout_s=0.02)
    here = track_video(path, params, workers=1)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        ex = _Recording(pool)
        there = track_video(path, params, executor=ex, calibration_executor=ex)
    if method == "hex":
        assert len(chunk_bounds(len(here.frames))) == 1
        assert ex.names.count("chunk_task") == 1 and "fits_task" in ex.names
    else:
        assert ex.names == ["polar_task"]
    here.meta.elapsed_s = there.meta.elapsed_s = 0.0
    assert here.model_dump_json() == there.model_dump_json()
