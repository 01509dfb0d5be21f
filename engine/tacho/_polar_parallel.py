"""The polar method's parallel decode, the measuring thread's side: the workers, their segments, the blocks put together.

:func:`engine.tacho.polar.track_polar` with ``workers >= 2`` hands the decoding
and unwrapping to :class:`SegmentPool` (the worker side is
:mod:`engine.tacho.polar_segments`) and measures the blocks that
:func:`track_segments` puts together, in frame order, exactly as it measures the
frames it decodes itself. Anything a read in order would give otherwise raises
:class:`ParallelFailed`, and the caller reads in order.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from . import polar  # (its BLOCK_FRAMES read at call time: the block measurement's own)

#: frames a polar worker decodes after one seek (about: see segment_bounds): a seek decodes from the
#: key frame before the frame 16 ahead of it (OpenCV's), some 20-60 frames, so a segment is long beside
#: that; the polar images of at most workers + SEGMENTS_AHEAD segments wait in memory (at 24 radii
#: and 1440 bins, 33 MB a segment)
SEGMENT_FRAMES = 240
#: segments handed out beyond one per worker: what the workers may decode ahead of the block measured
#: here
SEGMENTS_AHEAD = 1


#: frames OpenCV's seek to frame ``i`` steps back before it looks for a key frame: it decodes from the key
#: frame at or before ``i - SEEK_BACK`` (cap_ffmpeg_impl's first ``delta``); a worker seeks to the frame before
#: its segment, so a segment that starts ``SEEK_BACK + 1`` frames after a key frame decodes the fewest in vain
SEEK_BACK = 16


def _decoded_from(start: np.ndarray, keyframes: np.ndarray | None, keyed: bool) -> np.ndarray:
    """The frame a worker's decoder starts from to give a segment that starts at ``start`` (an array):
    keyed (:func:`~engine.tacho.video.iter_luma_keyed`), the key frame at or before it; with OpenCV's
    seek to the frame before it, the key frame at or before ``SEEK_BACK`` frames before that."""
    kf = np.asarray(keyframes if keyframes is not None and len(keyframes) else [0], dtype=np.int64)
    target = np.asarray(start, dtype=np.int64) - (0 if keyed else 1 + SEEK_BACK)
    return kf[np.maximum(np.searchsorted(kf, target, side="right") - 1, 0)]


def segment_bounds(n_total: int, workers: int, keyframes: np.ndarray | None = None,
                   keyed: bool = False) -> list[tuple[int, int]]:
    """The segments ``[a, b)`` the workers decode, in frame order, covering ``[0, n_total)``.

    The first block (the probe that chooses the annulus' rows, which the blocks after it wait
    for) is shared by all the workers, and so is the last (it is measured only once its last
    frame is in, while no decoder has anything left: shared, it comes in soonest, and the block
    before it is measured while it is decoded; seen: the two blocks of the last two equal
    segments measured one after the other on one core at the end, a tenth of the run; a last
    block shorter than half is measured in no time and is not shared). The rest is cut into equal
    segments of about ``SEGMENT_FRAMES`` (each costs a seek; the workers take them as they come
    free). With ``keyframes`` (:func:`~engine.tacho.video.keyframe_indices`), each start moves by
    at most an eighth of a segment (a quarter of a shared block's share) to where its seek decodes
    the fewest frames before it (seen: 15-57 frames at the equal cuts of a 1080p run-up, 17 moved;
    ``keyed``: the decoders start at key frames, see :func:`_decoded_from`).
    """
    block = polar.BLOCK_FRAMES
    first = min(block, n_total)
    edges = list(np.linspace(0, first, workers + 1).round().astype(int))
    reach = [max(1, first // (4 * workers))] * (len(edges) - 1)
    last = max(first, (n_total - 1) // block * block)  # the last block's first frame
    if n_total - last < block // 2:
        last = n_total  # (a short last block is measured in no time: it goes with the rest)
    rest = last - first
    if rest > 0:
        m = max(1, int(round(rest / SEGMENT_FRAMES)))
        edges += list((first + np.linspace(0, rest, m + 1).round().astype(int))[1:])
        reach += [max(1, int(rest / m) // 8)] * m
    if n_total > last:
        edges += list((last + np.linspace(0, n_total - last, workers + 1).round().astype(int))[1:])
        reach += [max(1, (n_total - last) // (4 * workers))] * workers
    if keyframes is not None and len(keyframes):
        starts = np.asarray(keyframes, dtype=np.int64) + (0 if keyed else SEEK_BACK + 1)  # the cheapest starts
        for i in range(1, len(edges) - 1):
            e, lo, hi = edges[i], edges[i - 1] + 1, edges[i + 1] - 1
            near = starts[(np.abs(starts - e) <= reach[i]) & (starts >= lo) & (starts <= hi)]
            if near.size:
                edges[i] = int(near[np.argmin(np.abs(near - e))])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


#: a running segment is cut for a worker with nothing left only where that ends the decoding this many
#: frames sooner (the new segment's seek decodes from a key frame before it)
MIN_GAIN_FRAMES = 24


def _cut_at(first: int, stop: int, keyframes: np.ndarray | None, keyed: bool = False) -> int | None:
    """Where to end a segment whose worker takes frame ``first`` next and would go on to ``stop``, so that it
    and a free worker that seeks to the rest (from the frame its decoder starts from, :func:`_decoded_from`)
    finish together; None where that gains less than MIN_GAIN_FRAMES."""
    cand = np.arange(first + 2, stop - 1)
    if cand.size == 0:
        return None
    finish = np.maximum(cand - first, stop - _decoded_from(cand, keyframes, keyed))
    j = int(np.argmin(finish))
    if finish[j] > (stop - first) - MIN_GAIN_FRAMES:
        return None
    return int(cand[j])


class ParallelFailed(Exception):
    """The workers cannot give the frames a read in order gives (a seek that decodes otherwise, a lost
    worker): the caller reads them in order instead."""


def _raise(exc: BaseException):
    """A worker's error, where its segment is reached: a keyed decode that cannot go on is the parallel
    decode's failure (the caller reads in order), anything else the error a read in order meets there."""
    from .video import KeyedSeekFailed

    if isinstance(exc, KeyedSeekFailed):
        raise ParallelFailed(str(exc)) from exc
    raise exc


class SegmentPool:
    """The polar workers (threads running :func:`engine.tacho.polar_segments.worker_main`) and their
    queues; :meth:`close` stops them."""

    def __init__(self):
        self.threads: list = []
        self.stop = None
        self.workers = 0
        self.tasks = self.out = None
        self.board = None

    @classmethod
    def start(cls, path: str, workers: int) -> "SegmentPool":
        import queue
        import threading

        from . import polar_segments

        pool = cls()
        try:
            pool.tasks, pool.out = queue.Queue(), queue.Queue()
            pool.workers = int(workers)
            pool.stop = threading.Event()
            pool.board = polar_segments.Board()
            for _ in range(pool.workers):
                thread = threading.Thread(target=polar_segments.worker_main,
                                          args=(path, pool.tasks, pool.out, pool.stop, pool.board),
                                          name="polar-segments", daemon=True)
                thread.start()
                pool.threads.append(thread)
        except BaseException:
            pool.close()
            raise
        return pool

    def get(self, poll_s: float = 0.5):
        """The next message from the workers; :class:`ParallelFailed` when one ended without one."""
        import queue

        while True:
            try:
                return self.out.get(timeout=poll_s)
            except queue.Empty:
                if all(t.is_alive() for t in self.threads):
                    continue
                try:  # (what an ending worker put last may still be on its way)
                    return self.out.get(timeout=poll_s)
                except queue.Empty:
                    raise ParallelFailed("a polar worker thread ended") from None

    def close(self) -> None:
        if self.stop is not None:
            self.stop.set()
        if self.tasks is not None:
            for _ in range(self.workers):
                self.tasks.put(None)
        for thread in self.threads:
            thread.join(timeout=10.0)  # (it stops at its next frame)
        self.threads = []
        self.tasks = self.out = None


def track_segments(path: str, meas, crop, n_total: int, pool: SegmentPool,
                    progress: Callable[[int, int], None] | None) -> int:
    """Feed ``meas`` (polar's block measurement) the frames ``[0, n_total)`` that ``pool``'s workers decode and unwrap;
    returns their number.

    The frames are cut into segments (:func:`segment_bounds`); each worker takes the
    next one, seeks to it (one frame early) and hands its polar images over. Here the blocks are put together in frame order and measured
    (:meth:`_Measure.add_block`) as soon as their frames are in, while the workers
    decode on. Before the first block has chosen the annulus' rows, a worker past
    that block samples all the probe's radii, unweighted; its images are cut to the
    rows and weighted here exactly as :meth:`AnnulusSampler.sample` weights them.
    Once they are chosen, the workers' next runs of frames are unwrapped at them.

    Once every segment is handed out, a worker with nothing left to take cuts the running
    segment with the most frames left where the two then finish together (:func:`_cut_at`:
    the new segment's seek decodes from a key frame at or before it) and decodes its rest
    itself (:class:`~engine.tacho.polar_segments.Board`); a ``split`` message tells this
    side, before the cut segment ends.

    The result is the in-order read's: each segment's first decoded frame, the one
    before it, must be the previous segment's last (index, timestamp and pixels; keyed,
    :func:`~engine.tacho.video.iter_luma_keyed`: its own first frame, which the previous
    segment decodes one past its end), its frames must follow on, and a segment that
    ends early ends the video (as a read in order stops). Otherwise :class:`ParallelFailed`
    (and where a keyed decode cannot go on). A worker's error is raised when its segment
    is reached (a read in order meets it there).
    """
    from .polar_segments import ChosenRows, Limit
    from .video import keyed_luma_agrees, keyframe_indices

    keyframes = keyframe_indices(path)
    # the workers decode from key frames where that gives the frames OpenCV's read gives (seen: every
    # file tried), else with OpenCV's seek (at least SEEK_BACK + 1 frames in vain each)
    keyed = keyframes is not None and keyed_luma_agrees(path)
    # segments by number (a segment cut short hands its rest to a new one), in frame order, and those
    # not handed out yet
    bounds: dict[int, tuple[int, int]] = dict(enumerate(segment_bounds(n_total, pool.workers, keyframes, keyed)))
    order = sorted(bounds)
    pending = list(order)
    split = polar.BLOCK_FRAMES if meas.probing else 0
    # the rows, once the first block has chosen them (given radii: chosen already); each worker's runs
    # of frames after that are unwrapped at them
    chosen = ChosenRows(None if meas.probing else meas.sampler.radii)
    base = dict(crop=(crop.x0, crop.y0, crop.size), center=tuple(meas.sampler.center), tilt=meas.sampler.tilt,
                n_bins=meas.n_bins,
                block_frames=polar.BLOCK_FRAMES, probe=meas.sampler.radii.copy(), split=split, chosen=chosen,
                keyed=keyed)
    segs: dict[int, dict] = {}
    n_held = 0  # segments handed out and not yet measured here (their images may wait in memory)

    def dispatch() -> None:
        nonlocal n_held
        while pending and n_held < pool.workers + SEGMENTS_AHEAD:
            k = pending.pop(0)
            a, b = bounds[k]
            task = dict(base, seg=k, start=a, stop=b, limit=Limit(b))
            segs[k] = dict(seam=False, pieces=[], end=None, error=None)
            pool.tasks.put(task)
            n_held += 1
            if not pending:
                pool.board.open(pool.tasks, pool.workers)

    # (looked up at each cut, so that a test can watch it)
    pool.board.cut_at = lambda first, stop: _cut_at(first, stop, keyframes, keyed)
    pool.board.next_id = len(bounds)

    def pump() -> None:
        nonlocal n_held
        msg = pool.get()
        kind, k = msg[0], msg[1]
        if kind == "ready":
            return
        if k not in segs:  # (an error before any segment: reading the file's timestamps)
            if kind == "error":
                raise msg[2]
            return
        st = segs[k]
        if kind == "seam":
            st["seam"] = (msg[2],)
        elif kind == "piece":
            st["pieces"].append(msg[2:])
        elif kind == "end":
            st["end"] = msg[2:]
        elif kind == "split":  # (a free worker took the rest of segment k: before k's end, see Board)
            new, s_new, b = msg[2:]
            bounds[k] = (bounds[k][0], s_new)
            bounds[new] = (s_new, b)
            order.insert(order.index(k) + 1, new)
            segs[new] = dict(seam=False, pieces=[], end=None, error=None)
            n_held += 1
        elif kind == "error":
            st["error"] = msg[2]

    dispatch()
    done = 0
    prev_last = None
    block: dict | None = None  # the block being put together: its frames' index, t_s and images

    def finish_block() -> None:
        nonlocal block
        n, lead = block["n"], block["lead"]
        stack = block["stack"][:lead + n]
        led = bool(lead) and meas.leads(block["first"])
        if lead and not led:
            stack = stack[1:]
        elif led:
            stack[0] = meas.before[1]  # (the slot kept in front: the block is not copied to put it there)
        side = None if any(x is None for x in block["side"]) else np.concatenate(block["side"])
        meas.add_block(np.concatenate(block["index"]), np.concatenate(block["t"]), stack, led=led, side=side)
        block = None
        if chosen.radii is None and not meas.probing:
            chosen.radii = meas.sampler.radii.copy()

    i = 0
    while i < len(order):
        k = order[i]
        i += 1
        a = bounds[k][0]
        st = segs[k]
        while st["seam"] is False and st["error"] is None:
            pump()
        if st["error"] is not None:
            _raise(st["error"])
        if k > 0 and st["seam"][0] != prev_last:
            raise ParallelFailed(f"frame {a if keyed else a - 1} decoded after a seek differs from the one read on to it")
        expect = a
        while True:
            while not st["pieces"] and st["end"] is None and st["error"] is None:
                pump()
            if st["error"] is not None and not st["pieces"]:
                _raise(st["error"])
            if not st["pieces"]:
                break  # the segment's end
            index, t_s, images, kind, side = st["pieces"].pop(0)
            n = index.size
            if not (index[0] == expect and np.all(np.diff(index) == 1)):
                raise ParallelFailed(f"segment from frame {a}: frames {index[0]}.. where {expect} was next")
            expect += n
            n_bins = meas.n_bins
            if block is None:
                b0 = int(index[0]) // polar.BLOCK_FRAMES * polar.BLOCK_FRAMES
                size = min(b0 + polar.BLOCK_FRAMES, n_total) - b0
                lead = int(b0 > 0 and not meas.probing)  # a slot in front for the frame before the block
                block = dict(first=b0, n=0, lead=lead, index=[], t=[], side=[],
                             stack=np.empty((lead + size, meas.sampler.radii.size, n_bins), np.float32))
            at = block["lead"] + block["n"]
            dst = block["stack"][at:at + n]
            if kind != "bare":
                if images.shape[1] != dst.shape[1]:
                    raise ParallelFailed("a segment was unwrapped at other radii than its block's")
                dst[...] = images
            else:
                # bare probe samples: this block's rows of them, weighted as the chosen sampler weighs
                np.multiply(images[:, meas.rows], meas.sampler.row_weight, out=dst)
            del images
            block["index"].append(index)
            block["t"].append(t_s)
            block["side"].append(side)
            block["n"] += n
            if progress is not None:
                for j in range(n):
                    progress(done + j + 1, n_total)
            done += n
            if block["lead"] + block["n"] == block["stack"].shape[0]:
                finish_block()
        n_frames, prev_last = st["end"]
        b = bounds[k][1]  # (where it was cut, if it was: the end has come, so it stays there)
        del segs[k]
        n_held -= 1
        if n_frames < b - a:
            break  # the stream ended inside this segment: so does a read in order
        dispatch()
    if block is not None and block["n"]:
        finish_block()
    return done
