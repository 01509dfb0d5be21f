"""Pydantic models of the video-tachometer contract.

These are the JSON shapes users get from the CLI (``ordertrack track``), the
HTTP API and the Python client alike; their field names are a contract.
Positions are full-frame pixel coordinates (x to the right, y down), angles in
radians, positive counter-clockwise as seen in the video.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TrackParams(_Model):
    """Parameters of one video tracking run (CLI flags, API query parameters)."""

    center_x: float | None = Field(None, description="ROI centre x in full-frame px; automatic when omitted")
    center_y: float | None = Field(None, description="ROI centre y in full-frame px; automatic when omitted")
    size: int | None = Field(
        None, ge=48, le=1024,
        description="ROI square side in px; default scales the paper's 191 px at 1080p with the frame height",
    )
    method: Literal["hex", "polar", "auto"] = Field(
        "auto", description="hex: the hexagonal screw head and its logo (the paper's method); polar: the rotation of "
                            "an annulus around the axis (any rotating part; blade symmetry stated); auto (default): hex "
                            "where a hexagonal screw head is seen in the first seconds, else polar (polar too where the "
                            "head's track comes out unusable, or confirms under a quarter of its samples, and polar confirms more); meta.method and "
                            "meta.method_reason say which")
    symmetry: int | None = Field(None, ge=1, le=360, description="polar: the pattern repeats this many times per "
                                                                  "turn (blades, spokes, teeth); default detected, up to 64")
    rpm_min: float | None = Field(None, description="polar: the speed lies in [rpm_min, rpm_max], rpm; both >= 0: a "
                                                    "range of |rpm| in either direction, else signed (ccw positive)")
    rpm_max: float | None = Field(None, description="polar: see rpm_min")
    stages: Literal[1, 2, 3] = Field(3, description="1: outer hexagon only, 2: + inner hexagon, 3: + logo")
    profile: Literal["fast", "paper"] = Field("fast", description="GA profile")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="seed of every stochastic step")
    readout_s: float = Field(0.0, ge=0.0, le=1.0, description="rolling-shutter readout time of one frame, s; 0: "
                                                                "unknown (half the frame period is taken, see "
                                                                "meta.readout_s_assumed); a global shutter: 1e-6")
    lowpass_order: int = Field(50, ge=2, le=500, description="FIR low-pass order (taps - 1)")
    lowpass_cutoff: float = Field(0.1, gt=0.0, lt=1.0, description="FIR cutoff as a fraction of fs/2")
    threshold: Literal["auto", "adaptive", "otsu", "sobel"] = Field(
        "auto", description="binarisation method; auto: chosen per video and stage by a calibration pass "
                            "(the paper's adaptive threshold unless another fits clearly better)")
    sensitivity: float = Field(0.7, ge=0.0, le=1.0, description="adaptive threshold sensitivity (MATLAB imbinarize)")
    polarity: Literal["bright", "dark"] = Field("bright", description="foreground polarity of the adaptive threshold")

    @model_validator(mode="after")
    def _center_pair(self) -> "TrackParams":
        if (self.center_x is None) != (self.center_y is None):
            raise ValueError("center_x and center_y must be given together")
        if (self.rpm_min is None) != (self.rpm_max is None):
            raise ValueError("rpm_min and rpm_max must be given together")
        if self.rpm_min is not None and not self.rpm_min < self.rpm_max:
            raise ValueError("rpm_min must be below rpm_max")
        return self


class Roi(_Model):
    center_x: float
    center_y: float
    size: int


class Hexagon(_Model):
    """A fitted hexagon: centre (px), circumradius (px), rotation (rad, mod 60 deg)."""

    x: float
    y: float
    r: float
    theta: float


class Logo(_Model):
    """A fitted "8.8" logo (Table 1 of the paper).

    ``axis`` is the inner-hexagon diagonal (0, 1, 2) it lies on, ``r`` its signed
    radial distance R'' from the inner centre along that diagonal (px), ``s``
    the size, ``w`` the width, ``wr`` the width ratio, ``dtheta`` the deviation
    from the diagonal (rad).
    """

    axis: int
    s: float
    w: float
    wr: float
    r: float
    dtheta: float


class Fitness(_Model):
    """Match quality of each stage in [0, 1] (1 = template and image agree)."""

    outer: float | None = None
    inner: float | None = None
    logo: float | None = None
    logo_margin: float | None = Field(
        None, description="logo score of the chosen end minus the best other end/diagonal (confidence)"
    )


class FrameResult(_Model):
    index: int
    t_s: float = Field(description="presentation time of the frame, s")
    angle_rad: float | None = Field(description="unwrapped, compensated shaft angle, rad (null where unknown)")
    raw_angle_rad: float | None = Field(None, description="angle of the logo-marked vertex as measured, mod 2 pi")
    t_angle_s: float | None = Field(None, description="time the angle refers to (rolling-shutter corrected), s")
    outer: Hexagon | None = None
    inner: Hexagon | None = None
    logo: Logo | None = None
    fitness: Fitness = Field(default_factory=Fitness)
    flags: list[str] = Field(default_factory=list, description="e.g. flip180, flip60, logo_lost, stage_failed")


class MethodSeries(_Model):
    rev_per_s: list[float | None]
    valid: list[bool] | None = None


class IasMethods(_Model):
    differencing: MethodSeries
    hilbert: MethodSeries
    correlation: MethodSeries | None = Field(
        None, description="the image's own rotation between frames (no hexagon model), followed along the track; "
                          "the cross-check of the other two")


class Ias(_Model):
    t_s: list[float]
    rev_per_s: list[float | None]
    rpm: list[float | None]
    valid: list[bool]
    methods: IasMethods
    recommended: str = Field("differencing", description="which method(s) the recommended estimate uses")


class Quality(_Model):
    """How far a track can be trusted (see :mod:`engine.tacho.quality`)."""

    verdict: Literal["good", "degraded", "unusable"] = Field(
        description="good: confirmed throughout; degraded: partly confirmed (see reasons); unusable: no valid speed")
    valid_fraction: float = Field(ge=0.0, le=1.0, description="fraction of the speed samples marked valid")
    reasons: list[str] = Field(default_factory=list, description="why it is not good, in plain words")


class TrackMeta(_Model):
    model_config = ConfigDict(extra="allow")

    n_frames: int
    fps_nominal: float
    width: int
    height: int
    roi: Roi
    stages: int
    profile: str
    seed: int
    elapsed_s: float
    video: str | None = None
    readout_s: float = 0.0
    readout_s_assumed: float | None = Field(
        None, description="where readout_s was not given: the readout time (s) taken for the rows' delay after "
                          "each frame's timestamp, half the frame period (the middle of what a rolling shutter can "
                          "take); samples that its uncertainty could move by more than 1 % are invalid")
    lowpass_order: int = 50
    lowpass_cutoff: float = 0.1
    n_flagged: int = 0
    engine_version: str = ""
    method: Literal["hex", "polar"] = Field("hex", description="tracking method used: hex = the hexagonal screw "
                                                             "head and its logo, polar = the rotation of an annulus")
    method_reason: str | None = Field(None, description="why this method (with method=auto)")
    angle_source: str | None = Field(None, description="hex: what measured the head's rotation mod 60 deg: "
                                                        "'hexagon fit', 'six-fold pattern' (the grey image's "
                                                        "six-fold harmonics) or both; the steadiest speed is kept")
    alias_moves: int | None = Field(None, description="hex (fast profile): stretches of the track moved to another "
                                                       "alias (60 deg per frame apart) because the rotor's "
                                                       "once-per-turn pattern (logo, marks, blades) adds up along "
                                                       "that one")
    ambiguity: dict | None = Field(None, description="polar: {symmetry, candidates_rpm, candidates_t_s} where the "
                                                      "blade alias could not be resolved (give rpm_min/rpm_max); "
                                                      "the candidates are the median speeds of the longest stretch "
                                                      "followed without a break, candidates_t_s = [start, end] s")
    quality: Quality | None = Field(None, description="verdict on the track; absent in results of older versions")


class TrackResult(_Model):
    meta: TrackMeta
    frames: list[FrameResult]
    ias: Ias


class VideoInfo(_Model):
    """What a decoder probe learns about a video file."""

    path: str
    n_frames: int
    fps_nominal: float
    width: int
    height: int
    duration_s: float
    codec: str
