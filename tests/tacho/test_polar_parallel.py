"""The polar method with worker threads: the same frames, timestamps and polar images as one decoder,
so the same result; progress, clean-up and errors as without them.

Blocks and segments are made short (monkeypatched in this process, where they are decided) so that a
few seconds of video cross every seam: the probe block shared by two workers, segments past it
unwrapped before the rows are chosen (cut to them here) and after, blocks put together from two
segments.
"""

import glob
import multiprocessing
import os
import tempfile
import threading
import time

import numpy as np
import pytest

from engine.errors import InputError
from engine.synth.appearance import Appearance
from engine.synth.video import preset, render_video, scene_params
from engine.tacho import _polar_parallel, polar, polar_segments
from engine.tacho.polar import track_polar


@pytest.fixture(scope="module")
def marked_rotor(tmp_path_factory):
    """4 s of a 7-blade rotor with a paint mark (the alias resolved, so the rolling-shutter
    correction runs too), small."""
    cfg = preset("phone", width=640, height=360, seconds=4.0, profile="steady", max_rev_per_s=3.5, seed=2,
                 scene="round_hub", appearance=Appearance(n_blades=7, hub_mark_lum=0.05))
    path = str(tmp_path_factory.mktemp("polar_parallel") / "mark7.mp4")
    render_video(path, cfg)
    return path, scene_params(cfg).readout_s


@pytest.fixture
def short_blocks(monkeypatch):
    monkeypatch.setattr(polar, "BLOCK_FRAMES", 40)
    monkeypatch.setattr(_polar_parallel, "SEGMENT_FRAMES", 20)
    segments = []
    real = _polar_parallel.track_segments

    def spy(*args, **kwargs):  # (records that the workers' frames were used: no fall-back)
        done = real(*args, **kwargs)
        segments.append(done)
        return done

    monkeypatch.setattr(_polar_parallel, "track_segments", spy)
    return segments


def _no_worker_left():
    return [t.name for t in threading.enumerate() if t.name == "polar-segments"] == [] \
        and multiprocessing.active_children() == []


def _same(a, b):
    for name in ("frame", "t_s", "angle_rad", "increment_rad", "rev_per_s", "valid", "peak"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("center_x", "center_y", "radii_px", "n_bins", "symmetry", "ambiguous", "resolved_by",
                 "candidates_rpm", "reason", "verdict", "reasons", "stats"):
        assert getattr(a, name) == getattr(b, name), name


@pytest.mark.parametrize("radii, rows_late, keyed", [(None, False, True), (None, True, True),
                                                    ((40.0, 120.0), False, True), (None, False, False)])
def test_two_workers_give_the_one_decoder_result(marked_rotor, short_blocks, radii, rows_late, keyed, capfd,
                                                 monkeypatch):
    path, readout_s = marked_rotor
    one = track_polar(path, readout_s=readout_s, radii=radii, workers=1)
    if not keyed:  # (the workers seek as OpenCV does: what a file whose decoders disagree gets)
        monkeypatch.setattr("engine.tacho.video.keyed_luma_agrees", lambda path: False)
    kinds = set()
    keyed_tasks = []
    real_run = polar_segments.run_segment

    class Out:  # (what the workers hand over, seen on its way)
        def __init__(self, out):
            self.out = out

        def put(self, msg):
            if msg[0] == "seam" and msg[2] is not None:
                keyed_tasks.append(seams[msg[1]])
            if msg[0] == "piece":
                kinds.add(msg[5])
            self.out.put(msg)

    seams = {}

    def run(p, task, ts, out, halt=None):
        seams[task["seg"]] = task["keyed"]
        return real_run(p, task, ts, Out(out), halt)

    monkeypatch.setattr(polar_segments, "run_segment", run)
    if rows_late:  # the rows never reach the workers: every frame past the probe block is unwrapped bare
        class Late(polar_segments.ChosenRows):
            radii = property(lambda self: None, lambda self, v: None)

        monkeypatch.setattr(polar_segments, "ChosenRows", Late)
    before = set(glob.glob(os.path.join(tempfile.gettempdir(), "ordertrack-polar-*")))
    calls = []
    two = track_polar(path, readout_s=readout_s, radii=radii, workers=2, progress=lambda d, t: calls.append((d, t)))
    assert short_blocks == [one.frame.size]  # the workers decoded every frame
    _same(one, two)
    assert keyed_tasks and set(keyed_tasks) == {keyed}  # (every seam checked, by the decoder asked for)
    # the probe block at the probe's radii; after it bare until the rows are chosen, at them from then on
    assert kinds == ({"chosen"} if radii is not None else {"probe", "bare"} if rows_late else {"probe", "chosen"}
                     | (kinds & {"bare"}))
    if radii is None:  # (the given annulus leaves the mark out: ambiguous, its candidates the same)
        assert one.valid.any() and not one.ambiguous, one.reason
        assert one.stats["rolling_shutter_corrected_pairs"] > 0
    # progress after each frame, to the end; no worker left, no temporary file
    assert [d for d, _ in calls] == list(range(1, one.frame.size + 1))
    assert _no_worker_left()
    assert set(glob.glob(os.path.join(tempfile.gettempdir(), "ordertrack-polar-*"))) <= before
    # the decoders' threads quieten OpenCV's warning about the Y plane each time (its log level is the process')
    assert "unsupported picture format" not in capfd.readouterr().err


def test_segments_start_where_a_seek_decodes_least_and_still_cover_every_frame():
    keyframes = np.arange(0, 1200, 30)  # a phone's 1 s groups of pictures at 30 fps
    plain = _polar_parallel.segment_bounds(1200, 2)
    moved = _polar_parallel.segment_bounds(1200, 2, keyframes)
    for bounds in (plain, moved):
        assert bounds[0][0] == 0 and bounds[-1][1] == 1200
        assert all(b == a2 for (_, b), (a2, _) in zip(bounds[:-1], bounds[1:]))
    assert len(moved) == len(plain)
    for (a, _), (p, _) in zip(moved[1:], plain[1:]):
        # OpenCV's seek to the frame before a start decodes from the key frame SEEK_BACK frames before that
        assert (a - 1 - _polar_parallel.SEEK_BACK) % 30 == 0, (a, p)
        assert abs(a - p) <= 30
    # a file whose only key frame is the first: nowhere cheaper, the equal cuts
    assert _polar_parallel.segment_bounds(1200, 2, np.array([0])) == plain


def test_keyed_segments_start_at_key_frames():
    keyframes = np.arange(0, 1200, 30)
    plain = _polar_parallel.segment_bounds(1200, 2)
    keyed = _polar_parallel.segment_bounds(1200, 2, keyframes, keyed=True)
    assert keyed[0][0] == 0 and keyed[-1][1] == 1200 and len(keyed) == len(plain)
    assert all(b == a2 for (_, b), (a2, _) in zip(keyed[:-1], keyed[1:]))
    assert all(a % 30 == 0 for a, _ in keyed)  # (a keyed decode starts at its key frame: nothing in vain)
    # and a cut for a free worker lands on one, where the two then finish together
    cut = _polar_parallel._cut_at(500, 740, keyframes, keyed=True)
    assert cut % 30 == 0 and abs((cut - 500) - (740 - cut)) <= 30
    assert _polar_parallel._decoded_from(np.array([517, 540]), keyframes, True).tolist() == [510, 540]
    assert _polar_parallel._decoded_from(np.array([517, 540]), keyframes, False).tolist() == [480, 510]


def test_a_keyed_decode_that_fails_midway_falls_back_to_the_same_result(marked_rotor, short_blocks, monkeypatch):
    path, readout_s = marked_rotor
    one = track_polar(path, readout_s=readout_s, workers=1)
    from engine.tacho import video

    real = video.iter_luma_keyed

    def loses_a_frame(p, crop, start, stop, side=False):  # (a decoder that skips one, as a damaged file's may)
        for f in real(p, crop, start, stop, side=side):
            if f.index == 70:
                raise video.KeyedSeekFailed("frame 71 decoded where 70 was next")
            yield f

    monkeypatch.setattr(polar_segments, "iter_luma_keyed", loses_a_frame)
    _same(one, track_polar(path, readout_s=readout_s, workers=2))
    assert short_blocks == []  # (the workers' frames were not used: read in order instead)
    assert _no_worker_left()


def test_a_keyed_seek_that_decodes_a_frame_otherwise_is_caught_at_the_seam(marked_rotor, short_blocks, monkeypatch):
    path, readout_s = marked_rotor
    one = track_polar(path, readout_s=readout_s, workers=1)
    from engine.tacho import video

    real = video.iter_luma_keyed

    def first_frame_off(p, crop, start, stop, side=False):  # (the frame a seek lands on, one grey level off somewhere)
        for f in real(p, crop, start, stop, side=side):
            if start > 0 and f.index == start:
                img = f.image.copy()
                img[5, 5] ^= 1
                f = video.Frame(f.index, f.t_s, img, f.side)
            yield f

    monkeypatch.setattr(polar_segments, "iter_luma_keyed", first_frame_off)
    _same(one, track_polar(path, readout_s=readout_s, workers=2))
    assert short_blocks == []
    assert _no_worker_left()


def test_a_running_segment_is_cut_where_it_and_a_free_worker_finish_together():
    keyframes = np.arange(0, 2000, 30)
    first, stop = 500, 740  # the worker takes frame 500 next, and would go on to 740
    cut = _polar_parallel._cut_at(first, stop, keyframes)
    # the free worker seeks to the frame before the cut: it decodes from the key frame at or before
    # SEEK_BACK frames before that
    kf = keyframes[keyframes <= cut - 1 - _polar_parallel.SEEK_BACK].max()
    mine, theirs = cut - first, stop - kf
    assert abs(mine - theirs) <= 30 and max(mine, theirs) < (stop - first) - _polar_parallel.MIN_GAIN_FRAMES
    # nothing worth cutting: a short rest, or a file whose only key frame is the first
    assert _polar_parallel._cut_at(700, 740, keyframes) is None
    assert _polar_parallel._cut_at(first, stop, np.array([0])) is None


def test_a_limit_is_cut_only_ahead_of_the_frame_its_worker_took():
    limit = polar_segments.Limit(100)
    assert limit.take(10) and limit.at == 10
    assert limit.cut(lambda at: 50) == (50, 100)
    assert limit.take(49) and not limit.take(50)  # the worker stops at the cut
    assert limit.cut(lambda at: 40) is None  # behind the frame it took: left as it was
    assert limit.cut(lambda at: None) is None and limit.stop == 50


def test_a_cut_is_announced_before_its_worker_can_see_it():
    # (a free worker announces its steal from within the cut, so the parent learns of it before the cut
    # segment's end; else that end, short of its old stop, would read as the stream's)
    limit = polar_segments.Limit(10_000)
    events = []
    started = threading.Event()

    def worker():
        i = 0
        while limit.take(i):
            started.set()
            i += 1
        events.append(("stopped", i))

    th = threading.Thread(target=worker)
    th.start()
    started.wait()

    def announce(new, old):
        time.sleep(0.05)  # (the worker, racing on, would stop meanwhile if it could see the cut)
        events.append(("announced", new, old))

    got = limit.cut(lambda at: at + 3, announce)
    th.join()
    assert got is not None and events == [("announced", got[0], 10_000), ("stopped", got[0])]


def test_a_free_worker_takes_the_rest_of_a_slow_one_and_the_result_stays(marked_rotor, short_blocks, monkeypatch):
    path, readout_s = marked_rotor
    one = track_polar(path, readout_s=readout_s, workers=1)
    n = one.frame.size
    real_run, real_cut = polar_segments.run_segment, _polar_parallel._cut_at
    cuts = []

    def run(p, task, ts, out, halt=None):
        if task["start"] == _polar_parallel.segment_bounds(n, 2)[-1][0]:  # the last segment crawls
            limit, take = task["limit"], task["limit"].take  # (the parent's own limit: it cuts this one)
            limit.take = lambda index: time.sleep(0.02) or take(index)
        return real_run(p, task, ts, out, halt)

    def recording_cut(*a):
        c = real_cut(*a)
        cuts.append(c)
        return c

    monkeypatch.setattr(polar_segments, "run_segment", run)
    monkeypatch.setattr(_polar_parallel, "_cut_at", recording_cut)
    # every frame a key frame that a seek starts at, as far as the planning knows: a cut pays even in these
    # short segments (the frames after a seek are checked all the same)
    monkeypatch.setattr("engine.tacho.video.keyframe_indices", lambda path: np.arange(n))
    monkeypatch.setattr(_polar_parallel, "SEEK_BACK", 0)
    monkeypatch.setattr(_polar_parallel, "MIN_GAIN_FRAMES", 2)
    two = track_polar(path, readout_s=readout_s, workers=2)
    assert short_blocks == [n]
    assert any(c is not None for c in cuts), cuts
    _same(one, two)
    assert _no_worker_left()


@pytest.mark.parametrize("workers", [2, 3])
def test_the_first_and_the_last_block_are_shared_by_the_workers(workers):
    # (the first is the probe every later block waits for; the last is measured once its last frame is
    # in, when no decoder has anything left to do: shared, each comes in soonest)
    block = polar.BLOCK_FRAMES
    for n_total in (5 * block, 5 * block - 100, 3 * block + 7):
        bounds = _polar_parallel.segment_bounds(n_total, workers)
        assert bounds[0][0] == 0 and bounds[-1][1] == n_total
        assert all(b == a2 for (_, b), (a2, _) in zip(bounds[:-1], bounds[1:]))
        assert [b for _, b in bounds[:workers]][-1] == block and all(b - a < block for a, b in bounds[:workers])
        last = (n_total - 1) // block * block
        if n_total - last >= block // 2:
            assert [a for a, _ in bounds[-workers:]][0] == last
            assert all(b - a <= (n_total - last) // workers + 1 for a, b in bounds[-workers:])
        else:  # a short last block is measured in no time: not worth the seeks
            assert bounds[-1][0] < last


def test_a_parallel_decode_that_cannot_be_trusted_falls_back_to_the_same_result(marked_rotor, monkeypatch):
    path, readout_s = marked_rotor
    monkeypatch.setattr(polar, "BLOCK_FRAMES", 40)
    monkeypatch.setattr(_polar_parallel, "SEGMENT_FRAMES", 20)

    def fails(*args, **kwargs):
        raise _polar_parallel.ParallelFailed("a seam differs")

    one = track_polar(path, readout_s=readout_s, workers=1)
    monkeypatch.setattr(_polar_parallel, "track_segments", fails)
    _same(one, track_polar(path, readout_s=readout_s, workers=2))
    assert _no_worker_left()


def test_an_error_stops_the_workers(marked_rotor, short_blocks, tmp_path):
    path, readout_s = marked_rotor

    def cancel(done, total):
        if done > 50:
            raise KeyboardInterrupt  # (what a cancelled job's progress raises, as far as the engine knows)

    with pytest.raises(KeyboardInterrupt):
        track_polar(path, readout_s=readout_s, workers=2, progress=cancel)
    assert _no_worker_left()
    bad = tmp_path / "not-a-video.mp4"
    bad.write_bytes(b"\x00" * 4096)
    with pytest.raises(InputError):
        track_polar(str(bad), workers=2)
