"""What a polar worker thread runs: decoding and unwrapping contiguous segments of frames.

The ``polar`` method with ``workers >= 2`` (:func:`engine.tacho.polar.track_polar`)
shares the decoding out: each worker thread takes the next segment of frames
from a queue, decodes it with a single-threaded decoder (two such decoders do
more frames per CPU second than one multi-threaded one; from the key frame at or
before the segment, :func:`~engine.tacho.video.iter_luma_keyed`, where that gives
OpenCV's frames, else with OpenCV's seek), unwraps each frame's
annulus into its polar image and hands the images over run by run. The decoder
and the sampling release the GIL, so threads of one process do this in parallel,
without a process' start-up (its imports: about 0.4 CPU s each, on 2 cores as
much as the measurement of 300 frames) and without copying the images through
files. The parent (:mod:`engine.tacho._polar_parallel`) puts them together block
by block, in frame order, and measures them exactly as it measures the frames it
decodes itself.

Messages to the parent, on the ``out`` queue (``seg`` is the segment's number):

* ``("ready", ident)`` once, when the worker has read the file's timestamps;
* ``("seam", seg, check)``: the frame before the segment (:func:`frame_check`, None
  for a segment starting at 0 or one that got no frame at all), decoded after the
  seek: it must equal the previous segment's last frame (keyed: the segment's first
  frame, which must equal the one the previous segment decoded past its end);
* ``("piece", seg, index, t_s, images, kind, side)`` for each run of the segment's frames
  within one block (``index`` int64, ``t_s`` float64, ``images`` float32
  ``(n, n_radii, n_bins)``, ``kind`` how they were unwrapped: see :func:`run_segment`;
  ``side`` float32 ``(n, 2, crop size)``, their :func:`~engine.tacho.video.side_rows`, or None
  where a frame has none);
* ``("end", seg, n_frames, check)``: the segment is done (``n_frames`` fewer than
  asked: the stream ended, or a free worker cut it short with its :class:`Limit`),
  ``check`` of its last frame (None without any; keyed: of the frame past its end,
  None where the stream ended first);
* ``("split", seg, new, start, stop)``: a worker with nothing left to take cut running segment
  ``seg`` to end at ``start`` and decodes ``[start, stop)`` itself as segment ``new``
  (:class:`Board`; put before ``seg``'s worker can end, so the parent knows of the cut first);
* ``("error", seg, exc)``: the exception that stopped the worker.
"""

from __future__ import annotations

import queue
import threading
import zlib

import numpy as np

from .evidence import AnnulusSampler
from .video import Crop, iter_frames, iter_luma_keyed, keyed_luma_agrees, packet_timestamps


def frame_check(index: int, t_s: float, image: np.ndarray) -> tuple[int, float, int]:
    """What identifies a decoded frame across decoders: its index, timestamp and a CRC-32 of its pixels."""
    return int(index), float(t_s), zlib.crc32(np.ascontiguousarray(image).data)


class ChosenRows:
    """The annulus' radii once the parent has chosen them from the first block (``radii`` None until
    then): a worker unwraps each run of frames it starts after that at them, weighted; before, bare
    at the probe's radii."""

    def __init__(self, radii=None):
        self.radii = None if radii is None else np.asarray(radii, dtype=np.float64).copy()


class Limit:
    """Where a running segment ends, which a worker that has nothing left to do may bring forward to
    take the rest of it (:meth:`cut`, see :class:`Board`); the segment's worker asks before each frame
    (:meth:`take`)."""

    def __init__(self, stop: int):
        self._lock = threading.Lock()
        self.stop = int(stop)
        self.at: int | None = None  # the last frame the worker took

    def take(self, index: int) -> bool:
        """The worker: whether frame ``index`` is still its segment's (and note that it took it)."""
        with self._lock:
            if index >= self.stop:
                return False
            self.at = int(index)
            return True

    def cut(self, choose, on_cut=None) -> tuple[int, int] | None:
        """End the segment at ``choose(at)`` (given the last frame taken, or None before the first) where
        that lies past it; returns ``(new stop, old stop)``, or None (left as it was). ``on_cut(new, old)``
        runs before the worker can see the cut (its next :meth:`take` waits for it)."""
        with self._lock:
            new = choose(self.at)
            if new is None or not (self.at if self.at is not None else -1) < new - 1 < self.stop - 1:
                return None
            old, self.stop = self.stop, int(new)
            if on_cut is not None:
                on_cut(self.stop, old)
            return self.stop, old

    def left(self, start: int) -> int:
        """About how many frames the worker has still to decode (of a segment from ``start``)."""
        at = self.at
        return self.stop - (start if at is None else at + 1)


#: what a worker gets from the task queue when the parent has handed every segment out: look for one to cut
STEAL = "steal"


class Board:
    """The segments the workers are decoding, so that one with nothing left to take can take the rest of
    another's (seen: one decoder alone for the last 0.8 s of a 1080p run-up, the other done).

    The parent sets :attr:`cut_at` (``(first, stop) -> cut frame or None``: where the two would finish
    together) and :attr:`next_id` (the first free segment number) before handing segments out, and
    :meth:`open` once it has handed the last one out. From then on a free worker cuts the running segment
    with the most frames left itself, at once (a cut decided by the parent waited for it to finish
    measuring a block: seen, one block's measurement late, often too late to be worth it).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.running: dict[int, dict] = {}
        self.cut_at = None
        self.next_id = 0
        self.is_open = False

    def open(self, tasks, workers: int) -> None:
        """The parent: every segment is handed out; wake the workers waiting for a task."""
        self.is_open = True
        for _ in range(workers):
            tasks.put(STEAL)

    def begin(self, task: dict) -> None:
        with self._lock:
            self.running[task["seg"]] = task

    def end(self, task: dict) -> None:
        with self._lock:
            self.running.pop(task["seg"], None)

    def steal(self, out) -> dict | None:
        """A free worker: the rest of the running segment with the most frames left, as a new task
        (registered, and announced on ``out``), or None."""
        if not self.is_open or self.cut_at is None:
            return None
        with self._lock:
            for task in sorted(self.running.values(), key=lambda t: -t["limit"].left(t["start"])):
                limit, seg, new_id = task["limit"], task["seg"], self.next_id
                got = limit.cut(lambda at: self.cut_at(task["start"] if at is None else at + 1, limit.stop),
                                lambda new, old: out.put(("split", seg, new_id, new, old)))
                if got is not None:
                    self.next_id += 1
                    rest = dict(task, seg=new_id, start=got[0], stop=got[1], limit=Limit(got[1]))
                    self.running[new_id] = rest
                    return rest
        return None


def run_segment(path: str, task: dict, timestamps, out, halt=None) -> None:
    """Decode and unwrap frames ``[task["start"], task["stop"])`` (see the module's doc).

    ``task``: ``seg``, ``start``, ``stop``, ``crop`` (x0, y0, size),
    ``center`` (crop px), ``tilt`` (the annulus' ellipses, see :class:`AnnulusSampler`), ``n_bins``, ``block_frames``, ``probe`` (the probe's
    radii), ``split`` (the frames before it are the probe block: sampled at the
    probe's radii, weighted), ``chosen`` (a :class:`ChosenRows`) and, optionally,
    ``limit`` (a :class:`Limit`: the segment then ends where it says). A run of
    frames (those of one block) is unwrapped as one of three kinds, which its
    piece names: ``"probe"`` (before ``split``), ``"chosen"`` (at the chosen
    radii, weighted, once they are known) or ``"bare"`` (at the probe's radii,
    unweighted). ``halt``: an event that ends it early (silently).
    """
    seg, start, stop = task["seg"], int(task["start"]), int(task["stop"])
    block = int(task["block_frames"])
    split = int(task["split"])
    center, n_bins = tuple(task["center"]), int(task["n_bins"])
    chosen: ChosenRows = task["chosen"]
    samplers: dict[str, tuple[AnnulusSampler, bool]] = {}  # per kind: the sampler, and whether it weights

    def unwrap(kind: str, gray: np.ndarray) -> np.ndarray:
        if kind not in samplers:
            radii = chosen.radii if kind == "chosen" else task["probe"]
            samplers[kind] = (AnnulusSampler(np.asarray(radii, dtype=np.float64), n_bins, center,
                                             tilt=task.get("tilt")), kind != "bare")
        sampler, weighted = samplers[kind]
        # unweighted ("bare"): the rows are chosen later (by the parent, from the first block), which
        # takes its rows of these samples and weights them exactly as AnnulusSampler.sample would
        return sampler.sample(gray, weighted=weighted)

    keyed = bool(task.get("keyed"))
    # OpenCV's seek: one frame early, the parent checks the seam with it; a keyed decode starts at the
    # segment's first frame, which the previous segment decoded one past its end for that check
    first = start if keyed else max(0, start - 1)
    index: list[int] = []
    times: list[float] = []
    images: np.ndarray | None = None  # the run's images, filled in place
    sides: list = []  # the run's frames' side rows
    kind = "probe"
    last = None
    n_done = 0
    seam_sent = start == 0
    if seam_sent:
        out.put(("seam", seg, None))

    def hand_over():
        side = None if any(x is None for x in sides) else np.stack(sides)
        out.put(("piece", seg, np.asarray(index, np.int64), np.asarray(times, np.float64), images[:len(index)],
                 kind, side))

    limit: Limit | None = task.get("limit")
    past = None  # (keyed) the frame one past the segment's end: the next segment's seam
    if keyed:
        frames = iter_luma_keyed(path, Crop(*task["crop"]), start, stop + 1, side=True)
    else:
        frames = iter_frames(path, Crop(*task["crop"]), start=first, stop=stop, luma_plane="uint8", decode_threads=1,
                             timestamps=timestamps, side=True)
    for fr in frames:
        if halt is not None and halt.is_set():
            return
        if keyed and (fr.index >= stop or (limit is not None and not limit.take(fr.index))):
            past = frame_check(fr.index, fr.t_s, fr.image)
            break  # (past the end, or the parent handed the rest to another worker)
        if not keyed and limit is not None and fr.index >= start and not limit.take(fr.index):
            break  # the parent handed the rest to another worker
        if fr.index < start:
            out.put(("seam", seg, frame_check(fr.index, fr.t_s, fr.image)))
            seam_sent = True
            continue
        if keyed and not seam_sent:
            out.put(("seam", seg, frame_check(fr.index, fr.t_s, fr.image)))
            seam_sent = True
        if not seam_sent:  # (the seek landed past the frame before: the parent falls back)
            out.put(("seam", seg, None))
            seam_sent = True
        if not index:  # a run starts: its kind, and its frames up to the block's (or the probe's) end
            kind = "probe" if fr.index < split else "chosen" if chosen.radii is not None else "bare"
            end = min(stop, (fr.index // block + 1) * block)  # (a cut may end it sooner: see hand_over)
            if fr.index < split:
                end = min(end, split)
        p = unwrap(kind, fr.image)
        if not index:
            images = np.empty((end - fr.index,) + p.shape, np.float32)
        images[len(index)] = p
        sides.append(fr.side)
        index.append(fr.index)
        times.append(fr.t_s)
        last = (fr.index, fr.t_s, fr.image)
        n_done += 1
        if len(index) == images.shape[0]:
            # a block (or the probe) ends here: hand the run over
            hand_over()
            index, times, images, sides = [], [], None, []
    if not seam_sent:
        out.put(("seam", seg, None))
    if index:
        hand_over()
    if keyed:
        out.put(("end", seg, n_done, past))
    else:
        out.put(("end", seg, n_done, None if last is None else frame_check(*last)))


def worker_main(path: str, tasks, out, stop: threading.Event, board: Board | None = None) -> None:
    """A worker thread: segments from ``tasks`` until a None, or until ``stop`` is set (at the next frame;
    see :func:`run_segment`); with ``board``, once the queue is empty and the board open, the rests of the
    others' (:meth:`Board.steal`)."""
    seg = None
    try:
        timestamps = packet_timestamps(path)  # once: every segment's seek checks against them
        keyed_luma_agrees(path)  # (cached: the parent asks it when it plans the segments)
        out.put(("ready", threading.get_ident()))

        def steal_or_wait():
            rest = board.steal(out) if board is not None else None
            return tasks.get() if rest is None else rest

        task = tasks.get()
        while True:
            if task is None or stop.is_set():
                return
            if isinstance(task, str):  # (STEAL)
                task = steal_or_wait()
                continue
            seg = task["seg"]
            if board is not None:
                board.begin(task)  # (a stolen task is on the board already)
            try:
                run_segment(path, task, timestamps, out, stop)
            finally:
                if board is not None:
                    board.end(task)
            try:
                task = tasks.get_nowait()
            except queue.Empty:
                task = steal_or_wait()
    except BaseException as exc:  # handed to the parent, which raises it
        out.put(("error", seg, exc))
