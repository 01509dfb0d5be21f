"""Synthetic test videos of the fan with a known rotation (ground truth).

The real SURVISHNO 2019 video is not available, so the project renders its
own: a 10-blade fan whose hexagonal nut (outer hexagon) carries a hex screw
head (inner hexagon) with the "8.8" and "JD" logos at the two ends of one
diagonal, filmed by a phone (rolling shutter, motion blur, wobbling axis,
autofocus breathing, drifting light, a fixed specular highlight, sensor noise,
lossy codec, optional variable frame rate).

Truth convention
----------------
``angle_rad`` is the direction of the inner-hexagon vertex next to the "8.8"
logo, seen from the inner-hexagon centre, counter-clockwise positive with image
y pointing down: ``angle = atan2(-(y_v - y_c), x_v - x_c)``; at 0 the vertex
points to +x.  Each truth row holds the angle, speed and hexagon centres at the
frame's presentation timestamp ``t_s``, which is the exposure centre of image
row 0; row ``y`` is exposed at ``t_s + readout_s * y / height``.

Looks and scenes
----------------
``SynthConfig.appearance`` (an :class:`~engine.synth.appearance.Appearance`,
e.g. ``random_appearance(seed)``) changes what hub, nut, head, logos, blades,
light and camera look like; ``None`` is the original look, rendered byte for
byte as before.  ``SynthConfig.scene`` picks what is filmed:

* ``"fan"``: the turning fan (truth as above);
* ``"static"``: the same scene standing still: speed 0, constant angle;
* ``"round_hub"``: the fan turns, but the hub carries a round cap (the nut's
  size and luminance) instead of nut, screw head and logos; the truth is the
  true rotation, the centres are the cap's (outer) and the axis' (inner).
  With ``Appearance(n_blades=N)`` it is an N-bladed rotor for the polar
  method; ``hub_mark_lum`` paints a once-per-revolution mark on the cap and
  ``tape_lum`` tapes one blade (see :mod:`engine.synth.appearance`);
* ``"noise"``: uniformly random pixels, new every frame;
* ``"black"``: a black frame with sensor noise.

For ``noise`` and ``black`` nothing rotates in the picture: ``angle_rad``,
``rev_per_s`` and the centres of every truth row are NaN.

Next to the truth CSV, ``OUT.appearance.json`` records the scene, the resolved
appearance (``null`` for the original look) and the sizes a bench needs to judge
an ROI: ``nut_radius_px``, ``head_radius_px`` (circumradii), ``hub_radius_px``,
``roi_side_px`` at the video's resolution; :func:`read_truth` reads it when present.

Public API: :class:`SynthConfig`, :func:`preset`, :func:`render_video`,
:func:`render_frame`, :func:`read_truth`, :class:`SynthTruth`,
:func:`make_profile`, :class:`SpeedProfile`.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from engine.errors import InputError
from engine.synth.appearance import Appearance, appearance_config, radii_px, resolve_look
from engine.synth.profiles import PROFILE_NAMES, SpeedProfile, make_profile
from engine.synth.scene import DEFAULT_LOOK, FrameRenderer, SceneParams
from engine.synth.writer import VideoWriter, codec_for_path, time_base_for

__all__ = [
    "SynthConfig", "AutofocusConfig", "IlluminationConfig", "HighlightConfig", "SynthTruth",
    "PRESETS", "preset", "scene_params", "frame_times", "render_video", "render_frame",
    "iter_frames", "read_truth", "make_profile", "SpeedProfile", "PROFILE_NAMES", "SCENES",
    "Appearance", "effective_exposure_s", "effective_noise_sigma", "effective_quality", "sidecar",
]

TRUTH_COLUMNS = ("frame", "t_s", "angle_rad", "rev_per_s", "outer_x", "outer_y", "inner_x", "inner_y")

# Independent random streams per stochastic step: changing one defect never
# reshuffles the others.
_S_SCENE, _S_AF, _S_LIGHT, _S_NOISE, _S_NOISE_FRAME, _S_VFR, _S_PIXELS = 2, 3, 4, 5, 6, 7, 8
_NOISE_PAD = 64

SCENES = ("fan", "noise", "black", "static", "round_hub")
_BLACK_Y = 22  # "black" scene luma (video range: 16 is RGB 0): a sensor black level, so the noise shows on both sides


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class AutofocusConfig(_Model):
    """Autofocus breathing: episodes of blur and slight zoom about the frame centre."""

    per_10s: float = Field(3.0, ge=0.0, le=30.0, description="episodes per 10 s of video (rounded)")
    max_sigma_px: float = Field(2.5, ge=0.0, le=10.0, description="peak Gaussian blur sigma at 1080p, px")
    max_scale: float = Field(0.015, ge=0.0, le=0.1, description="peak relative zoom, +-")
    min_s: float = Field(0.3, gt=0.0, le=5.0, description="shortest episode, s")
    max_s: float = Field(0.8, gt=0.0, le=5.0, description="longest episode, s")

    @model_validator(mode="after")
    def _order(self) -> "AutofocusConfig":
        if self.max_s < self.min_s:
            raise ValueError("autofocus max_s must be >= min_s")
        return self


class IlluminationConfig(_Model):
    """Slow global gain drift and a fixed light gradient across the frame."""

    drift: float = Field(0.15, ge=0.0, le=0.5, description="peak relative gain drift")
    drift_max_hz: float = Field(0.2, gt=0.0, le=2.0, description="highest drift frequency, Hz")
    gradient: float = Field(0.25, ge=0.0, le=1.0, description="relative gain change per frame height")


class HighlightConfig(_Model):
    """Specular highlight fixed on screen (a soft additive spot)."""

    dx: float = Field(4.0, description="spot x offset from the screw centre, in inner radii R' (x right)")
    dy: float = Field(-3.0, description="spot y offset from the screw centre, in inner radii R' (y down)")
    radius: float = Field(1.2, gt=0.0, le=20.0, description="spot Gaussian sigma, in inner radii R'")
    strength: float = Field(0.35, ge=0.0, le=2.0, description="peak added brightness (1 = full white)")


class SynthConfig(_Model):
    """Everything that defines a synthetic video; same config -> same bytes and truth."""

    width: int = Field(1920, ge=64, le=4096, description="frame width, px (even)")
    height: int = Field(1080, ge=64, le=4096, description="frame height, px (even)")
    fps: float = Field(30.0, gt=0.0, le=240.0, description="nominal frame rate, frames/s")
    seconds: float = Field(10.0, gt=0.0, le=3600.0, description="duration, s")
    profile: Literal["runup", "steady", "rundown", "stopstart", "constant"] = "runup"
    max_rev_per_s: float = Field(10.0, gt=0.0, le=14.0, description="top speed magnitude, rev/s")
    direction: Literal[1, -1] = Field(1, description="+1 counter-clockwise in the video, -1 clockwise")
    seed: int = Field(0, ge=0, le=2**32 - 1)
    codec: Literal["mpeg4", "h264", "hevc"] | None = Field(None, description="default from the file extension")
    quality: int | None = Field(None, ge=1, le=51, description="crf (h264/hevc) or qscale (mpeg4)")
    speed_preset: str | None = Field(None, description="x264/x265 preset; default veryfast/ultrafast")
    threads: int = Field(1, ge=0, le=64, description="encoder threads (0 = auto)")
    readout_s: float | None = Field(None, ge=0.0, le=1.0, description="rolling-shutter readout, s; default 0.6/fps")
    exposure_s: float = Field(0.002, ge=0.0, le=0.1, description="exposure (motion blur), s")
    wobble_px: float | None = Field(None, ge=0.0, le=50.0, description="outer-centre wobble radius, px; default 2 px at 1080p")
    inner_wobble_ratio: float = Field(0.6, ge=0.0, le=2.0, description="inner / outer wobble radius")
    parallax_px: float | None = Field(None, ge=0.0, le=20.0, description="inner-centre offset, px; default 0.5 px at 1080p")
    center: tuple[float, float] | None = Field(None, description="rotation axis in full-frame px; default seeded near the centre")
    angle0_rad: float | None = Field(None, description="truth angle at t=0; default seeded")
    autofocus: AutofocusConfig | None = Field(default_factory=AutofocusConfig)
    illumination: IlluminationConfig | None = Field(default_factory=IlluminationConfig)
    highlight: HighlightConfig | None = Field(default_factory=HighlightConfig)
    logo_contrast: float = Field(1.0, ge=0.0, le=1.0, description="logo stroke strength (1 strong, 0.2 faint)")
    noise_sigma: float = Field(3.0, ge=0.0, le=50.0, description="sensor noise sigma, grey levels")
    vfr_jitter: float = Field(0.0, ge=0.0, le=0.45, description="timestamp jitter, fraction of a frame period (peak-peak)")
    drop_fraction: float = Field(0.0, ge=0.0, le=0.5, description="fraction of frames dropped")
    shake_px: float = Field(0.0, ge=0.0, le=50.0, description="hand-held camera shake: the whole image moves by a "
                                                              "seeded sum of sinusoids (0.3-6 Hz) of this RMS "
                                                              "radius, px")
    profile_kw: dict[str, float] = Field(default_factory=dict, description="extra make_profile options")
    appearance: Appearance | None = Field(None, description="look of hub, nut, head, logos, blades, camera; None = the original look")
    scene: Literal["fan", "noise", "black", "static", "round_hub"] = Field(
        "fan", description="what is filmed: the fan, random pixels, black, the fan standing still, a round hub cap")

    @model_validator(mode="after")
    def _check(self) -> "SynthConfig":
        if self.width % 2 or self.height % 2:
            raise ValueError(f"width and height must be even for yuv420p, got {self.width}x{self.height}")
        period = 1.0 / self.fps
        if self.exposure_s > period:
            raise ValueError(f"exposure_s {self.exposure_s} exceeds the frame period {period:.4f} s")
        if self.readout_s is not None and self.readout_s > period:
            raise ValueError(f"readout_s {self.readout_s} exceeds the frame period {period:.4f} s")
        return self


def _config(**kw) -> SynthConfig:
    try:
        return SynthConfig(**kw)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        raise InputError(f"bad synth config{' ' + loc if loc else ''}: {msg}") from None


_CLEAN = dict(
    readout_s=0.0, exposure_s=0.0, wobble_px=0.0, parallax_px=0.0, autofocus=None,
    illumination=None, highlight=None, noise_sigma=0.0, vfr_jitter=0.0, drop_fraction=0.0,
    quality=None,
)

PRESETS: dict[str, dict] = {
    # all defects off: geometry exactly as the truth says (unit tests)
    "clean": _CLEAN,
    # the defaults: a typical phone video
    "phone": {},
    # highlight fixed over the screw, partly over the passing logos, faint logos
    "spot_faint": dict(
        highlight=HighlightConfig(dx=0.45, dy=-0.2, radius=0.35, strength=0.55),
        logo_contrast=0.25,
    ),
    # fast run-up with a long exposure: the logos smear out at the top speed
    "blurred_runup": dict(profile="runup", max_rev_per_s=13.5, exposure_s=0.006),
    # variable frame rate: jittered timestamps and 3 % dropped frames
    "vfr": dict(vfr_jitter=0.3, drop_fraction=0.03),
}


def preset(name: str, **overrides) -> SynthConfig:
    """Named configuration with overrides.

    Parameters
    ----------
    name : {"clean", "phone", "spot_faint", "blurred_runup", "vfr"}
    **overrides
        Any :class:`SynthConfig` field.  ``appearance`` may also be a look's
        name (see :func:`engine.synth.appearance.appearance_config`) or
        ``"random"`` (drawn with ``seed``); the run settings a named look needs
        (``strobe``) apply unless overridden too.

    Returns
    -------
    SynthConfig
    """
    if name not in PRESETS:
        raise InputError(f"unknown synth preset {name!r}; expected one of {', '.join(PRESETS)}")
    look = {}
    if isinstance(overrides.get("appearance"), str):
        look = appearance_config(overrides.pop("appearance"), seed=int(overrides.get("seed", 0)))
    return _config(**{**PRESETS[name], **look, **overrides})


# --- what an appearance overrides -----------------------------------------------

def effective_exposure_s(config: SynthConfig) -> float:
    """Exposure time, s: ``exposure_s``, or the appearance's blur at the top speed.

    ``blur_deg`` at ``max_rev_per_s`` gives ``blur_deg / 360 / max_rev_per_s``,
    capped at the frame period (a slow fan cannot smear further than a whole frame).
    """
    ap = config.appearance
    if ap is None or ap.blur_deg is None:
        return config.exposure_s
    return float(min(ap.blur_deg / 360.0 / config.max_rev_per_s, 1.0 / config.fps, 0.1))


def effective_noise_sigma(config: SynthConfig) -> float:
    """Sensor noise sigma, grey levels (the appearance's, else the config's)."""
    ap = config.appearance
    return config.noise_sigma if ap is None or ap.noise_sigma is None else float(ap.noise_sigma)


def effective_quality(config: SynthConfig, codec: str) -> int | None:
    """Encoder quality: the appearance's crf (mapped to a qscale for mpeg4), else ``quality``."""
    ap = config.appearance
    if ap is None or ap.crf is None:
        return config.quality
    if codec == "mpeg4":
        return int(np.clip(round((ap.crf - 11) / 4.0), 2, 8))  # crf 23 -> qscale 3 (its default), 32 -> 5
    return int(ap.crf)


def _still_profile(seconds: float, direction: int, angle0_rad: float) -> SpeedProfile:
    """Speed 0 throughout at a constant angle (the "static" scene)."""
    grid = np.array([0.0, float(seconds)])
    zero = np.zeros(2)
    return SpeedProfile("static", float(seconds), int(direction), float(angle0_rad),
                        lambda t: np.zeros_like(np.asarray(t, dtype=np.float64)), grid, zero, zero.copy())


# --- derived scene -----------------------------------------------------------

def scene_params(config: SynthConfig) -> SceneParams:
    """Resolve defaults and seeded choices of a config into the scene description."""
    c = config
    k = c.height / 1080.0
    ap = c.appearance
    look = DEFAULT_LOOK if ap is None and c.scene != "round_hub" else resolve_look(ap, c.height, c.scene == "round_hub")
    rng = np.random.default_rng([c.seed, _S_SCENE])
    # Draw everything unconditionally so a user-set field does not shift the others.
    off_r = rng.uniform(0.03, 0.08) * c.height
    off_a = rng.uniform(0, 2 * np.pi)
    wob_phase = rng.uniform(0, 2 * np.pi)
    par_a = rng.uniform(0, 2 * np.pi)
    angle0 = rng.uniform(0, 2 * np.pi)
    grad_a = rng.uniform(0, 2 * np.pi)
    if c.center is None:
        center = ((c.width - 1) / 2.0 + off_r * np.cos(off_a), (c.height - 1) / 2.0 + off_r * np.sin(off_a))
    else:
        center = (float(c.center[0]), float(c.center[1]))
    margin = 1.05 * look.hub_1080 * k + (c.wobble_px or 2.0 * k) + 4
    if not (margin <= center[0] <= c.width - 1 - margin and margin <= center[1] <= c.height - 1 - margin):
        raise InputError(f"center {center[0]:.1f},{center[1]:.1f} leaves the hub outside the {c.width}x{c.height} frame")
    profile = make_profile(
        c.profile, c.seconds, c.max_rev_per_s, c.direction, seed=c.seed,
        angle0_rad=angle0 if c.angle0_rad is None else c.angle0_rad, **c.profile_kw,
    )
    if c.scene == "static":
        profile = _still_profile(c.seconds, c.direction, profile.angle0_rad)
    wobble = 2.0 * k if c.wobble_px is None else c.wobble_px
    parallax = 0.5 * k if c.parallax_px is None else c.parallax_px

    gain_terms: tuple = ()
    gradient = (0.0, 0.0)
    rng_l = np.random.default_rng([c.seed, _S_LIGHT])
    if c.illumination is not None:
        il = c.illumination
        w = rng_l.uniform(0.3, 1.0, 3)
        amps = il.drift * w / w.sum()
        freqs = rng_l.uniform(0.02, il.drift_max_hz, 3)
        phases = rng_l.uniform(0, 2 * np.pi, 3)
        gain_terms = tuple((float(a), float(f), float(p)) for a, f, p in zip(amps, freqs, phases))
        gradient = (il.gradient * np.cos(grad_a), il.gradient * np.sin(grad_a))
    if ap is not None and (ap.gradient is not None or ap.gradient_deg is not None):
        g = ap.gradient if ap.gradient is not None else (0.0 if c.illumination is None else c.illumination.gradient)
        a = grad_a if ap.gradient_deg is None else np.radians(ap.gradient_deg)
        gradient = (g * np.cos(a), -g * np.sin(a))  # towards gradient_deg, counter-clockwise with y up

    spot_xy, spot_r, spot_s = None, 1.0, 0.0
    r_in = look.r_inner_1080 * k
    highlight = c.highlight
    if ap is not None and ap.highlight_strength is not None:
        highlight = HighlightConfig(dx=ap.highlight_dx, dy=ap.highlight_dy, radius=ap.highlight_radius,
                                    strength=ap.highlight_strength)
    if highlight is not None and highlight.strength > 0:
        h = highlight
        spot_xy, spot_r, spot_s = (h.dx * r_in, h.dy * r_in), h.radius * r_in, h.strength

    episodes: tuple = ()
    if c.autofocus is not None:
        af = c.autofocus
        n = int(round(af.per_10s * c.seconds / 10.0))
        rng_a = np.random.default_rng([c.seed, _S_AF])
        eps = []
        for i in range(n):
            dur = rng_a.uniform(af.min_s, af.max_s)
            # one episode per equal slot keeps them apart
            slot0, slot1 = i * c.seconds / n, (i + 1) * c.seconds / n
            t0 = rng_a.uniform(slot0, max(slot0, slot1 - dur))
            sigma = rng_a.uniform(0.4, 1.0) * af.max_sigma_px * k
            scale = rng_a.uniform(-1.0, 1.0) * af.max_scale
            eps.append((float(t0), float(dur), float(sigma), float(scale)))
        episodes = tuple(eps)

    return SceneParams(
        width=c.width, height=c.height, profile=profile, center_xy=center,
        readout_s=0.6 / c.fps if c.readout_s is None else c.readout_s,
        exposure_s=effective_exposure_s(c), wobble_px=wobble, wobble_phase_rad=wob_phase,
        inner_wobble_ratio=c.inner_wobble_ratio,
        parallax_xy=(parallax * np.cos(par_a), parallax * np.sin(par_a)),
        logo_contrast=c.logo_contrast if ap is None or ap.logo_contrast is None else 1.0,
        gain_terms=gain_terms, gradient_xy=gradient,
        spot_xy=spot_xy, spot_radius_px=spot_r, spot_strength=spot_s, af_episodes=episodes,
        look=look, defocus_px=0.0 if ap is None else ap.defocus_px * k,
    )


def frame_times(config: SynthConfig, time_base) -> tuple[np.ndarray, np.ndarray]:
    """Kept nominal frame indices and their presentation timestamps.

    Returns
    -------
    nominal : ndarray of int, shape (n,)
        Index of each written frame in the nominal (constant-rate) sequence.
    pts : ndarray of int, shape (n,)
        Timestamps in ``time_base`` ticks, strictly increasing.
    """
    c = config
    n = max(1, int(round(c.seconds * c.fps)))
    rng = np.random.default_rng([c.seed, _S_VFR])
    jitter = rng.uniform(-0.5, 0.5, n) * c.vfr_jitter
    jitter[0] = max(jitter[0], 0.0)  # the first timestamp stays >= 0
    t = (np.arange(n) + jitter) / c.fps
    keep = np.ones(n, bool)
    n_drop = int(round(c.drop_fraction * n))
    if n_drop:
        keep[1 + rng.choice(n - 1, size=min(n_drop, n - 1), replace=False)] = False
    nominal = np.flatnonzero(keep)
    pts = np.round(t[nominal] / float(time_base)).astype(np.int64)
    if len(pts) > 1 and np.any(np.diff(pts) <= 0):
        raise InputError(f"time base {time_base} too coarse for {c.fps} fps with jitter {c.vfr_jitter}")
    return nominal, pts


@dataclass
class SynthTruth:
    """Per-frame ground truth of a synthetic video (one row per written frame).

    Attributes
    ----------
    frame : ndarray of int, shape (n,)
        Index of the frame in the file.
    t_s : ndarray, shape (n,)
        Presentation timestamp = exposure centre of row 0, s.
    angle_rad : ndarray, shape (n,)
        Unwrapped truth angle, rad.
    rev_per_s : ndarray, shape (n,)
        Signed speed, rev/s.
    outer_x, outer_y, inner_x, inner_y : ndarray, shape (n,)
        Outer / inner hexagon centres, full-frame px.
    scene : str
        What was filmed (see the module docstring); "fan" for files without a sidecar.
    nut_radius_px, head_radius_px : float or None
        Nut and screw-head circumradii, px (None where nothing is drawn, or no sidecar).
    hub_radius_px : float or None
        Hub radius, px.
    roi_side_px : int or None
        The tracker's default ROI side at the video's height, px.
    info : dict or None
        The whole sidecar (resolved appearance, config, effective exposure, ...).
    """

    frame: np.ndarray
    t_s: np.ndarray
    angle_rad: np.ndarray
    rev_per_s: np.ndarray
    outer_x: np.ndarray
    outer_y: np.ndarray
    inner_x: np.ndarray
    inner_y: np.ndarray
    config: SynthConfig | None = field(default=None, repr=False)
    path: str | None = None
    scene: str = "fan"
    nut_radius_px: float | None = None
    head_radius_px: float | None = None
    hub_radius_px: float | None = None
    roi_side_px: int | None = None
    info: dict | None = field(default=None, repr=False)

    def _set_info(self, info: dict) -> None:
        self.info = info
        self.scene = info.get("scene", "fan")
        for name in ("nut_radius_px", "head_radius_px", "hub_radius_px", "roi_side_px"):
            setattr(self, name, info.get(name))

    def write_csv(self, csv_path: str | Path) -> None:
        """Write the columns of :data:`TRUTH_COLUMNS` to ``csv_path``."""
        with open(csv_path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TRUTH_COLUMNS)
            for i in range(len(self.frame)):
                w.writerow([
                    int(self.frame[i]), f"{self.t_s[i]:.9f}", f"{self.angle_rad[i]:.12f}",
                    f"{self.rev_per_s[i]:.9f}", f"{self.outer_x[i]:.6f}", f"{self.outer_y[i]:.6f}",
                    f"{self.inner_x[i]:.6f}", f"{self.inner_y[i]:.6f}",
                ])


def read_truth(csv_path: str | Path) -> SynthTruth:
    """Read a ``.truth.csv`` written by :func:`render_video`."""
    try:
        with open(csv_path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"cannot read truth file {csv_path}: {exc.strerror}") from None
    if not rows or tuple(rows[0]) != TRUTH_COLUMNS:
        raise InputError(f"{csv_path} is not a synth truth file (expected columns {','.join(TRUTH_COLUMNS)})")
    try:
        data = np.array(rows[1:], dtype=np.float64).reshape(-1, len(TRUTH_COLUMNS))
    except ValueError:
        raise InputError(f"{csv_path} has malformed rows") from None
    cols = {name: data[:, j] for j, name in enumerate(TRUTH_COLUMNS)}
    cols["frame"] = cols["frame"].astype(np.int64)
    truth = SynthTruth(**cols, path=str(csv_path))
    side = str(csv_path).removesuffix(".truth.csv") + SIDECAR_SUFFIX
    if str(csv_path).endswith(".truth.csv") and os.path.exists(side):
        try:
            with open(side) as fh:
                info = json.load(fh)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read appearance sidecar {side}: {exc}") from None
        if not isinstance(info, dict):
            raise InputError(f"{side} is not an appearance sidecar (expected a JSON object)")
        truth._set_info(info)
    return truth


SIDECAR_SUFFIX = ".appearance.json"


def sidecar(config: SynthConfig, codec: str | None = None) -> dict:
    """What ``OUT.appearance.json`` holds for a config (JSON-ready).

    Keys: ``scene``, ``appearance`` (resolved, ``None`` for the original look),
    ``width``, ``height``, ``roi_side_px``, ``nut_radius_px``, ``head_radius_px``,
    ``hub_radius_px`` (px, before autofocus zoom; ``None`` where not drawn),
    ``cap_radius_px`` (round_hub), ``exposure_s``, ``noise_sigma``, ``codec``,
    ``quality``, ``truth`` (what the truth rows mean), ``config`` (the whole config).
    """
    c = config
    rad = radii_px(c.appearance, c.height)
    drawn = c.scene in ("fan", "static")
    truth_note = {
        "fan": "angle of the inner-hexagon vertex next to the 8.8 logo",
        "static": "nothing turns: speed 0, constant angle",
        "round_hub": "the fan's true rotation; no hexagon, screw head or logo is drawn",
        "noise": "random pixels: angle, speed and centres are NaN",
        "black": "black frames with sensor noise: angle, speed and centres are NaN",
    }[c.scene]
    return {
        "version": 1,
        "scene": c.scene,
        "look": "ours" if c.appearance is None else "appearance",
        "appearance": None if c.appearance is None else c.appearance.model_dump(mode="json"),
        "width": c.width,
        "height": c.height,
        "roi_side_px": rad["roi_side_px"],
        "nut_radius_px": rad["nut_radius_px"] if drawn else None,
        "head_radius_px": rad["head_radius_px"] if drawn else None,
        "hub_radius_px": rad["hub_radius_px"] if c.scene not in ("noise", "black") else None,
        "cap_radius_px": rad["nut_radius_px"] if c.scene == "round_hub" else None,
        "exposure_s": effective_exposure_s(c),
        "noise_sigma": effective_noise_sigma(c),
        "codec": codec,
        "quality": None if codec is None else effective_quality(c, codec),
        "truth": truth_note,
        "config": c.model_dump(mode="json"),
    }


# --- rendering ----------------------------------------------------------------

class _Noise:
    """Sensor noise from a seeded bank, re-positioned and flipped per frame.

    Drawing 2 M fresh normals per 1080p frame costs more than the rest of the
    frame; a shifted/flipped window of one bank is statistically the same for
    a tracker looking at any one region.
    """

    def __init__(self, config: SynthConfig):
        self.sigma = effective_noise_sigma(config)
        self.seed = config.seed
        self.h, self.w = config.height, config.width
        if self.sigma > 0:
            rng = np.random.default_rng([config.seed, _S_NOISE])
            bank = rng.standard_normal((self.h + _NOISE_PAD, self.w + _NOISE_PAD), dtype=np.float32)
            self.bank = np.round(bank * self.sigma).astype(np.int16)

    def _window(self, rng, h, w, shift=0):
        oy, ox = rng.integers(0, _NOISE_PAD, 2)
        win = self.bank[oy:oy + h, ox:ox + w]
        fy, fx = rng.integers(0, 2, 2)
        win = win[::-1] if fy else win
        win = win[:, ::-1] if fx else win
        return win >> shift if shift else win

    def apply(self, i420: np.ndarray, frame_index: int) -> None:
        """Add noise in place: luma at sigma, chroma at sigma/2."""
        if self.sigma <= 0:
            return
        rng = np.random.default_rng([self.seed, _S_NOISE_FRAME, int(frame_index)])
        h, w = self.h, self.w
        y = i420[:h]
        tmp = y.astype(np.int16)
        tmp += self._window(rng, h, w)
        np.clip(tmp, 0, 255, out=tmp)
        y[...] = tmp
        # U and V planes: h/2 x w/2 each, stored as h/4 rows of width w
        uv = i420[h:].reshape(h, w // 2)
        tmp = uv.astype(np.int16)
        tmp += self._window(rng, h, w // 2, shift=1)
        np.clip(tmp, 0, 255, out=tmp)
        uv[...] = tmp


def _resolve_codec(path: str | Path, config: SynthConfig) -> str:
    default = codec_for_path(path)  # also validates the extension
    return config.codec or default


def _blank_i420(config: SynthConfig, nominal: int) -> np.ndarray:
    """A frame of the "noise" (fresh uniform pixels) or "black" scene, before sensor noise."""
    h, w = config.height, config.width
    if config.scene == "noise":
        rng = np.random.default_rng([config.seed, _S_PIXELS, int(nominal)])
        return rng.integers(0, 256, size=(h * 3 // 2, w), dtype=np.uint8)
    i420 = np.full((h * 3 // 2, w), 128, np.uint8)
    i420[:h] = _BLACK_Y
    return i420


_NO_TRUTH = (float("nan"), float("nan"), np.full(2, np.nan), np.full(2, np.nan))


def iter_frames(config: SynthConfig, time_base=None) -> Iterator[tuple[int, int, float, np.ndarray, tuple]]:
    """Yield the frames handed to the encoder, one at a time.

    Parameters
    ----------
    config : SynthConfig
    time_base : Fraction, optional
        Timestamp unit; default 1/90000 s.

    Yields
    ------
    nominal : int
        Index in the constant-rate sequence (before dropping).
    pts : int
        Timestamp, ``time_base`` ticks.
    t_s : float
        Timestamp, s.
    i420 : ndarray, shape (height*3/2, width), uint8
        The frame with sensor noise, yuv420p planes.
    truth : tuple
        ``(angle_rad, rev_per_s, outer_xy, inner_xy)`` at ``t_s`` (NaN for the
        "noise" and "black" scenes).
    """
    from fractions import Fraction

    tb = Fraction(1, 90000) if time_base is None else time_base
    params = scene_params(config)
    blank = config.scene in ("noise", "black")
    renderer = None if blank else FrameRenderer(params)
    noise = _Noise(config)
    shake = camera_shake(config)
    nominal, pts = frame_times(config, tb)
    for nom, p in zip(nominal, pts):
        t_s = float(p * tb)
        if blank:
            i420 = _blank_i420(config, int(nom))
            if config.scene == "black":
                noise.apply(i420, int(nom))
            yield int(nom), int(p), t_s, i420, _NO_TRUTH
            continue
        rgb = renderer.render(t_s)
        truth = renderer.truth(t_s)
        if config.shake_px > 0:
            rgb, shift = _shaken(rgb, shake, t_s)
            truth = (truth[0], truth[1], truth[2] + shift, truth[3] + shift)
        i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
        noise.apply(i420, int(nom))
        yield int(nom), int(p), t_s, i420, truth


def camera_shake(config: SynthConfig):
    """The hand-held camera's image shift at time t, ``shake(t_s) -> (dx, dy)`` px (seeded by ``config.seed``).

    Six sinusoids per axis between 0.3 and 6 Hz (sway to tremor), amplitudes
    falling as 1/f, scaled so the shift's RMS radius is ``config.shake_px``.
    """
    rng = np.random.default_rng([int(config.seed), 0x5AA4E])
    f = np.exp(rng.uniform(np.log(0.3), np.log(6.0), (2, 6)))
    ph = rng.uniform(0.0, 2.0 * np.pi, (2, 6))
    amp = 1.0 / f
    # RMS radius of sum a_i sin(...) over both axes: sqrt(sum a^2 / 2)
    amp *= float(config.shake_px) / max(np.sqrt(np.sum(amp**2) / 2.0), 1e-12)

    def shake(t_s: float) -> tuple[float, float]:
        d = np.sum(amp * np.sin(2.0 * np.pi * f * float(t_s) + ph), axis=1)
        return float(d[0]), float(d[1])

    return shake


def _shaken(rgb: np.ndarray, shake, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame moved by the camera shake at ``t_s``, and the shift (px)."""
    dx, dy = shake(t_s)
    out = cv2.warpAffine(rgb, np.float32([[1, 0, dx], [0, 1, dy]]), (rgb.shape[1], rgb.shape[0]),
                         flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out, np.array([dx, dy])


def render_frame(config: SynthConfig, t_s: float = 0.0, frame_index: int = 0) -> np.ndarray:
    """One frame exactly as it would be handed to the encoder, as RGB.

    Parameters
    ----------
    config : SynthConfig
    t_s : float
        Exposure centre of row 0, s.
    frame_index : int
        Seeds the frame's noise (and the "noise" scene's pixels).

    Returns
    -------
    ndarray, shape (height, width, 3), uint8
    """
    params = scene_params(config)
    if config.scene in ("noise", "black"):
        i420 = _blank_i420(config, frame_index)
        if config.scene == "noise":
            return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)
    else:
        rgb = FrameRenderer(params).render(float(t_s))
        if config.shake_px > 0:
            rgb, _ = _shaken(rgb, camera_shake(config), float(t_s))
        i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
    _Noise(config).apply(i420, frame_index)
    return cv2.cvtColor(i420, cv2.COLOR_YUV2RGB_I420)


def render_video(path: str | Path, config: SynthConfig | None = None,
                 frame_hook: Callable[[int, np.ndarray], None] | None = None) -> SynthTruth:
    """Render a synthetic video, its truth file ``path + ".truth.csv"`` and ``path + ".appearance.json"``.

    Frames are streamed to the encoder one at a time.  The sidecar (see
    :func:`sidecar`) holds the scene, the resolved appearance and the radii.

    Parameters
    ----------
    path : str or Path
        Output video; the extension picks the container (.mp4, .mov, .mkv, .avi).
    config : SynthConfig, optional
        Default: ``preset("phone")``.
    frame_hook : callable, optional
        ``frame_hook(i, i420)`` is called on each frame before it is encoded, with the frame's
        number and its I420 planes (uint8, ``(height * 3 // 2, width)``, luma rows first), which
        it may change in place: something the scene does not draw (an occluder in front of the
        rotor, say). The truth is the scene's, whatever the hook draws.

    Returns
    -------
    SynthTruth
        One row per written frame.
    """
    config = preset("phone") if config is None else config
    path = str(path)
    codec = _resolve_codec(path, config)
    vfr = config.vfr_jitter > 0 or config.drop_fraction > 0
    tb = time_base_for(path, codec, config.fps, vfr)
    params = scene_params(config)  # validate before creating the file
    del params
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise InputError(f"output directory {parent} does not exist")
    rows = []
    try:
        with VideoWriter(path, codec, config.width, config.height, config.fps, tb,
                         quality=effective_quality(config, codec), speed_preset=config.speed_preset,
                         threads=config.threads) as writer:
            for i, (_, pts, t_s, i420, (a, rev, o, inn)) in enumerate(iter_frames(config, tb)):
                if frame_hook is not None:
                    frame_hook(i, i420)
                writer.write(i420, pts)
                rows.append((i, t_s, a, rev, o[0], o[1], inn[0], inn[1]))
    except BaseException:
        if os.path.exists(path):
            os.remove(path)
        raise
    arr = np.array(rows, dtype=np.float64)
    truth = SynthTruth(
        frame=arr[:, 0].astype(np.int64), t_s=arr[:, 1], angle_rad=arr[:, 2], rev_per_s=arr[:, 3],
        outer_x=arr[:, 4], outer_y=arr[:, 5], inner_x=arr[:, 6], inner_y=arr[:, 7],
        config=config, path=path,
    )
    truth.write_csv(path + ".truth.csv")
    info = sidecar(config, codec)
    with open(path + SIDECAR_SUFFIX, "w") as fh:
        json.dump(info, fh, indent=1)
        fh.write("\n")
    truth._set_info(info)
    return truth
