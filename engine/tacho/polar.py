"""The general tachometer (the ``polar`` method): any rotating part, no screw head needed.

Measurement
-----------
An annulus around the rotation axis (:func:`engine.tacho.roi.auto_center`, or
given) is unwrapped into a radius x angle image per frame
(:class:`~engine.tacho.evidence.AnnulusSampler`); its radii are, unless given,
where the image changes from frame to frame (the radial profile of the
frame-to-frame change over the first block). Per block of frames
(:data:`~engine.tacho.evidence.BLOCK_FRAMES`, the only polar images ever
held) the angular spectra of consecutive images are circularly correlated
(:func:`~engine.tacho.evidence.pair_rotation`: sub-degree by band-limited
peak interpolation) with the static scene removed
(:func:`~engine.tacho.evidence.static_spectrum`: the block mean, then split
by least squares from the turning rotor, which a slow start leaves in the
mean; the split is made again along the track it gives until that settles). Only the multiples of the symmetry order ``N`` are correlated: that is
all an N-fold rotor tells anyway, and it drops the side-bands that anything
fixed on screen (a light gradient, perspective, an axis off the annulus'
centre, e.g. a hand-held camera drifting) puts in between. The rotations are
integrated to an angle track at the frames' real timestamps and
differentiated and low-passed to the IAS exactly as the hex method does
(:func:`~engine.tacho.ias.ias_lowpassed`).

Rolling shutter (``readout_s`` > 0): a row exposed later shows the rotor
turned further, a purely angular warp of each polar row that grows with the
*true* speed, known only once the alias is. So the blocks wait in a temporary
file (float16, at most ``MAX_SPILL_BYTES``) and, once each stretch's alias is
resolved, are measured again with that speed's warp undone.

Symmetry and aliasing
---------------------
A rotor whose pattern repeats ``N`` times per turn (``N`` blades) looks the
same after ``360/N`` deg: one frame pair tells its rotation only modulo
``360/N`` deg, i.e. its speed modulo ``60 * fps / N`` rpm. ``N`` is the
strongest harmonic of the moving part's angular profile, reduced to its
fundamental (:func:`~engine.tacho.evidence.symmetry_order`; ``symmetry=N``
overrides it), judged with the rolling shutter's shear undone (searched: it
moves an N-fold pattern's power to N +- 1) and without the first-harmonic
change a shaking camera's translation makes. The increments are followed continuously (each frame's
rotation is the alias nearest the speed so far), which fixes the speed up to
one constant alias per stretch of video (a weak stretch longer than
``GAP_S`` starts a new one); that alias is resolved by

1. ``rpm_range=(lo, hi)`` (signed rpm, counter-clockwise positive; with
   ``either_direction`` a range of magnitudes, in one pass) when only one
   alias' median speed lies in it;
2. a once-per-revolution feature (a paint mark, a taped blade, a blade that
   differs, a hub that runs out of true): the frames turned back along the
   right angle track add up to the rotor's own pattern, whose harmonics that
   are not multiples of ``N`` then add up coherently; along a track off by
   ``k * 360/N`` deg per frame they smear out, as does what is fixed on
   screen (a track turning by about 360/p deg per frame, p <= 3, holds that
   still and is left out of the comparison). This is the consecutive-frame
   test "the peak at the true lag is higher than at lag + 360/N" made over
   the whole stretch, which a lens or perspective warp cannot fake;
3. continuity from standstill: where the rotor visibly stands still (the
   nearest alias ~0 for at least 0.2 s) and, in the same stretch, is also seen
   turning (faster than ``STILL_EXIT_DEG_PER_FRAME`` along that alias: a rotor
   strobing at ``k * 360/N`` deg per frame looks still throughout), the speed
   there is taken as 0 and followed from there.

Evidence that disagrees (a mark against a standstill) leaves it ambiguous.
Where nothing resolves it, ``ambiguous`` is True, no sample is valid and the
verdict is ``degraded`` (the rotation is measured, only its alias is not
known; noise, black or no rotation stay ``unusable``), ``candidates_rpm`` lists the median speed of each
alias (nearest zero first, within half a turn per frame or within
``rpm_range``) and ``reason`` says so in plain words. Without symmetry
(``N = 1``) the speed is taken as less than half a turn per frame.

Validity and verdict
--------------------
A valid sample is meant to be right to within 2 %: samples are invalid at the
low-pass' ends, near a weak correlation peak (< 0.3) or a jump, where the
low-pass bends the speed off (a fast run-up), below 5 % of the top speed or
``MIN_DEG_PER_FRAME`` per frame, where the alias is unresolved, and where the
inner and the outer half of the annulus' rows, measured each on its own, read
speeds more than ``HALVES_REL`` apart (a rigid rotor turns both alike; a bias of
the measurement, such as heavy compression of a blurred mark, mostly does not).
A frame pair is not trusted at all (the continuity does not follow it) where
the rotation read from consecutive frame *differences*, which hold nothing
fixed on screen, is off the one measured with the static scene split off by more
than ``DIFF_AGREE_DEG`` and ``DIFF_AGREE_REL`` of it: the split has failed there (a sharp rotor at rest in
the block outweighs the same rotor turning blurred). The verdict is an
:class:`~engine.tacho.quality.Assessment` (``good``, ``degraded``,
``unusable`` with reasons; ``hexagon_found`` is always False here): no
consistent rotation (noise, black) or nothing turning is ``unusable``.

Conventions: angles in radians and speeds counter-clockwise positive as seen
in the video (on screen, image y down); ``rpm_range`` and ``candidates_rpm``
are signed rpm in the same convention (a clockwise fan at 250 rpm is
``-250``; give ``(-300, -200)`` for it).

Public API: :func:`track_polar`, :class:`PolarResult`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
import scipy.fft

from ..errors import BadParameter, InputError
from .evidence import (
    BLOCK_FRAMES, AnnulusSampler, fill_occluded, harmonic_power, lighting_gain, occluded_samples, pair_rotation,
    rotor_pattern, static_spectrum, symmetry_order,
)
from .ias import ias_lowpassed
from .quality import (
    GOOD_VALID, MIN_PEAK, MIN_VALID_RUN, SPEED_FLOOR_REL, USABLE_VALID, Assessment, settled_mask, turning_share,
    smoothing_bias, unbiased, without_short_runs,
)
from .roi import rotation_center
from .video import crop_for, iter_frames, prefetched, probe

__all__ = ["track_polar", "PolarResult"]

_log = logging.getLogger(__name__)

TWO_PI = 2.0 * np.pi

#: a pair's correlation peak below this spoils the samples around it (not "right to 2 %")
VALID_PEAK = 0.3
#: radii sampled before the annulus is chosen, and the most kept
PROBE_RADII = 36
MAX_RADII = 24
#: frames measured at all the probe's radii while nothing turns, at most (their power per radius waits for the
#: rows chosen: 9 kB a frame); past them the rows are chosen on what there is
PROBE_MAX_FRAMES = 3600
#: a row belongs to the annulus when its frame-to-frame change is above this fraction of the strongest row's (amplitude)
MOVING_ROW = 0.3
#: highest symmetry order looked for
MAX_SYMMETRY = 64
#: harmonics used for the once-per-revolution test
MARK_ORDERS = 64
#: once-per-revolution feature: coherence of the best alias track (about 1 or less: incoherent), its lead
#: over the next (in the same units) and its ratio to it (an alias off by k * 360/N deg per frame stays
#: coherent in the harmonics m with m * k a multiple of N, e.g. the even ones for N = 12, k = 6)
MARK_COHERENCE = 3.0
MARK_MARGIN = 2.0
MARK_RATIO = 1.5
#: orders of what is fixed on screen (gradients, perspective, shear) the once-per-revolution test guards against
FIXED_ORDERS = 3
#: standstill: the nearest alias below this per frame for at least STILL_RUN_S (and STILL_RUN_MIN pairs)
STILL_DEG_PER_FRAME = 1.0
STILL_RUN_S = 0.2
STILL_RUN_MIN = 5
#: and it must also be seen turning faster than this per frame (along the same alias) for as long
STILL_EXIT_DEG_PER_FRAME = 5.0
#: a standstill is also a strobe when the rotor looks blurrier there than where it is seen turning:
#: its power at the pattern's harmonics there below this share of the sharpest turning frames'
STILL_SHARP_RATIO = 0.5
#: pairs within this of standstill do not count for the once-per-revolution test (what is fixed on screen stays put)
MARK_MIN_DEG_PER_FRAME = 2.0
#: and, per alias track, its pairs that turn what is fixed on screen (orders 1..FIXED_ORDERS) by less than
#: this per frame: along them a static residue (a highlight, a gradient, the shear) adds up as if it turned
#: with the rotor (seen: a run-down whose wrong alias stood nearly still for 1.5 s won 6.5 to 1.9)
MARK_FIXED_DEG_PER_FRAME = 8.0
#: continuity survives weak stretches up to this long
GAP_S = 0.3
#: the speed a pair is predicted at: the line through this many last trusted speeds (an accelerating
#: rotor's next rotation; the median of the last three lags it by two frames' change)
TREND_PAIRS = 4
#: a strong pair whose increment jumps off the predicted one by more than this is not trusted
JUMP_DEG = 4.0
JUMP_REL = 0.1
#: aliases named in a reason (all of them, up to MAX_CANDIDATES, are in candidates_rpm): the rest are
#: counted. Every alias within half a turn per frame is as possible as the next, and the listing once
#: stopped at six of ten, leaving out a shaken rotor's true 590 rpm
N_CANDIDATES = 8
MAX_CANDIDATES = 64
#: aliases nearest the middle of each rpm_range whose shear a kept block is measured for
UNSHEAR_ALIASES = 8
#: a speed that moves by more than this share when the static scene is fitted on the turning frames alone
#: is not confirmed (half the 2 % a valid sample must be within)
SPLIT_REL = 0.01
#: a pair error repeating every q frames (q in CYCLE_ORDERS), over CYCLE_WINDOW repeats, past an F test at
#: CYCLE_P and q CYCLE_REL of the rotation peak to peak (one pair in q off by that much moves the speed by
#: CYCLE_REL, half the 2 % a valid sample may be off): the codec's (seen: a 3-blade run-up at crf 32 through a
#: third of a pitch a frame, every third pair 2 deg short, 5.6 %; the real ceiling fan's frame types make one
#: pair in three 2.4 % apart, its speed right)
CYCLE_ORDERS = (2, 3, 4, 5)
CYCLE_WINDOW = 5
CYCLE_P = 1e-3
CYCLE_REL = 0.01
#: samples this close to a standstill (s) are not confirmed
STOP_GUARD_S = 0.5
#: slower than this per frame, a speed is not confirmed (its rotation between frames is too small to be
#: measured to 1 %)
MIN_DEG_PER_FRAME = 3.0
#: ... and within this share of the pattern's repeat of a whole number of repeats per frame (where that is
#: less than MIN_DEG_PER_FRAME), it is not confirmed either (see the near-strobe test in _validity)
NEAR_STROBE_REPEAT = 0.1
#: splits of each block into the static scene and the rotor, each along the track the last one gave,
#: at most; they stop once no pair's rotation changes by more than STATIC_SETTLED_RAD
#: the speeds of the annulus' inner and outer half of rows may differ by this much of the speed (see
#: _assemble's halves check: a rigid rotor turns both alike)
HALVES_REL = 0.01
STATIC_PASSES = 6
STATIC_SETTLED_RAD = 1e-4
#: a pair is not trusted where the rotation read from frame differences (DIFF_PEAK or higher) is off the
#: static split's by more than DIFF_AGREE_DEG and DIFF_AGREE_REL of it (as the continuity's jump guard: a
#: failed split, not the few tenths of a degree two good readings differ by)
DIFF_PEAK = 0.7
DIFF_AGREE_DEG = 4.0
DIFF_AGREE_REL = 0.1
#: and only in runs of at least this many consecutive readings that disagree: a failed split spoils a
#: stretch, while near a strobe (the pattern nearly still, its differences mostly noise) one reading
#: alone can be off at a high peak (seen: 15.8 deg against a true 0.1, peak 0.85, on a 10-fold hub
#: that its standstill then no longer resolved)
DIFF_RUN = 3


@dataclass
class PolarResult:
    """What :func:`track_polar` measured.

    Per-sample arrays (one per decoded frame) are numpy arrays; speeds are
    rev/s and angles rad, counter-clockwise positive as seen in the video.
    """

    path: str
    center_x: float  # rotation centre at the first frame, full-frame px
    center_y: float
    radii_px: tuple[float, float]  # the annulus (r1, r2)
    n_bins: int  # angular bins of the unwrapped annulus
    fps: float  # median frame rate of the timestamps
    frame: np.ndarray  # (n,) frame index
    t_s: np.ndarray  # (n,) sample time: frame timestamp + readout_s * centre row / height
    angle_rad: np.ndarray  # (n,) unwrapped rotation (the chosen alias), 0 at the first frame
    increment_rad: np.ndarray  # (n,) rotation from the previous frame (element 0: 0)
    rev_per_s: np.ndarray  # (n,) low-passed IAS of the chosen alias (see ``valid``)
    valid: np.ndarray  # (n,) bool: right to within 2 %
    peak: np.ndarray  # (n,) normalised correlation peak of the pair ending at the frame (NaN for frame 0)
    symmetry: int  # N: the pattern repeats N times per turn
    symmetry_source: str  # "detected" or "given"
    ambiguous: bool  # the alias could not be resolved (then no sample is valid)
    resolved_by: str | None  # "rpm_range", "once-per-revolution feature", "standstill", "no symmetry" or None
    candidates_rpm: list[float]  # median rpm of the aliases considered, nearest zero first (signed)
    candidates_t_s: tuple[float, float] | None  # the stretch (s) the candidates are the median speeds of
    reason: str  # plain-language statement of what is known about the speed
    quality: Assessment
    readout_s: float = 0.0
    lowpass_order: int = 50
    lowpass_cutoff: float = 0.1
    rpm_range: tuple[float, float] | None = None
    rpm_either_direction: bool = False  # rpm_range bounds the magnitude: either direction
    elapsed_s: float = 0.0
    stats: dict = field(default_factory=dict)
    #: (tilt_deg, axis_deg): the rotor seen obliquely, its annulus sampled along ellipses (None: face on)
    tilt: tuple[float, float] | None = None
    #: per block whose lighting gain on the rows (flicker bands) was undone: (first frame, the gain's rms)
    lighting: list[tuple[int, float]] = field(default_factory=list)
    #: share of the annulus' samples seen through something fixed in front of the rotor (a guard), filled
    occluded_share: float = 0.0

    @property
    def verdict(self) -> str:
        return self.quality.verdict

    @property
    def reasons(self) -> list[str]:
        return self.quality.reasons

    @property
    def rpm(self) -> np.ndarray:
        """Speed in rpm, NaN where invalid."""
        return np.where(self.valid, self.rev_per_s * 60.0, np.nan)

    @property
    def median_rpm(self) -> float | None:
        """Median rpm of the valid samples (None without any)."""
        return float(np.median(self.rev_per_s[self.valid]) * 60.0) if self.valid.any() else None

    def meta_polar(self) -> dict:
        """What a track result carries as ``meta.polar``: the annulus, the symmetry, what was undone, and how the
        alias was settled (JSON-ready)."""
        r1, r2 = self.radii_px
        return {
            "radii_px": [float(r1), float(r2)], "symmetry": int(self.symmetry),
            # (seen obliquely: the annulus' circles of these radii are ellipses, foreshortened by cos(tilt)
            # across the axis, axis_deg from the image's x axis towards its y axis)
            "tilt_deg": 0.0 if self.tilt is None else float(self.tilt[0]),
            "tilt_axis_deg": None if self.tilt is None else float(self.tilt[1]),
            # (the blocks whose lighting gain on the rows, a rolling shutter's flicker bands, was undone)
            "lighting_bands": [{"first_frame": int(f), "gain_rms": round(float(r), 4)} for f, r in self.lighting],
            # (the share of the annulus seen through something fixed in front of the rotor, filled from around it)
            "occluded_share": round(float(self.occluded_share), 4),
            "symmetry_source": self.symmetry_source, "resolved_by": self.resolved_by, "reason": self.reason,
        }

    def as_dict(self) -> dict:
        """JSON-ready summary and samples (NaN as None): :meth:`meta_polar` and the rest."""

        def lst(a):
            return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, dtype=np.float64)]

        return {
            "method": "polar",
            "path": self.path,
            "center": [self.center_x, self.center_y],
            **self.meta_polar(),
            "n_bins": self.n_bins,
            "fps": self.fps,
            "ambiguous": self.ambiguous,
            "candidates_rpm": list(self.candidates_rpm),
            "candidates_t_s": None if self.candidates_t_s is None else list(self.candidates_t_s),
            "rpm_range": None if self.rpm_range is None else list(self.rpm_range),
            "rpm_either_direction": self.rpm_either_direction,
            "median_rpm": self.median_rpm,
            "quality": {**self.quality.as_dict(), "stats": self.quality.stats},
            "readout_s": self.readout_s,
            "lowpass_order": self.lowpass_order,
            "lowpass_cutoff": self.lowpass_cutoff,
            "elapsed_s": self.elapsed_s,
            "frame": [int(i) for i in self.frame],
            "t_s": lst(self.t_s),
            "angle_rad": lst(self.angle_rad),
            "rev_per_s": lst(self.rev_per_s),
            "valid": [bool(v) for v in self.valid],
            "peak": lst(self.peak),
        }


# --- streaming measurement -------------------------------------------------------

def _n_bins_for(r_max: float) -> int:
    """Angular bins: about one per 1.5 px at the outer radius, 720..1440."""
    need = TWO_PI * r_max / 1.5
    for b in (720, 1080, 1440):
        if b >= need:
            return b
    return 1440


class _Measure:
    """Streams frames through the annulus, block by block; keeps only per-frame numbers."""

    def __init__(self, radii: np.ndarray, n_bins: int, center: tuple[float, float], probing: bool,
                 symmetry: int | None, readout_s: float = 0.0, frame_height: int = 1080,
                 rpm_range: list[tuple[float, float]] | None = None, tilt: tuple[float, float] | None = None):
        self.readout_per_px = readout_s / frame_height  # s per image row
        self.rpm_range = rpm_range  # signed intervals (see _ranges_of)
        # rolling shutter: per alias offset k, the pairs' rotation measured with the shear of that speed
        # undone (:meth:`unsheared`), from the blocks kept in ``spill`` until the alias is known
        self.alt: dict[int, dict[int, tuple[float, float]]] = {}
        self.alt_blocks: dict[int, set[int]] = {}  # per alias, the kept blocks measured for it so far
        self.spill = _Spill()
        # (seen obliquely: the annulus' circles are ellipses in the image, see AnnulusSampler)
        self.sampler = AnnulusSampler(radii, n_bins, center, tilt=tilt)
        self.n_bins = n_bins
        self.probing = probing  # radii not chosen yet: the first block decides
        self.rows: np.ndarray | None = None  # the probe's rows it chose
        self.symmetry = symmetry
        self.block: int | None = None
        self.polar: list[np.ndarray] = []
        self.frames: list[int] = []
        self.side: list[np.ndarray | None] = []  # the block's frames' side_rows (None: not read)
        # per block whose lighting gain was undone (see _undo_lighting): its first frame and the gain's rms
        self.lighting: list[tuple[int, float]] = []
        # the annulus' samples seen through something fixed in front of the rotor, filled in every block
        # (see evidence.occluded_samples; found in the first block, None: none)
        self.occluded: np.ndarray | None = None
        self.before: tuple[int, np.ndarray] | None = None
        self.power: np.ndarray | None = None
        self.power_unsheared: np.ndarray | None = None  # (while the symmetry is not known: see _sheared_out_power)
        # per frame
        self.index: list[int] = []
        self.t: list[float] = []
        self.lag: list[float] = []
        self.lag_alt: list[float] = []  # with the static scene fitted on the turning frames alone
        # the rotation seen on the inner and on the outer half of the rows, each on its own (NaN: one row)
        self.lag_in: list[float] = []
        self.lag_out: list[float] = []
        self.height: list[float] = []
        # per frame, the pair's rotation disagrees with the one read from frame differences (not trusted)
        self.diff_doubt: list[bool] = []
        # per frame, the annulus' power at harmonics 1..MARK_ORDERS (summed over radii): how sharp the
        # pattern is (motion blur and the rolling shutter's shear take it from the high harmonics)
        self.sharp: list[np.ndarray] = []
        self.selection: dict = {}
        # per block measured at all the probe's rows while nothing turned: its first frame's place in ``sharp``
        # and its frames' power per row and harmonic 1..MARK_ORDERS (see _sharp_at_rows)
        self.probe_power: list[tuple[int, np.ndarray]] = []
        self.probe_power_frames = 0
        self.cont = _Continuity()
        self.marks = _MarkEvidence()

    def add(self, index: int, t_s: float, gray: np.ndarray, side: np.ndarray | None = None) -> None:
        """One frame: its crop ``gray`` and, if read, its :func:`~engine.tacho.video.side_rows`."""
        b = index // BLOCK_FRAMES
        if self.block is not None and b != self.block:
            self._flush()
        self.block = b
        self.polar.append(self.sampler.sample(gray))
        self.side.append(side)
        self.frames.append(index)
        self.index.append(index)
        self.t.append(t_s)

    def _choose_rows(self, stack: np.ndarray) -> np.ndarray:
        """Rows of the annulus where things move: frame-to-frame change per radius (the probe block)."""
        w = self.sampler.row_weight[:, 0].astype(np.float64)
        if stack.shape[0] < 3:
            return np.arange(stack.shape[1])
        d = np.diff(stack, axis=0)
        e = np.einsum("ijk,ijk->j", d, d, dtype=np.float64) / (d.shape[0] * d.shape[2]) / (w * w)
        floor = float(np.percentile(e, 15))
        amp = np.sqrt(np.maximum(e - floor, 0.0))
        self.selection = {"row_change": e.tolist()}
        if not amp.max() > 0 or not np.sqrt(e.max()) > 1.5 * np.sqrt(max(floor, 1e-12)):
            return np.arange(stack.shape[1])  # nothing stands out: keep the whole probe
        rows = np.flatnonzero(amp >= MOVING_ROW * amp.max())
        rows = np.arange(rows[0], rows[-1] + 1)
        if rows.size > MAX_RADII:
            rows = rows[np.round(np.linspace(0, rows.size - 1, MAX_RADII)).astype(int)]
        return rows

    def add_block(self, index: np.ndarray, t_s: np.ndarray, stack: np.ndarray, led: bool = False,
                  side: np.ndarray | None = None) -> None:
        """A whole block's frames at once, their polar images already unwrapped (``stack``, as
        :meth:`add` would have stacked them): what the parallel decode hands over. ``led``: ``stack[0]``
        is the image of the frame before the block (:meth:`leads`), the block's from ``stack[1]`` on.
        ``side``: the block's frames' side rows, stacked (None: not read)."""
        if self.frames:
            self._flush()
        self.block = int(index[0]) // BLOCK_FRAMES
        self.frames = [int(i) for i in index]
        self.side = [] if side is None else list(side)
        self.index.extend(self.frames)
        self.t.extend(float(x) for x in t_s)
        self._measure_block(stack, led)

    def leads(self, first: int) -> bool:
        """Whether the frame before ``first`` was measured last: it then leads the pairs of the block
        from ``first`` on (its image is ``self.before[1]``)."""
        return self.before is not None and self.before[0] == first - 1

    def _flush(self) -> None:
        if not self.frames:
            return
        if not self.probing and self.leads(self.frames[0]):
            # stacked with the frame before: the block is not copied a second time to put it in front
            self._measure_block(np.stack([self.before[1]] + self.polar), led=True)
        else:
            self._measure_block(np.stack(self.polar))

    def _undo_lighting(self, own: np.ndarray) -> None:
        """Divide the block's own polar images ``own`` (in place) by the lighting gain on their rows, where
        :func:`~engine.tacho.evidence.lighting_gain` sees one in the block's side rows."""
        if not self.side or any(x is None for x in self.side) or len(self.side) != own.shape[0]:
            return
        found = lighting_gain(np.stack(self.side))
        if found is None:
            return
        gain, rms = found
        # (each sample takes its nearest row's gain: the gain is smooth over many rows)
        rows = np.clip(np.rint(self.sampler.map_y), 0, gain.shape[1] - 1).astype(np.intp)
        for j in range(own.shape[0]):
            own[j] /= gain[j][rows]
        self.lighting.append((int(self.frames[0]), rms))

    def _measure_block(self, stack: np.ndarray, led: bool = False) -> None:
        """Measure the block of ``self.frames``, whose polar images are ``stack`` (``led``: after the
        image of the frame before them)."""
        # (before anything is read off them: the frame before the block, if it leads, was its own block's)
        self._undo_lighting(stack[1:] if led else stack)
        self.side = []
        still_probe = False
        if self.probing:
            if self.probe_power_frames < PROBE_MAX_FRAMES and _nothing_turns(stack, self.n_bins):
                # a block in which nothing turns (a machine filmed from rest) tells only the codec's noise of
                # where the rotor is, and nothing of what is fixed in front of it: it is measured at all the
                # probe's rows, and the next block chooses (seen: a 10-blade run-up after 4 s of rest measured
                # at 4 rows that took a ring of still wall beyond its blades, whose half of the rows turned
                # 0 deg a frame, and the halves' test confirmed none of its samples)
                still_probe = True
                self.rows = np.arange(self.sampler.radii.size)
                self.occluded = None
            else:
                rows = self._choose_rows(stack)
                self.rows = rows  # (the parallel decode unwraps the later frames at these rows only)
                stack = stack[:, rows]
                probe = self.sampler
                self.sampler = AnnulusSampler(probe.radii[rows], self.n_bins, probe.center, tilt=probe.tilt)
                self.probing = False
                self.occluded = occluded_samples(stack)
                if self.before is not None and self.before[1].shape[0] != rows.size:
                    # (the frame before, from a block in which nothing turned: at this block's rows, filled)
                    before = self.before[1][rows][None]
                    if self.occluded is not None:
                        fill_occluded(before, self.occluded)
                    self.before = (self.before[0], before[0])
                self._sharp_at_rows(rows, probe)
        if self.occluded is not None:
            # (the frame before the block, if it leads, was filled with its own block: filling is idempotent)
            fill_occluded(stack, self.occluded)
        lead = led or self.leads(self.frames[0])
        if lead and not led:
            stack = np.concatenate([self.before[1][None], stack])
        self.before = (self.frames[-1], stack[-1])
        own = slice(1 if lead else 0, None)
        spec = scipy.fft.rfft(stack, axis=2)  # (scipy's pocketfft keeps float32: ~3x numpy's here)
        k_top = spec.shape[2] - 1
        if self.symmetry is None:
            mean = spec.mean(axis=0)
            moving = spec - mean

            def moving_at(cols):
                return moving[:, :, cols]

            # (for the symmetry test: without what a shaking camera's translation puts in the first harmonic;
            # only the orders it looks at, 0..MAX_SYMMETRY)
            low = slice(0, min(MAX_SYMMETRY, k_top) + 1)
            p = _power_without_translation(moving[own][:, :, low], mean[:, low], self.sampler.radii)
            self.power = p if self.power is None else self.power + p
            # the rolling shutter's shear spreads an N-fold pattern's power to N +- 1 (seen: a fast
            # 10-blade rotor whose 9th harmonic outweighed its 10th): the symmetry is judged unsheared
            unsheared = _sheared_out_power(stack[own], self.sampler.radii)
            u = p if unsheared is None else unsheared
            self.power_unsheared = u if self.power_unsheared is None else self.power_unsheared + u
            every = np.arange(1, k_top + 1)
            lag_all, h_all = pair_rotation(moving[:, :, 1:], every, self.n_bins)  # (a view: every is 1..k_top)
            if _moves(h_all[own], lag_all[own]):
                self.symmetry = symmetry_order(self.power_unsheared, MAX_SYMMETRY)
        else:
            # the symmetry known: only its harmonics and the marks' move on from here (the same numbers as
            # the whole spectrum's less its mean, taken at them: the mean is a sum over frames per harmonic)
            def moving_at(cols):
                sub = spec[:, :, cols]
                return sub - sub.mean(axis=0)

        n_sym = self.symmetry or 1
        harm = np.arange(n_sym, k_top + 1, n_sym)
        # first pass: the mean as the static scene; its angle track then splits the
        # static scene from the rotor (a slow or still rotor is part of the mean)
        lag1, _ = pair_rotation(moving_at(harm), harm, self.n_bins)
        full = spec[:, :, harm]
        sub = full - static_spectrum(full, _local_track(lag1, n_sym), harm)
        lag, height = pair_rotation(sub, harm, self.n_bins)
        for _ in range(STATIC_PASSES - 1):
            # the first track is pulled towards standstill by the rotor held in the mean, and the split
            # it gives is off by that much: split again along the track it gave, until it settles
            # (seen: a rotor approaching a stop measured 4 % slow, and valid)
            sub = full - static_spectrum(full, _local_track(lag, n_sym), harm)
            before = lag
            lag, height = pair_rotation(sub, harm, self.n_bins)
            # (lags are in [0, 2 pi) and known modulo the symmetry angle: compare them so, on strong pairs)
            per = TWO_PI / n_sym
            d = _nearest_zero(lag - before, per)
            sure = np.isfinite(d) & (np.nan_to_num(height, nan=0.0) >= MIN_PEAK)
            if not (sure.any() and float(np.max(np.abs(d[sure]))) > STATIC_SETTLED_RAD):
                break
        # frame differences hold nothing fixed on screen, so they read the rotation without any static split:
        # where they clearly disagree with it, the split has failed and the pair is not trusted (seen: a
        # 12-blade stop-start whose rotor at rest, sharp, outweighed it turning, blurred, in every frame of
        # the block: 0 mod 30 deg read at peaks of 0.98 for 1.7 s turning 51 deg per frame)
        doubt = _differences_disagree(full, lag, harm, n_sym, self.n_bins)
        self.diff_doubt.extend(doubt[own].tolist())
        # the same rotation on the inner and on the outer half of the rows: a rigid rotor turns both alike,
        # a bias of the measurement (compression at low motion, a static residue, an axis off centre) mostly not
        r_rows = sub.shape[1]
        if r_rows >= 2:
            l_in, _ = pair_rotation(sub[:, :r_rows // 2], harm, self.n_bins)
            l_out, _ = pair_rotation(sub[:, r_rows // 2:], harm, self.n_bins)
        else:
            l_in = l_out = np.full(sub.shape[0], np.nan)
        self.lag_in.extend(l_in[own].tolist())
        self.lag_out.extend(l_out[own].tolist())
        track, turning = _split_frames(lag, n_sym)
        if turning is not None:
            lag_alt, _ = pair_rotation(full - static_spectrum(full, track, harm, frames=turning), harm, self.n_bins)
        else:
            lag_alt = lag
        self.lag_alt.extend(lag_alt[own].tolist())
        del sub, full
        self.lag.extend(lag[own].tolist())
        self.height.extend(height[own].tolist())
        top = min(MARK_ORDERS, k_top)
        pw = np.zeros((stack.shape[0] - own.start, MARK_ORDERS + 1))
        pw[:, 1:top + 1] = harmonic_power(spec[own][:, :, 1:top + 1], per_frame=True)
        if still_probe:
            # (per row, until the rows are chosen: the frames' sharpness is then summed over those rows, as the
            # later frames' is, for the standstill's blur test to compare them)
            sub = spec[own][:, :, 1:top + 1]
            self.probe_power.append((len(self.sharp), (sub.real ** 2 + sub.imag ** 2).astype(np.float32)))
            self.probe_power_frames += sub.shape[0]
        self.sharp.extend(pw)
        first = len(self.index) - len(self.frames)
        if self.symmetry is not None:
            marks = np.array([m for m in range(1, min(MARK_ORDERS, k_top) + 1) if m % n_sym], dtype=np.int64)
            self._track(moving_at(marks)[own] if marks.size else None, marks, first)
            if self.readout_per_px > 0:
                self._keep_for_unshear(stack, spec, harm, first, bool(lead))
        self.frames, self.polar = [], []

    def _sharp_at_rows(self, rows: np.ndarray, probe: AnnulusSampler) -> None:
        """The sharpness of the frames measured at all the probe's rows (while nothing turned), summed over
        the chosen ``rows`` instead and weighted as the chosen sampler weighs them, as every later frame's is."""
        # (a row's weight is sqrt(r / the sampler's largest r): the chosen rows' power is the probe's times
        # the ratio of the two largest radii)
        gain = float(probe.radii.max() / self.sampler.radii.max())
        for at, p in self.probe_power:
            top = p.shape[2]
            for j, frame in enumerate(p[:, rows].sum(axis=1, dtype=np.float64) * gain):
                self.sharp[at + j][1:top + 1] = frame
        self.probe_power = []

    def _keep_for_unshear(self, stack: np.ndarray, spec: np.ndarray, harm: np.ndarray, first: int, lead: bool
                          ) -> None:
        """Keep the block (on disk) with the followed speed and the aliases in question, for :meth:`unsheared`.

        A row ``y`` below the annulus' centre row is exposed ``readout_per_px * y`` later:
        at a fixed radius the rotor then looks turned by ``omega * that``, a purely
        angular warp that each polar image can be resampled back from - if ``omega`` is
        the true speed, which is known only once the alias is resolved. So the block
        waits until then, and only the resolved alias is measured (measuring every alias
        in question as the block went by cost most of the polar time).
        """
        cont, n_sym = self.cont, self.symmetry
        period = TWO_PI / n_sym
        i0 = first - 1 if lead else first
        idx = np.arange(i0, first + len(self.frames))
        t = np.asarray(self.t)
        inc = np.asarray(cont.inc)
        per = np.asarray(cont.periods)
        dt = np.diff(t)
        strong = np.asarray(cont.strong)
        # the followed speed at each frame (mean of the pairs on either side)
        rate_pair = np.zeros(t.size)
        rate_pair[1:] = np.where(dt > 0, inc[1:] / np.where(dt > 0, dt, 1.0), 0.0)
        step_pair = np.zeros(t.size)
        step_pair[1:] = np.where(dt > 0, per[1:] * period / np.where(dt > 0, dt, 1.0), 0.0)
        nxt = np.minimum(idx + 1, t.size - 1)
        both = (idx >= 1) & (nxt != idx)
        rate = np.where(both, 0.5 * (rate_pair[np.maximum(idx, 1)] + rate_pair[nxt]), rate_pair[np.maximum(idx, 1)])
        step = np.where(both, 0.5 * (step_pair[np.maximum(idx, 1)] + step_pair[nxt]), step_pair[np.maximum(idx, 1)])
        use = strong[idx] & (dt[np.maximum(idx - 1, 0)] > 0) if idx.size else idx
        if idx.size < 2 or not np.any(use):
            return
        base = float(np.median(rate[use]))
        spacing = float(np.median(step[use]))
        if not spacing > 0:
            return
        fps = 1.0 / float(np.median(dt[dt > 0]))
        if self.rpm_range is not None:
            ks = []
            for r_lo, r_hi in self.rpm_range:
                lo, hi = r_lo * TWO_PI / 60.0, r_hi * TWO_PI / 60.0
                near = range(int(np.floor((lo - base) / spacing)) - 1, int(np.ceil((hi - base) / spacing)) + 2)
                mid = 0.5 * (lo + hi)
                ks += sorted(near, key=lambda k: abs(base + k * spacing - mid))[:UNSHEAR_ALIASES]
        else:
            half = np.pi * fps
            k_lo, k_hi = int(np.floor((-half - base) / spacing)) - 1, int(np.ceil((half - base) / spacing)) + 2
            ks = [k for k in range(k_lo, k_hi) if abs(base + k * spacing) <= 1.05 * half]
        angle = np.asarray(cont.angle)[idx]
        # the static scene to take out before each frame's shear is undone (:meth:`_unshear_block`), from the
        # block's spectra at hand; only where the shear changes over the block by half an angular bin or more at
        # the outer radius (a run-up): else the static scene warped stays put, and the split after the warp
        # takes it out as before
        still = None
        moved = float(np.ptp(rate[use])) * self.readout_per_px * float(np.max(self.sampler.radii))
        if moved * self.n_bins / TWO_PI >= STILL_SHIFT_BINS:
            still = scipy.fft.irfft(static_spectrum(spec, angle), n=self.n_bins, axis=1).astype(np.float32)
        self.spill.put(stack, dict(ks=frozenset(int(k) for k in ks), idx=idx, rate=rate, step=step, angle=angle,
                                   harm=harm, lead=lead, radii=self.sampler.radii.astype(np.float32), still=still))

    def unsheared(self, k: int, blocks=None) -> dict[int, tuple[float, float]]:
        """Per frame index, the pair rotation and peak height with alias ``k``'s shear undone.

        Only blocks that had ``k`` among their aliases in question (as they went by) are
        measured (``blocks``: only these of the kept blocks, indices into ``spill.blocks``);
        the result is kept for the next segment with the same alias.
        """
        self.unshear_all([int(k)], blocks)
        return self.alt.setdefault(int(k), {})

    def unshear_all(self, ks, blocks=None) -> None:
        """:meth:`unsheared` for each alias of ``ks``, their blocks measured side by side (each a task of
        its own: one block per alias left a core idle)."""
        if self.readout_per_px <= 0:
            return
        todo = []
        for k in ks:
            k = int(k)
            self.alt.setdefault(k, {})
            done = self.alt_blocks.setdefault(k, set())
            mine = [b for b, info in enumerate(self.spill.blocks) if k in info["ks"] and b not in done
                    and (blocks is None or b in blocks)]
            done.update(mine)
            todo += [(k, b) for b in mine]
        if not todo:
            return
        # blocks are independent and remap/FFT release the GIL: the decoder is done, so use every core
        from concurrent.futures import ThreadPoolExecutor

        # (each block in flight holds about 100 MB: two at a time)
        with ThreadPoolExecutor(max_workers=max(1, min(len(todo), os.cpu_count() or 1, 2))) as ex:
            for (k, _), (info, lag, height) in zip(todo, ex.map(lambda kb: self._unshear_block(kb[1], kb[0]), todo)):
                store = self.alt[k]
                for j in range(1 if info["lead"] else 0, info["idx"].size):
                    store[int(info["idx"][j])] = (float(lag[j]), float(height[j]))

    def _unshear_block(self, b: int, k: int):
        """One kept block's pair rotations with alias ``k``'s shear undone."""
        info = self.spill.blocks[b]
        stack = self.spill.get(b)
        n_bins = self.n_bins
        phi = (TWO_PI * np.arange(n_bins) / n_bins).astype(np.float32)[None, :]
        scale = np.float32(n_bins / TWO_PI)
        radii = info["radii"][:, None]
        rows = np.broadcast_to(np.arange(radii.shape[0], dtype=np.float32)[:, None], (radii.shape[0], n_bins))
        rate, step, harm = info["rate"], info["step"], info["harm"]
        # the static scene taken out before the warp, in the frames as read, where it stands still: each frame's
        # warp is its own speed's, and warping the scene that does not turn with a speed that changes over the
        # block makes it move (seen: a 3-blade rotor run up from rest to 84 deg/frame in one block, its pairs'
        # peaks 0.95 read, 0.5-0.8 unsheared, and 2-5 deg/frame fast, valid)
        still = info["still"]
        warped = np.empty_like(stack)
        for j in range(stack.shape[0]):
            beta = np.float32((rate[j] + k * step[j]) * self.readout_per_px) * radii  # rad, per row
            src = phi
            for _ in range(3):
                src = phi - beta * np.sin(src)
            warped[j] = cv2.remap(stack[j] if still is None else stack[j] - still, src * scale, rows,
                                  cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        sub = scipy.fft.rfft(warped, axis=2)[:, :, harm]
        del warped
        sub = sub - static_spectrum(sub, info["angle"], harm)
        lag, height = pair_rotation(sub, harm, n_bins)
        return info, lag, height

    def _track(self, spec: np.ndarray | None, harmonics: np.ndarray | None, first: int) -> None:
        """Continuity for every frame not yet followed, and the once-per-revolution sums of this block."""
        n_sym = self.symmetry
        t = self.t
        for i in range(self.cont.n, len(self.lag)):
            height = 0.0 if self.diff_doubt[i] else self.height[i]  # (a pair not trusted is no peak to follow)
            self.cont.step(self.lag[i], height, t[i] - t[i - 1] if i else 0.0, n_sym)
        if spec is not None and n_sym > 1:
            self.marks.add(spec, harmonics, first, self.cont, n_sym)

    def finish(self) -> None:
        self._flush()
        if self.symmetry is None:
            self.symmetry = symmetry_order(self.power_unsheared, MAX_SYMMETRY) if self.power is not None else 1
        self._track(None, None, 0)


#: the most the kept polar blocks may take on disk (float16); blocks beyond it are not unsheared
MAX_SPILL_BYTES = 4 << 30


class _Spill:
    """Polar image blocks kept in an anonymous temporary file (float16) until the alias is resolved.

    At most ``MAX_SPILL_BYTES``, and as long as the temporary disk takes them; a block
    past that is left out (its pairs keep the rotation measured without the shear
    correction, and ``full`` says so). The file goes with :meth:`close`.
    """

    def __init__(self):
        self.fh = None
        self.blocks: list[dict] = []
        self.bytes = 0
        self.full = False  # a block was left out (the bound, or the disk)

    def put(self, stack: np.ndarray, info: dict) -> None:
        data = np.ascontiguousarray(stack, dtype=np.float16)
        if self.full or self.bytes + data.nbytes > MAX_SPILL_BYTES:
            self.full = True
            return
        try:
            if self.fh is None:
                import tempfile

                self.fh = tempfile.TemporaryFile(prefix="ordertrack-polar-", buffering=0)
            # unbuffered, at an explicit offset: get() reads with os.pread, past any buffer (and
            # straight from the array: no bytes copy of the block)
            view, at = memoryview(data).cast("B"), self.bytes
            while view:
                wrote = os.pwrite(self.fh.fileno(), view, at)
                view, at = view[wrote:], at + wrote
        except OSError:  # a full temporary disk: the rest goes uncorrected, the track goes on
            self.full = True
            return
        self.blocks.append(dict(info, offset=self.bytes, shape=data.shape))
        self.bytes += data.nbytes

    def get(self, b: int) -> np.ndarray:
        info = self.blocks[b]
        n = int(np.prod(info["shape"]))
        raw = os.pread(self.fh.fileno(), 2 * n, info["offset"])  # (no shared file position: thread-safe)
        if len(raw) != 2 * n:
            raise OSError(f"polar spill: read {len(raw)} of {2 * n} bytes of block {b}")
        return np.frombuffer(raw, dtype=np.float16).reshape(info["shape"]).astype(np.float32)

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()
            self.fh = None


#: shear searched for the symmetry test: at most this many rad at the outer radius, in SHEAR_STEPS steps
SHEAR_MAX_RAD = 1.2
SHEAR_STEPS = 25
SHEAR_FRAMES = 32
#: the static scene is taken out before the shear is undone where that shear changes by this many angular
#: bins or more over a block (at the outer radius)
STILL_SHIFT_BINS = 0.5


def _power_without_translation(moving: np.ndarray, mean: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Harmonic power of moving angular spectra less what a translation of the whole image puts in their
    first harmonic.

    A hand-held camera shifts the image by ``d`` each frame: the annulus then samples
    ``I - d . grad I``, whose radially symmetric part gives a first harmonic
    ``(dI0/dr) (d_x - i d_y) / 2`` on every radius - a screen-fixed shake that can
    outweigh the blades (seen: 2 px of shake took a 7-blade rotor for one without
    symmetry). Per frame, the part of the first harmonic along ``dI0/dr`` is removed.

    ``moving``: (n, R, K) spectra less their mean; ``mean``: (R, K) the mean spectrum;
    ``radii``: (R,) px. The first harmonic is replaced in place for the sum and put
    back after it (``moving`` is unchanged on return): no copy of the spectra.
    """
    if moving.shape[2] < 2 or moving.shape[1] < 3:
        return harmonic_power(moving)
    g = np.gradient(mean[:, 0].real.astype(np.float64), np.asarray(radii, dtype=np.float64))
    gg = float(g @ g)
    if not gg > 0:
        return harmonic_power(moving)
    c1 = moving[:, :, 1]
    a = (c1 @ g) / gg  # (n,) complex: the frame's shift, in these units
    shifted = c1 - a[:, None] * g[None, :].astype(c1.real.dtype)
    kept = c1.copy()
    moving[:, :, 1] = shifted
    try:
        return harmonic_power(moving)
    finally:
        moving[:, :, 1] = kept


def _sheared_out_power(stack: np.ndarray, radii: np.ndarray) -> np.ndarray | None:
    """The harmonic power of a block of polar images with the rolling-shutter shear that concentrates it most undone.

    A rotor turning at ``omega`` under a rolling shutter is seen warped,
    ``phi -> phi - beta(r) sin phi`` with ``beta = omega * readout * r / height``:
    a modulation at the first harmonic that moves an N-fold pattern's power to
    sidebands N +- 1, which can outweigh N itself. Neither the speed nor the
    readout is known yet, so ``beta`` at the outer radius is searched over
    +-``SHEAR_MAX_RAD``, and the warp whose power has the strongest single
    harmonic (of orders 1..MAX_SYMMETRY) is kept; None where no warp beats
    ``beta`` = 0. Uses up to ``SHEAR_FRAMES`` frames spread over the block.
    Returns the power of orders 0..MAX_SYMMETRY (all the symmetry test looks at).
    """
    n = stack.shape[0]
    pick = np.unique(np.round(np.linspace(0, n - 1, min(n, SHEAR_FRAMES))).astype(int))
    sub = stack[pick]
    n_rows, n_bins = sub.shape[1], sub.shape[2]
    phi = (TWO_PI * np.arange(n_bins) / n_bins).astype(np.float32)[None, :]
    rows = np.broadcast_to(np.arange(n_rows, dtype=np.float32)[:, None], (n_rows, n_bins))
    scale = np.float32(n_bins / TWO_PI)
    rel = (np.asarray(radii, dtype=np.float32) / np.float32(max(float(np.max(radii)), 1e-6)))[:, None]
    top = min(MAX_SYMMETRY, n_bins // 2)

    def power(beta_outer: float) -> np.ndarray:
        if beta_outer == 0.0:
            warped = sub
        else:
            beta = np.float32(beta_outer) * rel
            src = phi
            for _ in range(3):
                src = phi - beta * np.sin(src)
            mx, my = src * scale, rows
            warped = np.stack([cv2.remap(f, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP) for f in sub])
        spec = scipy.fft.rfft(warped, axis=2)[:, :, :top + 1]  # (the orders looked at: see symmetry_order)
        mean = spec.mean(axis=0)
        return _power_without_translation(spec - mean, mean, radii)

    def peak(pw: np.ndarray) -> float:
        band = pw[1:top + 1]
        return float(band.max() / band.sum()) if band.sum() > 0 else 0.0

    base = power(0.0)
    best, best_peak = 0.0, peak(base)
    for b in np.linspace(-SHEAR_MAX_RAD, SHEAR_MAX_RAD, SHEAR_STEPS):
        if b == 0.0:
            continue
        pk = peak(power(float(b)))
        if pk > best_peak * 1.05:  # (a warp must earn its place: no shear stays no shear)
            best, best_peak = float(b), pk
    if best == 0.0:
        return None
    # scaled to the whole block's frames, as the power it replaces
    return power(best) * (n / pick.size)


def _ranges_of(rpm_range: tuple[float, float] | None, either_direction: bool) -> list[tuple[float, float]] | None:
    """The signed rpm intervals a speed range allows: itself, or for either direction also its mirror."""
    if rpm_range is None:
        return None
    lo, hi = rpm_range
    return [(lo, hi), (-hi, -lo)] if either_direction else [(lo, hi)]


def _in_ranges(rpm: float, ranges: list[tuple[float, float]]) -> bool:
    return any(lo <= rpm <= hi for lo, hi in ranges)


def _range_text(ranges: list[tuple[float, float]]) -> str:
    lo, hi = ranges[0]
    return f"[{lo:g}, {hi:g}] rpm" + (" (either direction)" if len(ranges) > 1 else "")


def _strobe_deg(n_sym: int) -> float:
    """How near a whole number of its repeats per frame (deg) an ``n_sym``-fold pattern's rotation is not
    confirmed: MIN_DEG_PER_FRAME, or NEAR_STROBE_REPEAT of the repeat where that is less."""
    return min(MIN_DEG_PER_FRAME, NEAR_STROBE_REPEAT * 360.0 / max(int(n_sym), 1))


def _nearest_zero(x, period: float):
    """``x`` (rad) moved by whole ``period``s into ``[-period / 2, period / 2)``: of a rotation known
    modulo the symmetry angle, the alias nearest zero."""
    return (x + 0.5 * period) % period - 0.5 * period


def _differences_disagree(full: np.ndarray, lag: np.ndarray, harm: np.ndarray, n_sym: int, n_bins: int
                          ) -> np.ndarray:
    """Pairs of a block whose rotation ``lag`` disagrees with the one read from frame differences.

    The difference of frames ``i`` and ``i + 1`` is that of ``i - 1`` and ``i`` turned by about the
    mean rotation of pairs ``i`` and ``i + 1``, whatever is fixed on screen: where that reading is
    strong (DIFF_PEAK) and off the mean of ``lag`` over the two pairs (modulo the symmetry angle) by
    more than DIFF_AGREE_DEG and DIFF_AGREE_REL of that mean, for DIFF_RUN readings in a row or
    more, both pairs of each are flagged. Shape ``(n,)``, bool.
    """
    n = full.shape[0]
    doubt = np.zeros(n, bool)
    if n < 4:
        return doubt
    lag_d, h_d = pair_rotation(np.diff(full, axis=0), harm, n_bins)  # row j: differences j - 1 and j
    per = TWO_PI / n_sym
    a, b = lag[1:-1], lag[2:]  # pairs j and j + 1, for rows j = 1 .. n - 2
    mean = a + 0.5 * _nearest_zero(b - a, per)
    off = np.abs(_nearest_zero(lag_d[1:] - mean, per))
    seen = np.abs(_nearest_zero(mean, per))  # the rotation as the pattern shows it
    with np.errstate(invalid="ignore"):
        bad = (np.nan_to_num(h_d[1:], nan=0.0) >= DIFF_PEAK) & (off > np.maximum(np.radians(DIFF_AGREE_DEG),
                                                                                 DIFF_AGREE_REL * seen))
    bad = without_short_runs(bad, DIFF_RUN)
    doubt[1:-1] |= bad
    doubt[2:] |= bad
    return doubt


def _local_track(lag: np.ndarray, n_sym: int) -> np.ndarray:
    """Angle of each frame in a block (modulo the symmetry angle it is right), from its pair rotations."""
    period = TWO_PI / n_sym
    d = _nearest_zero(np.nan_to_num(lag, nan=0.0), period)
    inc = np.zeros(lag.size)
    for i in range(1, lag.size):
        inc[i] = d[i] + period * np.round((inc[i - 1] - d[i]) / period) if np.isfinite(lag[i]) else inc[i - 1]
    return np.cumsum(inc)


def _split_frames(lag: np.ndarray, n_sym: int) -> tuple[np.ndarray, np.ndarray | None]:
    """A block's angle track (:func:`_local_track`), and the frames where the rotor turns at least
    STILL_DEG_PER_FRAME (None: all of them, or too few to fit on)."""
    angle = _local_track(lag, n_sym)
    inc = np.abs(np.diff(angle, prepend=angle[0]))
    if inc.size > 1:
        inc[0] = inc[1]
    turning = inc >= np.radians(STILL_DEG_PER_FRAME)
    if turning.all() or turning.sum() < max(3, STILL_RUN_MIN):
        return angle, None
    return angle, turning


def _nothing_turns(stack: np.ndarray, n_bins: int) -> bool:
    """Whether fewer than USABLE_VALID of a block's frame pairs turn by STILL_RAD_PER_FRAME or more, with a
    peak of MIN_PEAK at least (at every harmonic of the whole annulus, less the block's mean: what moves)."""
    if stack.shape[0] < 3:
        return False
    spec = scipy.fft.rfft(stack, axis=2)[:, :, 1:MARK_ORDERS + 1]  # (the low orders tell whether it turns)
    moving = spec - spec.mean(axis=0)
    lag, height = pair_rotation(moving, np.arange(1, spec.shape[2] + 1), n_bins)
    share = turning_share(_nearest_zero(np.where(np.nan_to_num(height) >= MIN_PEAK, lag, np.nan), TWO_PI))
    return share is None or share < USABLE_VALID


def _moves(height: np.ndarray, lag: np.ndarray) -> bool:
    """A block in which the rotor visibly turns (its symmetry can be told)."""
    h = height[np.isfinite(height)]
    if h.size < 3 or np.median(h) < MIN_PEAK:
        return False
    d = np.abs((lag[np.isfinite(lag)] + np.pi) % TWO_PI - np.pi)
    return bool(d.size and np.median(d) > np.radians(MARK_MIN_DEG_PER_FRAME))


class _Continuity:
    """Follows the rotation through the N-fold aliases, frame pair by frame pair (causal).

    Each strong pair's rotation is the alias nearest the predicted one (the median
    of the last three speeds times the time step); weak pairs and jumps carry the
    prediction. A weak stretch longer than ``GAP_S`` starts a new segment: the
    alias is then resolved for each segment on its own.
    """

    def __init__(self):
        self.n = 0
        self.inc: list[float] = []  # rad, the followed alias
        self.seg: list[int] = []
        self.strong: list[bool] = []
        self.jump: list[bool] = []
        self.periods: list[int] = []  # frame periods the pair spans
        self.angle: list[float] = []  # cumulative, rad
        self.count: list[int] = []  # frame periods since the segment's start
        self.rates: list[float] = []
        self.segment = 0
        self.gap_s = 0.0
        self.dt_med: float | None = None
        self.dts: list[float] = []
        self.t_s = 0.0  # time since the first frame
        self.rate_t: list[float] = []  # the mid time of each pair in ``rates``
        self.seg_rates_from = 0  # where this segment's speeds start in ``rates``

    def _predicted_rate(self, t_s: float) -> float:
        """The speed expected at ``t_s`` (rad/s): the line through the last (up to TREND_PAIRS, at least 3)
        trusted speeds of this segment where they are recent and within GAP_S of one another, else the median
        of its last three (of the last three before it, at a segment's first pair)."""
        # (a segment's own speeds only: one that starts after a gap found the rotor faster or slower, and the
        # speeds from before it pulled each of its pairs back past the jump guard, segment after segment
        # (seen: a run-up from rest through half a blade pitch a frame, doubted for 10 frames there, broken
        # into four stretches that each kept one pair))
        # (only the last TREND_PAIRS are looked at: a slice that long, not the whole list, on every pair)
        k = min(len(self.rates) - self.seg_rates_from, TREND_PAIRS) or TREND_PAIRS
        rates, rate_t = self.rates[-k:], self.rate_t[-k:]
        med = float(np.median(rates[-3:]))
        if len(rates) < 3 or self.dt_med is None or self.dt_med <= 0:
            return med
        t = np.asarray(rate_t[-TREND_PAIRS:])
        if t[-1] - t[0] > GAP_S or t_s - t[-1] > GAP_S:
            return med  # (across a gap: no trend to extend)
        r = np.asarray(rates[-TREND_PAIRS:])
        slope, icpt = np.polyfit(t - t[-1], r, 1)
        return float(icpt + slope * (t_s - t[-1]))

    def step(self, lag: float, height: float, dt: float, n_sym: int) -> None:
        period = TWO_PI / n_sym
        if self.n == 0:
            self._push(0.0, True, False, 0)
            return
        self.dts.append(dt)
        if self.dt_med is None or len(self.dts) % 16 == 1:
            self.dt_med = float(np.median(self.dts))
        m = max(1, int(round(dt / self.dt_med))) if self.dt_med > 0 else 1
        pred = self._predicted_rate(self.t_s + 0.5 * dt) * dt if self.rates else None
        self.t_s += dt
        ok = np.isfinite(lag) and np.isfinite(height) and height >= MIN_PEAK and dt > 0
        if ok:
            d = _nearest_zero(lag, period)
            new_segment = self.gap_s > GAP_S
            if new_segment:
                self.segment += 1
            if pred is not None:
                d = d + period * np.round((pred - d) / period)
                # an alias track's increment is off the true one by whole symmetry angles per frame period,
                # not per second: irregular timestamps move it off a speed's prediction by a fraction of one,
                # so the jump guard only holds at regular ones
                regular = self.dt_med > 0 and abs(dt / self.dt_med - m) < 0.05
                tol = min(max(np.radians(JUMP_DEG), JUMP_REL * abs(pred)), 0.4 * period) if regular else np.inf
                if not new_segment and abs(d - pred) > tol:
                    # a spurious peak: carry the prediction, do not trust this pair
                    self.gap_s += dt
                    self._push(pred, False, True, m)
                    return
            self.gap_s = 0.0
            self.rates.append(d / dt)
            if new_segment:
                self.seg_rates_from = len(self.rates) - 1
            self.rate_t.append(self.t_s - 0.5 * dt)
            self._push(d, True, False, m, new_segment)
        else:
            self.gap_s += dt
            self._push(pred if pred is not None else 0.0, False, False, m)

    def _push(self, inc: float, strong: bool, jump: bool, m: int, new_segment: bool = False) -> None:
        self.inc.append(float(inc))
        self.seg.append(self.segment)
        self.strong.append(bool(strong))
        self.jump.append(bool(jump))
        self.periods.append(int(m))
        self.angle.append((self.angle[-1] if self.angle else 0.0) + float(inc))
        start = new_segment or not self.count
        self.count.append(0 if start else self.count[-1] + int(m))
        self.n += 1


class _MarkEvidence:
    """Per segment and alias: the frames' moving spectra turned back by that alias' angle track."""

    def __init__(self):
        self.sums: dict[int, np.ndarray] = {}  # segment -> (N, R, M) complex
        self.incoherent: dict[int, np.ndarray] = {}  # segment -> (N,) energy of the pairs each alias counts
        self.counted: dict[int, np.ndarray] = {}  # segment -> (N,) how many pairs each alias counts
        self.pairs: dict[int, int] = {}

    def add(self, spec: np.ndarray, harmonics: np.ndarray, first: int, cont: _Continuity, n_sym: int) -> None:
        """``spec``: the block's moving spectra at ``harmonics`` (none a multiple of N), frames from ``first`` on."""
        period = TWO_PI / n_sym
        n = spec.shape[0]
        idx = np.arange(first, first + n)
        strong = np.asarray(cont.strong)[idx]
        inc = np.asarray(cont.inc)[idx]
        per = np.maximum(np.asarray(cont.periods)[idx], 1)
        # every alias track turns here (what is fixed on screen smears for all of them)
        k_near = np.round(-inc / (per * period))
        near = np.abs(inc + k_near * per * period) < np.radians(MARK_MIN_DEG_PER_FRAME) * per
        use = strong & ~near
        if not use.any():
            return
        seg = np.asarray(cont.seg)[idx]
        angle = np.asarray(cont.angle)[idx]
        count = np.asarray(cont.count)[idx]
        energy = (spec.real ** 2 + spec.imag ** 2).sum(axis=tuple(range(1, spec.ndim)))  # per frame
        orders = np.arange(1, FIXED_ORDERS + 1)[:, None]
        for s in np.unique(seg[use]):
            sel = use & (seg == s)
            acc = self.sums.setdefault(int(s), np.zeros((n_sym,) + spec.shape[1:], np.complex128))
            inco = self.incoherent.setdefault(int(s), np.zeros(n_sym))
            counted = self.counted.setdefault(int(s), np.zeros(n_sym, np.int64))
            for k in range(n_sym):
                # this alias' turn per frame period; its pairs that hold what is fixed on screen
                # nearly still are left out of its own sum (and of its own normaliser)
                turn = inc[sel] / per[sel] + k * period
                drift = np.abs((orders * turn[None, :] + np.pi) % TWO_PI - np.pi)
                free = ~(drift < np.radians(MARK_FIXED_DEG_PER_FRAME)).any(axis=0)
                if not free.any():
                    continue
                pick = np.flatnonzero(sel)[free]
                acc[k] += rotor_pattern(spec[pick], angle[pick] + k * period * count[pick], harmonics)
                inco[k] += float(energy[pick].sum())
                counted[k] += pick.size
            self.pairs[int(s)] = self.pairs.get(int(s), 0) + int(sel.sum())

    def coherence(self, s: int) -> np.ndarray | None:
        """Per alias class k (mod N): energy of the turned-back sum over the incoherent one (1: no coherence;
        0 for an alias with no pair of its own left)."""
        if s not in self.sums or not np.any(self.incoherent.get(s, 0.0) > 0):
            return None
        e = (np.abs(self.sums[s]) ** 2).sum(axis=(1, 2))
        inco = self.incoherent[s]
        return np.where(inco > 0, e / np.where(inco > 0, inco, 1.0), 0.0)


# --- alias resolution ------------------------------------------------------------

@dataclass
class _Segment:
    pairs: np.ndarray  # indices of the segment's pairs
    k: int = 0  # the chosen alias offset (multiples of 360/N per frame period)
    ambiguous: bool = False
    #: why it stays ambiguous (typed, so that the statement never parses its own note):
    #: "few_pairs", "outside_range", "disagree" or "unresolved"
    ambiguous_why: str | None = None
    resolved_by: str | None = None
    candidates: list = field(default_factory=list)  # (k, median rpm)
    evidence: list = field(default_factory=list)  # what resolved it, and what agrees
    note: str = ""


def _median_rpm(rate0: np.ndarray, step: np.ndarray, k: int) -> float:
    return float(np.median(rate0 + k * step) * 60.0 / TWO_PI)


def _on_track(lag: float, inc: float, period: float) -> float | None:
    """An unsheared pair rotation ``lag`` as the alias the track followed (its increment ``inc``), or None
    where it lies a quarter period or more from it."""
    d = _nearest_zero(lag, period)
    d += period * np.round((inc - d) / period)
    return d if abs(d - inc) < 0.25 * period else None


#: kept blocks an ambiguous stretch's candidate is measured on with its own shear undone (see _stated_candidates)
CANDIDATE_BLOCKS = 1
#: a candidate's shear (rad at the annulus' outer radius) below which it is not undone for it: a bias of
#: about 0.15 % at most (seen: 0.73 rad, 5 %)
SHEAR_NEGLIGIBLE_RAD = 0.02


def _stated_candidates(seg: _Segment, meas: "_Measure", cont: _Continuity, t: np.ndarray, n_sym: int) -> None:
    """An ambiguous stretch's candidates as stated: each alias' median speed over the whole stretch, each
    measured with its own rolling-shutter shear undone.

    The medians :func:`_resolve` weighs the aliases by are over the stretch's strong pairs
    only; where the speed changes, that is not the median over the stretch the candidates
    are stated for (seen: a 3-blade rotor running down, its strong pairs mostly the first
    and faster ones: 3 % above the true median). Here every timed pair of the stretch
    counts (on the tuning draws 0-99 that put the nearest candidate within 0.81 % of the
    truth in all 27 ambiguous ones; the strong pairs alone, or the others interpolated
    between them, did as well or worse in each).

    And each alias is a different true speed, and so a different shear: the rotation
    measured without undoing any is biased by the one the true speed puts in (seen: a
    3-blade rotor at 14 rev/s, 30 fps, 20 ms readout, its rotation read 57 deg a frame for
    the true 47.5: every candidate 5 % off; with the true alias' shear undone, 47.6). So the
    first ``N_CANDIDATES`` candidates (nearest zero) are measured with their own shear
    undone (:meth:`_Measure.unsheared`), as the resolved alias' is, where that shear is
    ``SHEAR_NEGLIGIBLE_RAD`` or more. Each block costs about
    0.3 CPU-ms a frame per candidate, so at most ``CANDIDATE_BLOCKS`` are: those whose
    speeds lie nearest the stretch's median, and the pairs of the others move by the median
    change measured (seen: blocks spread over a 40 s run-up, the slowest and the fastest,
    put the candidates 17 % off its median speed).
    """
    if not seg.candidates:
        return
    period = TWO_PI / n_sym
    idx = seg.pairs
    inc = np.asarray(cont.inc, dtype=np.float64)[idx]
    per = np.asarray(cont.periods)[idx]
    dt = t[idx] - t[idx - 1]
    timed = dt > 0
    use = np.asarray(cont.strong)[idx] & timed  # (the pairs _resolve takes its medians over)
    if use.sum() < 2:
        return
    safe_dt = np.where(timed, dt, 1.0)
    rate = np.where(timed, inc / safe_dt, np.nan)
    step = per * period / safe_dt  # rad/s that one alias adds
    chosen: list[int] = []
    if meas.readout_per_px > 0:
        mid = float(np.median(rate[use]))
        # the kept blocks holding the stretch's pairs, nearest its median speed first
        near = []
        for b, info in enumerate(meas.spill.blocks):
            inside = use & (idx >= info["idx"][0] + 1) & (idx <= info["idx"][-1])
            if inside.any():
                near.append((float(np.median(np.abs(rate[inside] - mid))), b))
        chosen = [b for _, b in sorted(near)[:CANDIDATE_BLOCKS]]
    out = []
    r_outer = float(np.max(meas.sampler.radii))
    # (a candidate is worth its shear's measurement only where that shear is more than negligible: its
    # value matters where it is the true speed, and then the raw rotation has only its shear's bias)
    sheared = [j < N_CANDIDATES and bool(chosen) and
               abs(rpm) * TWO_PI / 60.0 * meas.readout_per_px * r_outer >= SHEAR_NEGLIGIBLE_RAD
               for j, (_, rpm) in enumerate(seg.candidates)]
    meas.unshear_all([k for (k, _), s in zip(seg.candidates, sheared) if s], blocks=chosen)
    for j, (k, rpm) in enumerate(seg.candidates):
        alt = meas.unsheared(k, blocks=chosen) if sheared[j] else None
        rates = rate
        if alt:
            d = np.full(idx.size, np.nan)
            for m, i in enumerate(idx):
                got = alt.get(int(i))
                if got is None or not np.isfinite(got[0]) or not use[m]:
                    continue
                a = _on_track(got[0], inc[m], period)
                if a is not None:
                    d[m] = a
            have = np.isfinite(d)
            if have.sum() >= 2:
                moved = float(np.median((d[have] - inc[have]) / dt[have]))  # (rad/s: the pairs not measured)
                rates = np.where(have, d / safe_dt, rate + moved)
        # (every timed pair of the stretch, each with its own rotation: the weak ones are noisier, not
        # wrong, and the stretch was followed through them without a break)
        out.append((k, float(np.median((rates + k * step)[timed])) * 60.0 / TWO_PI))
    seg.candidates = sorted(out, key=lambda c: abs(c[1]))


def _resolve(seg: _Segment, cont: _Continuity, t: np.ndarray, marks: _MarkEvidence, n_sym: int, fps: float,
             rpm_range: list[tuple[float, float]] | None, seg_id: int, sharp: np.ndarray | None = None) -> None:
    period = TWO_PI / n_sym
    idx = seg.pairs
    inc = np.asarray(cont.inc)[idx]
    per = np.asarray(cont.periods)[idx]
    strong = np.asarray(cont.strong)[idx]
    dt = t[idx] - t[idx - 1]
    use = strong & (dt > 0)
    if use.sum() < 2:
        seg.ambiguous, seg.ambiguous_why, seg.note = True, "few_pairs", "too few measurable frame pairs"
        return
    rate0 = inc[use] / dt[use]
    step = per[use] * period / dt[use]  # rad/s that one alias adds
    spacing = float(np.median(step))
    base = float(np.median(rate0))
    # the aliases considered: within rpm_range, else within half a turn per frame (beyond it even a
    # marked rotor is aliased by whole turns); the listing looks as far as N/2 turns per frame
    if rpm_range is not None:
        ks = []
        for r_lo, r_hi in rpm_range:
            lo, hi = r_lo * TWO_PI / 60.0, r_hi * TWO_PI / 60.0
            ks += list(range(int(np.ceil((lo - base) / spacing)) - 1, int(np.floor((hi - base) / spacing)) + 2))
        if len(ks) > 10000:
            raise BadParameter(f"rpm_range {_range_text(rpm_range)} spans {len(ks)} aliases of the {n_sym}-fold "
                               "pattern; narrow it", param="rpm_range")
        cands = [(int(k), _median_rpm(rate0, step, int(k))) for k in sorted(set(ks))]
        cands = [c for c in cands if _in_ranges(c[1], rpm_range)]
    else:
        half = np.pi * fps  # half a turn per frame, rad/s
        k_lo = int(np.ceil((-half - base) / spacing))
        k_hi = int(np.floor((half - base) / spacing))
        cands = [(int(k), _median_rpm(rate0, step, int(k))) for k in range(k_lo - 1, k_hi + 2)]
        cands = [c for c in cands if abs(c[1]) <= 30.0 * fps + 1e-9]
    listing = []
    wide = 30.0 * fps * max(n_sym, 1)
    kk = int(np.round(-base / spacing))
    for k in range(kk - 2 * n_sym - 2, kk + 2 * n_sym + 3):
        r = _median_rpm(rate0, step, k)
        if abs(r) <= wide and (rpm_range is None or _in_ranges(r, rpm_range)):
            listing.append((k, r))
    listing.sort(key=lambda c: abs(c[1]))
    seg.candidates = sorted(cands, key=lambda c: abs(c[1])) or listing[:N_CANDIDATES]
    if not cands:
        seg.ambiguous, seg.ambiguous_why = True, "outside_range"
        seg.k = listing[0][0] if listing else 0
        seg.note = f"no alias of the {n_sym}-fold pattern has its median speed within rpm_range {_range_text(rpm_range)}"
        return
    ks = [c[0] for c in cands]
    # once-per-revolution feature (its alias class mod N)
    k_mark, mark_note = None, ""
    coh = marks.coherence(seg_id) if n_sym > 1 else None
    n_mark = marks.pairs.get(seg_id, 0)
    if coh is not None and n_mark >= max(3 * n_sym, 10):
        # an alias track that turns by about 360/p deg per frame (p <= FIXED_ORDERS) holds what is
        # fixed on screen still in harmonic p (a light gradient, perspective, the rolling shutter's
        # shear of the blades): its coherence proves nothing, and it is no rival either
        d = float(np.median(inc[use] / per[use]))
        win = max(np.radians(3.0), TWO_PI * 1.5 / n_mark)
        fixed = np.array([any(abs((q * (d + k * period) + np.pi) % TWO_PI - np.pi) < win
                              for q in range(1, FIXED_ORDERS + 1)) for k in range(n_sym)])
        free = [k for k in range(n_sym) if not fixed[k]]
        b = max(free, key=lambda k: coh[k]) if free else int(np.argmax(coh))
        rivals = [float(coh[k]) for k in free if k != b]
        best, second = float(coh[b]), max(rivals, default=0.0)
        seg.note = f"coherence {best:.1f} along the best alias, {second:.1f} along the next; 1 or less is none"
        # an alias among the candidates whose own pairs all turn what is fixed on screen too little to be
        # counted (MARK_FIXED_DEG_PER_FRAME) has no coherence of its own: 0 says nothing, and it may be the
        # truth. Were it, the best alias would still be coherent in the harmonics m with (b - u) m a multiple of
        # N (the even ones for b - u = N/2): where there are such, b's coherence does not rule it out (seen:
        # a taped 8-blade rotor at 6.7 deg per frame, its true alias left with no pair, "resolved" 180 deg a
        # frame faster, 27 times its speed, and valid). Where there are none, b's coherence does.
        counted = marks.counted.get(seg_id, np.zeros(n_sym, np.int64))
        unjudged = sorted(u for u in {int(k) % n_sym for k in ks}
                          if u != b and counted[u] < max(3 * n_sym, 10) and math.gcd((b - u) % n_sym, n_sym) > 1)
        if len(free) < 2 or fixed[b]:
            seg.note += "; the aliases turn in step with what is fixed on screen"
        elif unjudged:
            seg.note += ("; " + ("one alias turns" if len(unjudged) == 1 else f"{len(unjudged)} aliases turn")
                         + " what is fixed on screen too little to be judged by it")
        elif best >= MARK_COHERENCE and best - second >= MARK_MARGIN and best >= MARK_RATIO * second:
            k_mark = b
            mark_note = seg.note
    # standstill: the alias that is ~0 over a stretch
    k_still, still_s = None, 0.0
    eps = np.radians(STILL_DEG_PER_FRAME)
    k_near = np.round(-inc / (per * period)).astype(int)
    near = strong & (np.abs(inc + k_near * per * period) < eps * per)
    run_min = max(STILL_RUN_MIN, int(round(STILL_RUN_S * fps)))
    runs: list[tuple[int, float, float]] = []  # (alias, s, the pattern's median power there)
    i = 0
    while i < near.size:
        if near[i]:
            j = i
            while j + 1 < near.size and near[j + 1] and k_near[j + 1] == k_near[i]:
                j += 1
            if j - i + 1 >= run_min:
                runs.append((int(k_near[i]), float(np.sum(dt[i:j + 1])),
                             float(np.median(sharp[idx][i:j + 1])) if sharp is not None else np.nan))
            i = j + 1
        else:
            i += 1
    if sharp is not None and len({k for k, _, _ in runs}) > 1:
        # a rotor passing a strobe speed (a whole number of pitches per frame) looks still too, but blurred:
        # such a stretch is no rival to a sharper one at another alias (seen: a 40-tooth wheel running up
        # from rest through 9 deg per frame, "still" there for 0.4 s, 0.3 of the power at rest, and the
        # standstill not believed for it)
        sharpest = max(p for _, _, p in runs)
        runs = [r for r in runs if not r[2] < STILL_SHARP_RATIO * sharpest]
    votes: dict[int, float] = {}
    for k, dur, _ in runs:
        votes[k] = votes.get(k, 0.0) + dur
    if votes:
        k_still = max(votes, key=votes.get)
        still_s = votes[k_still]
        if len(votes) > 1 and sorted(votes.values())[-2] > 0.5 * still_s:
            k_still = None  # standstills at two different aliases: the tracking slipped between them
    if k_still is not None:
        # an N-fold rotor turning k * 360/N deg per frame looks still too (a strobe): a standstill is
        # told from it only by the rotor's motion into or out of it, along the same alias (seen: a
        # steady 10-blade rotor at 72.7 deg per frame, 0.7 deg from a strobe, "at rest" for 3.5 s)
        moving = strong & (np.abs(inc + k_still * per * period) > np.radians(STILL_EXIT_DEG_PER_FRAME) * per)
        if moving.sum() < run_min:
            k_still = None
    if k_still is not None and sharp is not None:
        # ... and a strobe at speed, unlike a rotor at rest, is blurred: the motion into or out of it
        # may itself be an alias's (seen: a 12-blade rotor running down from 59 deg per frame, two
        # blade pitches, taken for one at rest that then sped up the other way, 211 samples 100 % off)
        still = near & (k_near == k_still)
        s = sharp[idx]
        if still.sum() >= run_min and moving.sum() >= run_min:
            s_still = float(np.median(s[still]))
            s_moving = float(np.percentile(s[moving], 90))
            if s_still < STILL_SHARP_RATIO * s_moving:
                k_still = None
                blurred = (f"what looks still is blurred ({s_still / s_moving:.2f} of the pattern's power where it "
                           "turns): a strobe, not a standstill")
                seg.note = f"{seg.note}; {blurred}" if seg.note else blurred
    still_note = f"the rotor stands still for {still_s:.1f} s" if k_still is not None else ""
    notes = {"once-per-revolution feature": mark_note, "standstill": still_note}

    def supported(k):
        ev = []
        if k_mark is not None and (k - k_mark) % n_sym == 0:
            ev.append("once-per-revolution feature")
        if k_still is not None and k == k_still:
            ev.append("standstill")
        return ev

    def settle(k, by):
        seg.k, seg.resolved_by = k, by
        seg.evidence = [by] + [e for e in supported(k) if e != by]
        seg.note = "; ".join(n for n in (notes.get(e, "") for e in seg.evidence) if n) or seg.note

    if len(ks) == 1:
        settle(ks[0], "rpm_range" if rpm_range is not None else "no symmetry")
        return
    if k_mark is not None and k_still is not None and (k_still - k_mark) % n_sym:
        seg.ambiguous, seg.k = True, min(ks, key=lambda k: abs(_median_rpm(rate0, step, k)))
        seg.ambiguous_why = "disagree"
        seg.note = "the once-per-revolution feature and the standstill disagree"
        return
    if k_mark is not None:
        match = [k for k in ks if (k - k_mark) % n_sym == 0]
        if len(match) == 1:
            settle(match[0], "once-per-revolution feature")
            return
    if k_still is not None and k_still in ks:
        settle(k_still, "standstill")
        return
    seg.ambiguous, seg.ambiguous_why = True, "unresolved"
    seg.k = min(ks, key=lambda k: abs(_median_rpm(rate0, step, k)))


# --- the public function -----------------------------------------------------------

@contextlib.contextmanager
def _opencv_single_threaded():
    """OpenCV's own threads off while polar tracks (the process' setting, put back after).

    Its decoders and this thread's measurement already keep the cores busy; a remap of
    24 x 1440 samples split over OpenCV's pool cost more CPU in waking and spinning its
    threads than the split saved (1200 frames at 1080p: about 0.5 CPU s more).
    """
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def _auto_radii_probe(cx: float, cy: float, width: int, height: int) -> tuple[float, float]:
    r_max = min(cx, width - 1 - cx, cy, height - 1 - cy) - 2.0
    r_max = min(r_max, 0.5 * min(width, height))
    if r_max < 12:
        raise BadParameter(f"center {cx:g},{cy:g} is too close to the frame's edge for an annulus", param="center")
    return max(3.0, 0.04 * r_max), r_max


def track_polar(
    path: str,
    center_x: float | None = None,
    center_y: float | None = None,
    radii: tuple[float, float] | None = None,
    symmetry: int | None = None,
    rpm_range: tuple[float, float] | None = None,
    either_direction: bool = False,
    readout_s: float = 0.0,
    lowpass_order: int = 50,
    lowpass_cutoff: float = 0.1,
    max_frames: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
) -> PolarResult:
    """Speed of any rotating part from the rotation of an annulus around its axis.

    Parameters
    ----------
    path : str
        Video file.
    center_x, center_y : float, optional
        Rotation axis in full-frame px; default :func:`engine.tacho.roi.auto_center`.
    radii : (float, float), optional
        Annulus ``(r1, r2)``, px; default where the image changes from frame to frame.
    symmetry : int, optional
        How many times the pattern repeats per turn (blades); default detected.
    rpm_range : (float, float), optional
        Signed rpm ``(lo, hi)``, counter-clockwise positive as seen in the video
        (a clockwise fan at 250 rpm: ``(-300, -200)``), that the speed lies in;
        resolves the blade aliases when only one falls inside.
    either_direction : bool
        ``rpm_range`` bounds the speed's magnitude (``0 <= lo``): it may turn
        either way, and an alias in either direction counts (two, one each way,
        leave it ambiguous).
    readout_s : float
        Rolling-shutter readout of a full frame, s: the annulus' centre row is
        exposed ``readout_s * y / height`` after the frame's timestamp.
    lowpass_order, lowpass_cutoff : int, float
        The IAS low-pass (as the hex method's).
    max_frames : int, optional
        Only the first frames.
    progress : callable, optional
        ``progress(done, total)`` after each frame.
    workers : int
        Decoders that decode and unwrap the frames: with 2 or more, worker
        threads (single-threaded decoders, see
        :mod:`engine.tacho.polar_segments`) take contiguous segments of the
        video while this thread measures the blocks in frame order. The
        result does not depend on it: the same frames, timestamps and polar
        images, measured in the same order (where a seek would decode a frame
        otherwise than reading on, the video is read in order here instead).
        1 decodes in this process (in a thread of its own).

    Returns
    -------
    PolarResult

    Raises
    ------
    InputError
        Unreadable video, a centre outside the frame, bad radii, symmetry or rpm_range.
    """
    t0 = time.perf_counter()
    info = probe(path)
    if symmetry is not None and not (isinstance(symmetry, (int, np.integer)) and 1 <= symmetry <= 360):
        raise BadParameter(f"symmetry must be a whole number 1..360, got {symmetry!r}", param="symmetry")
    if rpm_range is not None:
        lo, hi = (float(v) for v in rpm_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise BadParameter(f"rpm_range must be (lo, hi) with lo < hi, got {rpm_range!r}", param="rpm_range")
        rpm_range = (lo, hi)
        if either_direction and lo < 0:
            raise BadParameter(f"rpm_range for either direction must have lo >= 0, got {rpm_range!r}",
                               param="rpm_range")
    ranges = _ranges_of(rpm_range, bool(either_direction))
    if not (isinstance(lowpass_order, (int, np.integer)) and lowpass_order >= 2):
        raise BadParameter(f"lowpass_order must be an integer >= 2, got {lowpass_order!r}", param="lowpass_order")
    if not 0.0 < lowpass_cutoff < 1.0:
        raise BadParameter(f"lowpass_cutoff must be in (0, 1), got {lowpass_cutoff!r}", param="lowpass_cutoff")
    if readout_s < 0:
        raise BadParameter(f"readout_s must be >= 0, got {readout_s!r}", param="readout_s")
    if radii is not None:
        r1, r2 = (float(v) for v in radii)
        if not (np.isfinite(r1) and np.isfinite(r2) and 0 < r1 < r2):
            raise BadParameter(f"radii must be (r1, r2) px with 0 < r1 < r2, got {radii!r}", param="radii")
    if (center_x is None) != (center_y is None):
        raise BadParameter("give both center_x and center_y, or neither", param="center")
    n_total = info.n_frames if max_frames is None else max(0, min(info.n_frames, int(max_frames)))
    from . import _polar_parallel  # (here: it imports this module's block measurement)

    pool = None
    if int(workers) >= 2 and n_total >= BLOCK_FRAMES + _polar_parallel.SEGMENT_FRAMES:
        # started now: the workers read the file's timestamps while the centre is found here
        try:
            pool = _polar_parallel.SegmentPool.start(path, int(workers))
        except RuntimeError as exc:  # (no thread to be had: "can't start new thread")
            _log.info("%s: no polar worker threads (%s): one decoder", path, exc)
            pool = None
    try:
        with _opencv_single_threaded():
            return _track_polar(path, info, n_total, center_x, center_y, radii, symmetry, rpm_range,
                                either_direction, ranges, readout_s, lowpass_order, lowpass_cutoff, progress, pool, t0)
    finally:
        if pool is not None:
            pool.close()


def _track_polar(path, info, n_total, center_x, center_y, radii, symmetry, rpm_range, either_direction, ranges,
                 readout_s, lowpass_order, lowpass_cutoff, progress, pool, t0) -> PolarResult:
    """:func:`track_polar` past its checks of the parameters (``pool``: the started workers, or None)."""
    # (from the Y plane, as the frames are unwrapped from: the centre is found while the decoders wait for it)
    # (with the workers started, the centre's frames are decoded in two threads too: they would wait idle)
    cx, cy, why, tilt = rotation_center(path, info, center_x, center_y, luma_plane=True, threads=2 if pool else 1,
                                        tilt=True)
    unusable_because: list[str] = [why] if why else []
    if radii is None:
        r_lo, r_hi = _auto_radii_probe(cx, cy, info.width, info.height)
        probe_radii = np.linspace(r_lo, r_hi, PROBE_RADII)
        probing = True
    else:
        r1, r2 = (float(v) for v in radii)
        n_r = int(np.clip(round((r2 - r1) / 4.0), 8, MAX_RADII))
        probe_radii = np.linspace(r1, r2, n_r)
        r_hi = r2
        probing = False
    n_bins = _n_bins_for(float(probe_radii[-1]))
    crop = crop_for(cx, cy, int(2 * np.ceil(r_hi) + 7), info.width, info.height)

    def measure():
        return _Measure(probe_radii, n_bins, (cx - crop.x0, cy - crop.y0), probing, symmetry,
                        readout_s=readout_s, frame_height=info.height, rpm_range=ranges, tilt=tilt)

    meas = measure()
    try:
        done = None
        if pool is not None:
            from . import _polar_parallel

            try:
                done = _polar_parallel.track_segments(path, meas, crop, n_total, pool, progress)
            except _polar_parallel.ParallelFailed as exc:
                # the frames in order here instead (the same result, only slower)
                _log.info("%s: polar workers fell back to one decoder: %s", path, exc)
                pool.close()
                meas.spill.close()
                meas = measure()
        if done is None:
            done = 0
            for fr in prefetched(iter_frames(path, crop, stop=n_total, luma_plane="uint8", side=True)):
                meas.add(fr.index, fr.t_s, fr.image, fr.side)
                done += 1
                if progress is not None:
                    progress(done, n_total)
        if done < 2:
            raise InputError(f"{path}: fewer than 2 decodable frames: no rotation to measure")
        meas.finish()
        result = _assemble(path, info, meas, cx, cy, ranges, readout_s, lowpass_order, lowpass_cutoff,
                           unusable_because, symmetry is not None)
    finally:
        meas.spill.close()
    result.rpm_range, result.rpm_either_direction = rpm_range, bool(either_direction) and rpm_range is not None
    result.elapsed_s = time.perf_counter() - t0
    return result



def _fmt_rpm(v: float) -> str:
    # halves away from zero, as the CLI's warning and the web page round them (-247.5 reads -248, +352.5 +353);
    # an int: a candidate of -0.1 rpm reads 0, not -0
    r = int(math.copysign(math.floor(abs(v) + 0.5), v))
    return f"{r:+d}" if r else "0"


def _assemble(path, info, meas: _Measure, cx, cy, rpm_range, readout_s, order, cutoff,
              unusable_because: list[str], given_symmetry: bool) -> PolarResult:
    cont = meas.cont
    n_sym = int(meas.symmetry)
    period = TWO_PI / n_sym
    n = cont.n
    frame = np.asarray(meas.index)
    # the annulus' centre row is exposed readout_s * y / height after the frame's timestamp
    t = np.asarray(meas.t, dtype=np.float64) + readout_s * float(np.clip(cy, 0, info.height - 1)) / info.height
    dts = np.diff(t)
    fps = float(1.0 / np.median(dts)) if dts.size and np.median(dts) > 0 else info.fps_nominal
    height = np.asarray(meas.height, dtype=np.float64).copy()
    strong = np.asarray(cont.strong)
    jump = np.asarray(cont.jump)
    seg_of = np.asarray(cont.seg)
    per = np.asarray(cont.periods)
    # how sharp each frame's pattern is, at the symmetry's harmonics
    sharp = None
    if len(meas.sharp) == n and n_sym <= MARK_ORDERS:
        sharp = np.asarray(meas.sharp)[:, n_sym::n_sym].sum(axis=1)
    # segments: resolve each one's alias
    segments: list[_Segment] = []
    for s in np.unique(seg_of[1:]) if n > 1 else []:
        pairs = np.flatnonzero(seg_of == s)
        pairs = pairs[pairs >= 1]
        if pairs.size == 0:
            continue
        sg = _Segment(pairs)
        _resolve(sg, cont, t, meas.marks, n_sym, fps, rpm_range, int(s), sharp)
        if sg.ambiguous:
            _stated_candidates(sg, meas, cont, t, n_sym)
        segments.append(sg)
    inc = np.asarray(cont.inc, dtype=np.float64).copy()
    ambiguous_pair = np.zeros(n, bool)
    unsheared = 0
    for sg in segments:
        inc[sg.pairs] += sg.k * per[sg.pairs] * period
        if sg.ambiguous:
            ambiguous_pair[sg.pairs] = True
        alt = meas.unsheared(sg.k) if not sg.ambiguous else None  # (an ambiguous stretch has no valid sample)
        if alt:
            # the rotation measured with this alias' rolling-shutter shear undone
            for i in sg.pairs:
                got = alt.get(int(i))
                if got is None or not np.isfinite(got[0]) or not strong[i] or jump[i]:
                    continue
                d = _on_track(got[0], inc[i], period)
                if d is not None:
                    inc[i], height[i] = d, got[1]
                    unsheared += 1
    inc[0] = 0.0
    angle = np.cumsum(inc)
    v = ias_lowpassed(t, angle, order, cutoff) if n >= 4 else np.full(n, np.nan)
    # --- validity: right to within 2 %
    reach = max(1, order // 10)
    bad_pair = ~strong | jump | ~(np.nan_to_num(height, nan=0.0) >= VALID_PEAK)
    bad_pair[0] = False
    bad = np.zeros(n, bool)
    if bad_pair.any():
        # a bad pair i spoils the increment between samples i-1 and i, and the filtered speed around it
        b = bad_pair | np.roll(bad_pair, -1) & (np.arange(n) < n - 1)
        bad = _near(b, reach)
    amb = np.zeros(n, bool)
    if ambiguous_pair.any():
        amb = _near(ambiguous_pair | np.roll(ambiguous_pair, -1), reach)
    fin = np.isfinite(v)
    top = float(np.nanpercentile(np.abs(v[fin]), 95)) if fin.any() else 0.0
    bias_ok = unbiased(v, smoothing_bias(t, angle, order, cutoff), top) if fin.sum() > 3 else np.zeros(n, bool)
    with np.errstate(invalid="ignore"):
        floor_ok = fin & (np.abs(v) >= SPEED_FLOOR_REL * top) & (top > 0)
        # and an absolute floor: the rotation between two frames is measured to a few hundredths of a
        # degree at best (static residue, a shaking camera), so a rotor turning less than
        # MIN_DEG_PER_FRAME per frame cannot be confirmed to 2 % (seen: 0.016 deg/frame off at
        # 0.7 deg/frame, 2.3 % slow, valid)
        slow = fin & (np.abs(v) * 360.0 / fps < MIN_DEG_PER_FRAME)
        floor_ok &= ~slow
        # what the image measures is the rotation modulo the pattern's repeat: a rotor turning within
        # MIN_DEG_PER_FRAME of a whole number of repeats per frame looks nearly still, and the same
        # static-scene residue makes the same absolute error in it, whatever alias is added back
        # (seen: an 11-blade rotor at 5.23 rev/s, 1.3 deg/frame from a strobe at 60 fps, read 0.06:
        # 4 % fast, valid, resolved by its once-per-turn mark). That is the static split taking a pattern
        # that barely moves over the block for part of the static scene: how far it moves is told against
        # its repeat, so for a fine pattern (a 40-tooth wheel repeats every 9 deg, which MIN_DEG_PER_FRAME
        # would leave two thirds of every speed) the bound is NEAR_STROBE_REPEAT of the repeat, the share
        # 3 deg is of the finest repeat (30 deg, 12 blades) the bound was set on
        apparent = _nearest_zero(inc, period)
        apparent[0] = 0.0
        v_app = ias_lowpassed(t, np.cumsum(apparent), order, cutoff) if n >= 4 else np.full(n, np.nan)
        near_strobe = fin & ~slow & (np.abs(v_app) * 360.0 / fps < _strobe_deg(n_sym))
        floor_ok &= ~near_strobe
    edge = settled_mask(n, order)
    # near a standstill the rotor at rest is part of the block's static scene, and the split of the
    # two is least sure: the speed into and out of a stop is not confirmed (seen: 2.2 % slow, valid,
    # 0.25 s before a stop, the rotation measured 0.18 deg/frame short)
    still = _still_runs(inc, per, strong, max(STILL_RUN_MIN, int(round(STILL_RUN_S * fps))))
    stop_ok = ~_near(still, max(1, int(round(STOP_GUARD_S * fps)))) if still.any() else np.ones(n, bool)
    # the static split's choice of frames: refitted on the turning frames alone (the sharp rotor at rest
    # and the blurred one turning are not one pattern), a speed that moves by more than SPLIT_REL is not
    # sure to 2 % (seen: a blurred rotor coasting to a stop, about 14 % slow over the block up to 2 s
    # before the stop, 4 samples valid; the refit alone made 17 others 2.3 % slow valid)
    def wrapped(x):  # (per pair: the alias of a rotation difference nearest zero)
        return np.nan_to_num(_nearest_zero(x, period))

    def speed_moved_by(d):  # the track's speed with each pair's rotation moved by d (not the first's)
        d = d.copy()
        d[0] = 0.0
        return ias_lowpassed(t, np.cumsum(inc + d), order, cutoff)

    scale = np.maximum(np.abs(v), SPEED_FLOOR_REL * top)
    split_ok = np.ones(n, bool)
    lag_alt = np.asarray(meas.lag_alt, dtype=np.float64)
    if lag_alt.size == n and n >= 4:
        d = wrapped(lag_alt - np.asarray(meas.lag, dtype=np.float64))
        if np.any(d[1:] != 0.0):
            with np.errstate(invalid="ignore"):
                split_ok = ~(fin & (np.abs(speed_moved_by(d) - v) > SPLIT_REL * scale))
    # the speed seen on the inner and on the outer half of the annulus' rows, each the alias of its own rotation
    # nearest the track's: where they differ by more than HALVES_REL the measurement has a bias that turns
    # the two unalike, and the speed is not confirmed (seen: a blurred hub mark at crf 31 running down,
    # 2-3 % slow and valid below 1 rev/s, its two halves 1-4 % apart; no other rotor of 40 held-out draws
    # had a valid sample whose halves differed so)
    halves_ok = np.ones(n, bool)
    lag_in = np.asarray(meas.lag_in, dtype=np.float64)
    lag_out = np.asarray(meas.lag_out, dtype=np.float64)
    if lag_in.size == n and lag_out.size == n and n >= 4 and np.isfinite(lag_in).any():
        with np.errstate(invalid="ignore"):
            halves_ok = ~(fin & (np.abs(speed_moved_by(wrapped(lag_in - inc)) - speed_moved_by(wrapped(lag_out - inc)))
                                 > HALVES_REL * scale))
    # an error that repeats every few pairs: the codec's, whose frame types and references recur (seen: a 3-blade
    # run-up at crf 32 through 40 deg a frame, a third of its pitch, every third pair 2 deg short, the speed 2.4 %
    # slow, valid; the same run-up at crf 18 exact): the pairs' rotations less the smooth speed's, tested for a
    # cycle large enough to move the speed by half the tolerance
    cycle_ok = np.ones(n, bool)
    if n >= 4:
        ref = np.zeros(n)
        ref[1:] = np.pi * (v[1:] + v[:-1]) * dts  # (rad: the low-passed speed's rotation over each pair)
        judge = strong & ~jump & np.isfinite(ref) & fin
        judge[0] = False
        cyclic = _cyclic_errors(inc - np.nan_to_num(ref), judge, np.nan_to_num(ref), p_false=CYCLE_P)
        if cyclic.any():
            cycle_ok = ~_near(cyclic, reach)
    valid = fin & edge & ~bad & ~amb & bias_ok & floor_ok & stop_ok & split_ok & halves_ok & cycle_ok
    # as on the hex path: a sample that passes every check only for an instant, between failing ones,
    # passed at the margin of the checks' noise (seen: 4 samples 11 % slow, coasting to a stop)
    valid = without_short_runs(valid, MIN_VALID_RUN)
    # --- the statements
    # the answer is the longest stretch's (a shorter ambiguous one only loses its samples)
    main = max(segments, key=lambda sg: sg.pairs.size) if segments else None
    ambiguous = main is None or main.ambiguous
    if main is None or main.ambiguous_why == "few_pairs":
        # nothing to choose between: too short (or too faint) a clip to measure a speed at all
        unusable_because = unusable_because + ["too few frame pairs could be measured to tell a speed"]
    candidates = [round(c[1], 1) for c in (main.candidates if main else [])][:MAX_CANDIDATES]
    spacing_rpm = 60.0 * fps / n_sym
    source = "given" if given_symmetry else "detected from its angular harmonics"
    sym_txt = (f"the pattern repeats {n_sym} times per turn ({source})" if n_sym > 1
               else f"the pattern has no rotational symmetry ({source})")
    if n_sym > 1:
        sym_txt += (f", so one frame tells the rotation only modulo {360.0 / n_sym:g} deg: the speed modulo "
                    f"{spacing_rpm:.0f} rpm at {fps:.2f} fps")
    resolved = sorted({sg.resolved_by for sg in segments if sg.resolved_by})
    if main is None:
        why = "no frame pair could be measured"
    elif ambiguous:
        amb_seg = max((sg for sg in segments if sg.ambiguous), key=lambda sg: sg.pairs.size)
        c_txt = ", ".join(_fmt_rpm(c[1]) for c in amb_seg.candidates[:N_CANDIDATES])
        c_more = "" if len(amb_seg.candidates) <= N_CANDIDATES else \
            f" (or {len(amb_seg.candidates) - N_CANDIDATES} more, every {spacing_rpm:.0f} rpm)"
        if amb_seg.ambiguous_why == "few_pairs":
            why = "too few frame pairs could be measured to tell a speed"
        elif amb_seg.ambiguous_why == "outside_range":
            why = f"ambiguous: {amb_seg.note}; the nearest aliases are {c_txt} rpm{c_more}"
        elif amb_seg.ambiguous_why == "disagree":
            why = (f"ambiguous: the speed could be {c_txt} rpm{c_more} (counter-clockwise positive): {amb_seg.note}; "
                   "give rpm_range")
        else:
            mark = f" ({amb_seg.note})" if amb_seg.note else ""
            why = (f"ambiguous: the speed could be {c_txt} rpm{c_more} (counter-clockwise positive) and nothing in the video "
                   f"tells these aliases apart: no once-per-revolution feature{mark} and no standstill; give "
                   "rpm_range=(lo, hi) in signed rpm, or put a mark on the rotor")
    else:
        how = {
            "rpm_range": (f"rpm_range: only one alias lies in {_range_text(rpm_range)}" if rpm_range else "rpm_range"),
            "once-per-revolution feature": "a once-per-revolution feature: the rotor's pattern is coherent only "
                                           "along this alias' angle track",
            "standstill": "continuity from standstill: the rotor is seen standing still and followed from there",
            "no symmetry": "the pattern is not symmetric (taken as less than half a turn per frame)",
        }
        why = "resolved by " + "; ".join(how[r] for r in resolved)
        also = [e for e in main.evidence[1:]]
        if also:
            why += "; " + " and ".join({"once-per-revolution feature": "a once-per-revolution feature",
                                        "standstill": "continuity from standstill"}[e] for e in also) + " agree"
        if main.note and set(main.evidence) & {"standstill", "once-per-revolution feature"}:
            why += f" ({main.note})"
    reason = f"{sym_txt}; {why}"
    # --- the verdict
    quality = _assess(valid, edge, height, inc, ambiguous, reason, unusable_because, segments, bias_ok, fin,
                      slow=slow if fin.sum() > 0 else None, split_doubt=~split_ok, halves_differ=~halves_ok,
                      cyclic=~cycle_ok,
                      near_strobe=near_strobe if fin.sum() > 0 else None, n_sym=n_sym,
                      diff_doubt=np.asarray(meas.diff_doubt, bool) if len(meas.diff_doubt) == n else None,
                      coherence=_pair_coherence(np.asarray(meas.lag, dtype=np.float64), main.pairs, n_sym)
                      if main is not None and main.ambiguous and main.candidates else None)
    if quality.verdict == "unusable" or ambiguous:
        # (an ambiguous answer has no valid sample, as its valid_fraction says, even where a shorter stretch was
        # resolved: seen, a run-up from rest whose first 3 % stayed valid beside an ambiguous rest of the clip)
        valid[:] = False
    if not quality.rotating:
        # no alias question without a consistent rotation: say what is wrong instead
        ambiguous, candidates = False, []
        reason = "; ".join(quality.reasons)
        for sg in segments:
            sg.resolved_by = None
    stats = {
        "row_selection": meas.selection,
        "rolling_shutter_corrected_pairs": unsheared,
        "segments": [{"first_frame": int(frame[sg.pairs[0]]), "last_frame": int(frame[sg.pairs[-1]]),
                      "k": sg.k, "ambiguous": sg.ambiguous, "resolved_by": sg.resolved_by,
                      "evidence": list(sg.evidence), "note": sg.note,
                      "candidates_rpm": [round(c[1], 1) for c in sg.candidates]} for sg in segments],
    }
    radii = meas.sampler.radii
    return PolarResult(
        path=path, center_x=float(cx), center_y=float(cy), radii_px=(float(radii[0]), float(radii[-1])),
        n_bins=meas.n_bins, fps=fps, frame=frame, t_s=t, angle_rad=angle, increment_rad=inc, rev_per_s=v,
        valid=valid, peak=height, symmetry=n_sym,
        symmetry_source="given" if given_symmetry else "detected", ambiguous=ambiguous,
        resolved_by=None if ambiguous else (main.resolved_by if main else None), candidates_rpm=candidates,
        candidates_t_s=(float(t[main.pairs[0] - 1]), float(t[main.pairs[-1]])) if main is not None and candidates
        else None,
        reason=reason, quality=quality, readout_s=readout_s, lowpass_order=order, lowpass_cutoff=cutoff,
        rpm_range=rpm_range, stats=stats, tilt=meas.sampler.tilt, lighting=list(meas.lighting),
        occluded_share=0.0 if meas.occluded is None else float(meas.occluded.mean()),
    )


def _still_runs(inc: np.ndarray, periods: np.ndarray, strong: np.ndarray, run_min: int) -> np.ndarray:
    """Pairs in runs of at least ``run_min`` that turn less than STILL_DEG_PER_FRAME per frame period."""
    near = strong & (np.abs(inc) < np.radians(STILL_DEG_PER_FRAME) * np.maximum(periods, 1))
    return without_short_runs(near, run_min)


def _cyclic_errors(resid: np.ndarray, use: np.ndarray, scale: np.ndarray, orders=CYCLE_ORDERS,
                   cycles: int = CYCLE_WINDOW, p_false: float = CYCLE_P, rel: float = CYCLE_REL):
    """Pairs in a stretch whose rotations repeat an error every ``q`` frames (``q`` in ``orders``).

    ``resid`` (rad): each pair's rotation less the smooth track's; ``use``: the pairs to judge by;
    ``scale`` (rad): each pair's rotation, the error's yardstick. Over ``cycles`` repeats about
    each pair, the mean residual of each of the ``q`` phases is compared with the scatter within
    them (an F test at ``p_false``), and a pattern ``q rel`` of the rotation or larger peak to peak
    (one pair in ``q`` off by that much moves the mean rotation by ``rel``) that the scatter does not
    explain flags the window's pairs.
    """
    from scipy.stats import f as f_dist

    n = resid.size
    flag = np.zeros(n, bool)
    e = np.where(use, np.nan_to_num(resid), 0.0)
    w = use.astype(np.float64)
    for q in orders:
        L = cycles * q
        if n < L + 1:
            continue
        kern = np.zeros(L)
        kern[::q] = 1.0
        # per window start a, per phase ph: sums over pairs a + ph + q j (j < cycles)
        starts = np.arange(n - L + 1)
        m_ph, n_ph, ss_ph = [], [], []
        for ph in range(q):
            sel = np.correlate(w[ph:], kern, mode="valid")[: starts.size]
            s1 = np.correlate(e[ph:], kern, mode="valid")[: starts.size]
            s2 = np.correlate(e[ph:] ** 2, kern, mode="valid")[: starts.size]
            pad = starts.size - sel.size
            if pad > 0:
                sel, s1, s2 = (np.concatenate([x, np.zeros(pad)]) for x in (sel, s1, s2))
            n_ph.append(sel)
            m_ph.append(s1 / np.maximum(sel, 1.0))
            ss_ph.append(s2 - s1 * s1 / np.maximum(sel, 1.0))
        n_ph, m_ph, ss_ph = np.array(n_ph), np.array(m_ph), np.array(ss_ph)
        tot = n_ph.sum(axis=0)
        full = (n_ph >= 2).all(axis=0)
        mean = (n_ph * m_ph).sum(axis=0) / np.maximum(tot, 1.0)
        between = (n_ph * (m_ph - mean) ** 2).sum(axis=0) / (q - 1)
        within = ss_ph.sum(axis=0) / np.maximum(tot - q, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            F = np.where(full, between / np.maximum(within, 1e-30), 0.0)
        crit = f_dist.isf(p_false, q - 1, np.maximum(tot - q, 1.0))  # (the pairs judged in each window)
        mid = np.clip(starts + L // 2, 0, n - 1)
        ptp = m_ph.max(axis=0) - m_ph.min(axis=0)
        hit = full & (F > crit) & (ptp > q * rel * np.abs(scale[mid]))
        for a in np.flatnonzero(hit):
            flag[a:a + L] = True
    return flag


def _near(mask: np.ndarray, reach: int) -> np.ndarray:
    """Samples within ``reach`` of a True one (as long as ``mask``, however short the clip)."""
    n = mask.size
    return np.convolve(mask.astype(float), np.ones(2 * reach + 1), mode="full")[reach:reach + n] > 0


def _pct(x: float) -> str:
    return f"{100.0 * x:.0f} %"


#: an ambiguous stretch states its candidates only where its pairs' rotations, modulo the pattern's angle, go on
#: from one pair to the next at least this coherently (see _pair_coherence)
CANDIDATE_COHERENCE = 0.5


def _pair_coherence(lag: np.ndarray, pairs: np.ndarray, n_sym: int) -> float | None:
    """How consistently a stretch's rotation is measured, whatever its alias: ``|mean exp(1j N (lag[j+1] -
    lag[j]))|`` over its consecutive pairs ``j, j + 1`` (1: each pair's rotation, modulo the pattern's angle
    ``2 pi / N``, follows on from the one before, as any real speed does from one frame to the next; about 0:
    they are noise). None with fewer than 2 such pairs.

    The candidates are every alias of the stretch's median rotation: where that rotation is noise, they are
    all wrong together (seen: a dim 5-blade rotor under noise 12.5, correlation peak 0.37, its candidates
    23 % off the truth, coherence 0.14; every ambiguous draw whose candidates listed the truth, 0.93-1.0).
    """
    idx = np.asarray(pairs, dtype=np.int64)
    if idx.size < 3:
        return None
    idx = np.sort(idx)
    nxt = np.flatnonzero(np.diff(idx) == 1)
    a, b = lag[idx[nxt]], lag[idx[nxt] + 1]
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 2:
        return None
    return float(np.abs(np.mean(np.exp(1j * n_sym * (b[ok] - a[ok])))))


def _assess(valid, edge, height, inc, ambiguous, reason, unusable_because, segments, bias_ok, fin,
            slow=None, split_doubt=None, near_strobe=None, n_sym: int = 1, halves_differ=None,
            diff_doubt=None, coherence: float | None = None, cyclic=None) -> Assessment:
    n = valid.size
    reasons: list[str] = list(unusable_because)
    stats: dict = {}
    h = height[1:] if n > 1 else height
    med_peak = float(np.nanmedian(h)) if np.isfinite(h).any() else 0.0
    stats["median_rotation_peak"] = med_peak
    rotating = med_peak >= MIN_PEAK
    if not rotating:
        reasons.append("the image shows no consistent rotation between frames (noise, darkness or no texture)")
    share = turning_share(inc[1:]) if n > 1 else None
    if share is not None:
        stats["turning_share"] = share
    if rotating and share is not None and share < USABLE_VALID:
        rotating = False
        reasons.append(f"nothing turns in the annulus (in {_pct(share)} of the frame pairs; or it turns by exactly "
                       "a multiple of the pattern's symmetry angle per frame)")
    if coherence is not None:
        stats["ambiguous_pair_coherence"] = coherence
    if rotating and ambiguous and coherence is not None and coherence < CANDIDATE_COHERENCE:
        # (no alias question then: every candidate would be the same noise moved by a pattern's angle)
        rotating = False
        reasons.append(f"the rotation between frames is not measured consistently: modulo the pattern's "
                       f"{360.0 / n_sym:g} deg it changes at random from one frame pair to the next (coherence "
                       f"{coherence:.2f}; too little contrast for the noise, or too much blur): no speed, nor "
                       "its aliases, can be told")
    # (per frame pair, so over the pairs, not the settled samples: it decides what the continuity follows)
    untrusted = float(np.mean(diff_doubt[1:])) if diff_doubt is not None and n > 1 else 0.0
    stats["differences_disagree_fraction"] = untrusted
    if rotating and untrusted > 1.0 - GOOD_VALID:
        reasons.append(f"in {_pct(untrusted)} of frame pairs the rotation read from the frames' differences is "
                       f"more than {DIFF_AGREE_DEG:g} deg and {100 * DIFF_AGREE_REL:g} % off the one measured with "
                       "the static scene removed (the rotor "
                       "turning blurred behind its sharper self at rest, a rolling shutter's shear at speed): "
                       "those pairs are not trusted")
    if rotating and ambiguous and reason.split("; ", 1)[-1] not in reasons:
        reasons.append(reason.split("; ", 1)[-1])
    settled = int(edge.sum())
    valid_fraction = float(valid.mean()) if n else 0.0
    judged = float(valid[edge].mean()) if settled else 0.0
    stats["settled_valid_fraction"] = judged
    if rotating and not ambiguous:
        bent = 1.0 - float(np.mean(bias_ok[edge & fin])) if (edge & fin).any() else 0.0
        stats["lowpass_bent_fraction"] = bent
        if bent > 1.0 - GOOD_VALID:
            reasons.append(f"the speed changes too fast for the low-pass filter in {_pct(bent)} of samples: "
                           "those are marked invalid")
        slow_frac = float(np.mean(slow[edge & fin])) if slow is not None and (edge & fin).any() else 0.0
        stats["too_slow_fraction"] = slow_frac
        strobe_frac = float(np.mean(near_strobe[edge & fin])) if near_strobe is not None and (edge & fin).any() \
            else 0.0
        stats["near_strobe_fraction"] = strobe_frac
        if strobe_frac > 1.0 - GOOD_VALID:
            reasons.append(f"the {n_sym}-fold pattern turns within {_strobe_deg(n_sym):.2g} deg of a whole number of its "
                           f"repeats per frame in {_pct(strobe_frac)} of samples (it looks nearly still, as in a "
                           "strobe): too little rotation to be measured to 2 %, those are marked invalid")
        if slow_frac > 1.0 - GOOD_VALID:
            reasons.append(f"the rotor turns less than {MIN_DEG_PER_FRAME:g} deg per frame in {_pct(slow_frac)} of "
                           "samples, too little to be measured to 2 %: those are marked invalid")
        doubt = float(np.mean(split_doubt[edge & fin])) if split_doubt is not None and (edge & fin).any() else 0.0
        stats["split_doubt_fraction"] = doubt
        if doubt > 1.0 - GOOD_VALID:
            reasons.append(f"around a stop the speed depends on which frames the static scene is taken from by more "
                           f"than {100 * SPLIT_REL:g} % (the rotor at rest looks sharper than turning): "
                           f"{_pct(doubt)} of samples are not confirmed")
        differ = float(np.mean(halves_differ[edge & fin])) \
            if halves_differ is not None and (edge & fin).any() else 0.0
        stats["halves_differ_fraction"] = differ
        if differ > 1.0 - GOOD_VALID:
            reasons.append(f"the inner and the outer half of the annulus turn at speeds more than {100 * HALVES_REL:g} % "
                           f"apart in {_pct(differ)} of samples (a bias of the measurement: heavy compression, "
                           "blur, an axis off centre): those are not confirmed")
        recur = float(np.mean(cyclic[edge & fin])) if cyclic is not None and (edge & fin).any() else 0.0
        stats["cyclic_error_fraction"] = recur
        if recur > 1.0 - GOOD_VALID:
            reasons.append(f"the rotation between frames repeats an error every few frames in {_pct(recur)} of "
                           "samples (the video's compression, whose frame types recur, and its errors with "
                           "them): those are not confirmed")
        part = [sg for sg in segments if sg.ambiguous]
        if part:
            reasons.append("part of the video stays ambiguous (its samples are invalid)")
    if unusable_because or not rotating or (not ambiguous and judged < USABLE_VALID):
        verdict = "unusable"
        if rotating and not ambiguous and not unusable_because:
            reasons.append(f"only {_pct(judged)} of the speed samples are right to within 2 %")
        valid_fraction = 0.0
    elif ambiguous:
        # the rotation is measured, only its alias is not known: a result that
        # states its candidates (none of its samples is valid: none is known to 2 %)
        verdict = "degraded"
        valid_fraction = 0.0
    elif judged < GOOD_VALID or len(reasons) > 0:
        verdict = "degraded"
        if judged < GOOD_VALID:
            reasons.append(f"{_pct(1.0 - judged)} of the speed samples (away from the filter's ends) "
                           "are marked invalid")
    else:
        verdict = "good"
    return Assessment(verdict=verdict, valid_fraction=valid_fraction, reasons=reasons, hexagon_found=False,
                      rotating=rotating, stats=stats)
