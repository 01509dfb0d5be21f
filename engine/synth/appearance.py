"""Appearance family of the synthetic fan: seeded looks of hub, nut, screw head and logos.

The renderer's original look (dark hub, bright nut, dark gap ring, bright
screw head with strong "8.8"/"JD" logos) is ``SynthConfig.appearance = None``.
An :class:`Appearance` replaces it by independently chosen factors (luminances
in any order, groove, rims, chamfers, washer, logo style, blades, light,
exposure blur, defocus, noise, codec quality, nut and head size), so that a
tracker can be tuned and judged on footage it was not designed around.

For rotors without a screw (scene ``round_hub``, the polar method) it also
sets the blade count and two optional once-per-revolution marks, neither
drawn unless asked for (``None``) and never drawn by :func:`random_appearance`:
a round paint mark on the hub cap (``hub_mark_lum``, in the direction of the
truth angle) and a strip of reflective tape across one blade (``tape_lum``).

Luminances are linear grey, 0 black .. 1 white, before the light gain; sizes
are relative (to the default ROI side, the nut or the head circumradius) so
that a look means the same at every resolution.

The truth convention does not change: the angle is the direction of the
inner-hexagon vertex next to the "8.8" logo (see :mod:`engine.synth.video`).

Public API: :class:`Appearance`, :func:`random_appearance`,
:func:`appearance_preset`, :func:`appearance_config`, :data:`APPEARANCE_PRESETS`,
:data:`RANDOM_RANGES`, :func:`roi_side_px`, :func:`resolve_look`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from engine.errors import InputError
from engine.synth.scene import HUB_1080, LOGO_DEPTH, LOGO_STYLES, R_INNER_1080, R_OUTER_1080, Look

__all__ = [
    "Appearance", "random_appearance", "appearance_preset", "appearance_config", "APPEARANCE_PRESETS",
    "RANDOM_RANGES", "roi_side_px", "resolve_look", "rgb_of",
]

# engine.tacho.roi.DEFAULT_SIZE_AT_1080 (the paper's crop); copied, not imported:
# importing engine.tacho pulls the tracker's heavy modules into every renderer.
_ROI_SIZE_AT_1080 = 191

_HEX_APOTHEM = 0.8660254037844386  # apothem / circumradius of a regular hexagon


def roi_side_px(height: int) -> int:
    """Default ROI side at a frame height, px (the formula of ``engine.tacho.roi.default_size``)."""
    s = int(round(_ROI_SIZE_AT_1080 * height / 1080.0))
    return max(49, s | 1)


def rgb_of(lum: float, tint: tuple[float, float, float]) -> tuple[float, float, float]:
    """RGB colour of BT.601 luminance ``lum`` (0..1) and hue ``tint`` (any scale)."""
    t = np.asarray(tint, np.float64)
    y = 0.299 * t[0] + 0.587 * t[1] + 0.114 * t[2]
    return tuple(float(v) for v in lum * t / y)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


_L = dict(ge=0.0, le=1.0)


class Appearance(_Model):
    """One look of the scene; the defaults approximate the original look ("ours").

    Fields that are ``None`` take the matching :class:`~engine.synth.video.SynthConfig`
    value (``blur_deg`` -> ``exposure_s``, ``noise_sigma``, ``crf`` -> ``quality``,
    ``logo_contrast`` -> 0.6 * ``logo_contrast``, ``highlight_*`` -> ``highlight``,
    ``gradient`` -> ``illumination.gradient``, ``gradient_deg`` -> seeded direction),
    so that a command-line flag can still override a look.
    """

    # --- luminances (linear grey 0..1) ---
    hub_lum: float = Field(0.15, **_L, description="hub (the disc the nut sits on)")
    nut_lum: float = Field(0.62, **_L, description="nut face (outer hexagon)")
    head_lum: float = Field(0.82, **_L, description="screw-head face (inner hexagon)")
    gap_lum: float = Field(0.07, **_L, description="shadow ring between nut and head")
    background_lum: float = Field(0.41, **_L, description="wall behind the fan")
    blade_lum: float = Field(0.24, **_L, description="fan blades")
    background_tint: tuple[float, float, float] = Field((0.40, 0.42, 0.41), description="wall hue (RGB, any scale)")
    blade_tint: tuple[float, float, float] = Field((0.20, 0.24, 0.31), description="blade hue (RGB, any scale)")

    # --- geometry ---
    nut_radius_roi: float = Field(0.41, ge=0.1, le=0.5, description="nut circumradius / default ROI side")
    head_ratio: float = Field(0.64, ge=0.4, le=0.82, description="head / nut circumradius")
    hub_ratio: float = Field(1.5, ge=1.15, le=2.5, description="hub radius / nut circumradius")
    gap_width: float = Field(0.07, ge=0.0, le=0.2, description="gap ring width / head circumradius")
    nut_corner_frac: float = Field(0.93, ge=0.8, le=1.0, description="nut corners (conical chamfer) start at this / R")
    nut_corner_delta: float = Field(-0.12, ge=-0.5, le=0.5, description="relative brightness change of the nut corners")
    head_corner_frac: float = Field(0.92, ge=0.8, le=1.0, description="head corners start at this / R'")
    head_corner_delta: float = Field(-0.10, ge=-0.5, le=0.5, description="relative brightness change of the head corners")
    chamfer_width: float = Field(0.0, ge=0.0, le=0.2, description="band along the nut's edges / R (0 = none)")
    chamfer_delta: float = Field(0.0, ge=-0.8, le=0.8, description="relative brightness change of that band")
    groove_radius: float | None = Field(None, ge=1.0, le=2.0,
        description="outer radius of a dark circular groove around the head / R' (None = none)")
    groove_lum: float = Field(0.08, **_L, description="groove")
    rim_width: float = Field(0.0, ge=0.0, le=0.15, description="dark rim inside the head's edges / R' (0 = none)")
    rim_delta: float = Field(-0.4, ge=-0.9, le=0.5, description="relative brightness change of the rim")
    washer_ratio: float | None = Field(None, ge=1.02, le=1.6, description="washer radius / nut circumradius (None = none)")
    washer_lum: float = Field(0.5, **_L, description="washer")

    # --- logos ---
    logo_style: Literal["printed", "embossed", "outlined", "thin"] = Field(
        "printed", description="printed dark strokes, embossed light/dark pair, outlined strokes, thin plain font")
    logo_contrast: float | None = Field(None, ge=0.0, le=0.9,
        description="fraction of the face brightness a stroke removes (adds, embossed)")
    logo_height: float = Field(0.26, ge=0.1, le=0.4, description="height of an '8' / head circumradius")
    logo_stroke: float = Field(1.0, ge=0.3, le=2.0,
        description="stroke width / the style's usual (outlined 1.8, thin 0.6 x the original)")
    maker_mark: bool = Field(True, description="'JD' opposite '8.8'")
    emboss_deg: float = Field(135.0, ge=0.0, le=360.0,
        description="direction of the light for embossed logos, deg (ccw, 0 = +x)")

    # --- light ---
    highlight_strength: float | None = Field(None, ge=0.0, le=2.0,
        description="specular spot fixed on screen, peak added brightness (None = SynthConfig.highlight, 0 = none)")
    highlight_dx: float = Field(0.5, ge=-20.0, le=20.0, description="spot x offset from the screw centre / R' (x right)")
    highlight_dy: float = Field(-0.3, ge=-20.0, le=20.0, description="spot y offset / R' (y down)")
    highlight_radius: float = Field(0.6, gt=0.0, le=20.0, description="spot Gaussian sigma / R'")
    gradient: float | None = Field(None, ge=0.0, le=0.8,
        description="light gain change per frame height (None = SynthConfig.illumination)")
    gradient_deg: float | None = Field(None, ge=0.0, le=360.0,
        description="direction the light increases to, deg (None = seeded)")

    # --- blades ---
    n_blades: int = Field(10, ge=2, le=48)
    blade_texture: float = Field(0.0, ge=0.0, le=0.5, description="radial streaks on the blades, relative amplitude")
    blade_streaks: int = Field(6, ge=1, le=16, description="streaks per blade")
    blade_phase_deg: float = Field(0.0, ge=0.0, le=360.0, description="streak phase, deg")
    blade_shade: float = Field(0.0, ge=-0.8, le=0.8, description="brightness ramp across a blade, relative peak-peak")
    blade_radial: float = Field(0.0, ge=-0.8, le=0.8, description="brightness ramp root -> tip, relative peak-peak")

    # --- once-per-revolution marks (what the polar method can tell blade aliases apart by) ---
    hub_mark_lum: float | None = Field(None, **_L,
        description="a round paint mark on the hub cap (scene round_hub), in the truth angle's direction: its grey (None = none)")
    hub_mark_size: float = Field(0.2, ge=0.05, le=0.5, description="mark radius / cap radius")
    hub_mark_radius: float = Field(0.55, ge=0.0, le=0.9, description="mark centre's distance from the axis / cap radius")
    tape_lum: float | None = Field(None, **_L,
        description="a strip of reflective tape across one blade: its grey (None = none)")
    tape_at: float = Field(0.6, ge=0.05, le=0.95, description="strip centre along the blade, root 0 .. tip 1")
    tape_length: float = Field(0.15, ge=0.02, le=0.5, description="strip length along the blade, fraction of the blade")
    tape_width: float = Field(0.6, ge=0.1, le=1.0, description="strip width / blade width")

    # --- a fan guard: wires fixed in front of the rotor (what the rotor is seen through, not a pattern on it) ---
    guard_wires: int = Field(0, ge=0, le=180, description="radial wires of a guard in front of the rotor (0 = none)")
    guard_rings: int = Field(0, ge=0, le=40, description="its concentric rings, evenly from the hub to the shroud")
    guard_lum: float = Field(0.75, **_L, description="the wires' grey")
    guard_wire_px: float = Field(3.0, ge=0.5, le=12.0, description="wire width at 1080p, px")

    # --- camera ---
    blur_deg: float | None = Field(None, ge=0.0, le=60.0,
        description="exposure blur at the top speed, deg per frame (None = SynthConfig.exposure_s)")
    defocus_px: float = Field(0.0, ge=0.0, le=6.0, description="constant defocus Gaussian sigma at 1080p, px")
    noise_sigma: float | None = Field(None, ge=0.0, le=50.0,
        description="sensor noise sigma, grey levels (None = SynthConfig.noise_sigma)")
    crf: int | None = Field(None, ge=1, le=51, description="h264/hevc crf (None = SynthConfig.quality)")

    @model_validator(mode="after")
    def _fits(self) -> "Appearance":
        # the groove must stay inside the nut's flats, the washer under the hub's edge
        # (head_ratio <= 0.82 already keeps the head's corners inside the nut's flats)
        if self.groove_radius is not None and self.groove_radius * self.head_ratio > 0.97 * _HEX_APOTHEM:
            raise ValueError(f"groove_radius {self.groove_radius} * head_ratio {self.head_ratio} leaves the nut's flats")
        if self.washer_ratio is not None and self.washer_ratio > 0.97 * self.hub_ratio:
            raise ValueError(f"washer_ratio {self.washer_ratio} must stay inside the hub (hub_ratio {self.hub_ratio})")
        if self.hub_mark_lum is not None and self.hub_mark_radius + self.hub_mark_size > 0.95:
            raise ValueError(f"hub_mark_radius {self.hub_mark_radius} + hub_mark_size {self.hub_mark_size} leaves the cap")
        return self


# --- geometry in px and the renderer's Look ------------------------------------

def radii_px(appearance: Appearance | None, height: int) -> dict[str, float]:
    """Nut, head and hub radii of a look at a frame height, px (before autofocus zoom).

    Returns
    -------
    dict
        ``nut_radius_px`` and ``head_radius_px`` (circumradii), ``hub_radius_px``,
        ``roi_side_px`` (the tracker's default ROI side at that height).
    """
    k = height / 1080.0
    if appearance is None:
        r_o, r_i, hub = R_OUTER_1080 * k, R_INNER_1080 * k, HUB_1080 * k
    else:
        r_o = appearance.nut_radius_roi * roi_side_px(height)
        r_i, hub = appearance.head_ratio * r_o, appearance.hub_ratio * r_o
    return dict(nut_radius_px=float(r_o), head_radius_px=float(r_i), hub_radius_px=float(hub),
                roi_side_px=roi_side_px(height))


def resolve_look(appearance: Appearance | None, height: int, round_hub: bool = False) -> Look:
    """The renderer's :class:`~engine.synth.scene.Look` of an appearance at a frame height.

    ``None`` is the original look.  ``round_hub`` replaces nut, head and logos by
    a round cap of the nut's size and luminance.
    """
    if appearance is None:
        return Look(round_hub=True) if round_hub else Look()
    a = appearance
    k = height / 1080.0
    rad = radii_px(a, height)
    r_o, r_i = rad["nut_radius_px"] / k, rad["head_radius_px"] / k  # px at 1080p
    h8 = a.logo_height * r_i
    # offset of an embossed stroke's light copy: ~0.8 px at the original 13 px logo
    emb = max(0.6, 0.06 * h8) * (1.0 + 0.5 * (a.logo_stroke - 1.0))
    th = np.radians(a.emboss_deg)
    return Look(
        r_outer_1080=r_o, r_inner_1080=r_i, hub_1080=a.hub_ratio * r_o, gap_1080=a.gap_width * r_i,
        eight_height_1080=h8, n_blades=a.n_blades,
        wall_rgb=rgb_of(a.background_lum, a.background_tint), blade_rgb=rgb_of(a.blade_lum, a.blade_tint),
        hub_g=a.hub_lum, nut_g=a.nut_lum, gap_g=a.gap_lum, screw_g=a.head_lum,
        nut_corner_frac=a.nut_corner_frac, nut_corner_delta=a.nut_corner_delta,
        head_corner_frac=a.head_corner_frac, head_corner_delta=a.head_corner_delta,
        chamfer_1080=a.chamfer_width * r_o, chamfer_delta=a.chamfer_delta,
        groove_1080=0.0 if a.groove_radius is None else a.groove_radius * r_i, groove_g=a.groove_lum,
        rim_1080=a.rim_width * r_i, rim_delta=a.rim_delta,
        washer_1080=0.0 if a.washer_ratio is None else a.washer_ratio * r_o, washer_g=a.washer_lum,
        logo_style=a.logo_style,
        logo_depth=LOGO_DEPTH if a.logo_contrast is None else a.logo_contrast,
        logo_stroke=a.logo_stroke, maker_mark=a.maker_mark,
        emboss_xy=(float(emb * np.cos(th)), float(-emb * np.sin(th))),
        blade_texture=a.blade_texture, blade_streaks=a.blade_streaks,
        blade_phase_rad=float(np.radians(a.blade_phase_deg)), blade_shade=a.blade_shade,
        blade_radial=a.blade_radial, round_hub=round_hub, cap_1080=r_o, cap_g=a.nut_lum,
        mark_1080=0.0 if a.hub_mark_lum is None else a.hub_mark_size * r_o, mark_at_1080=a.hub_mark_radius * r_o,
        mark_g=0.0 if a.hub_mark_lum is None else a.hub_mark_lum,
        tape_length=0.0 if a.tape_lum is None else a.tape_length, tape_at=a.tape_at, tape_width=a.tape_width,
        tape_g=0.0 if a.tape_lum is None else a.tape_lum,
        guard_wires=a.guard_wires, guard_rings=a.guard_rings, guard_g=a.guard_lum, guard_w_1080=a.guard_wire_px,
    )


# --- the random family -------------------------------------------------------------

# Ranges random_appearance draws from (inclusive), per field.
RANDOM_RANGES: dict[str, tuple[float, float]] = {
    "hub_lum": (0.08, 0.70),
    "nut_lum": (0.08, 0.90),
    "head_lum": (0.20, 0.92),
    "background_lum": (0.08, 0.70),
    "blade_lum": (0.05, 0.80),
    "gap_lum": (0.01, 0.55),       # x min(nut, head): a shadow is darker than both
    "nut_radius_roi": (0.20, 0.40),
    "head_ratio": (0.55, 0.75),
    "hub_ratio": (1.30, 1.90),
    "gap_width": (0.02, 0.12),
    "nut_corner_frac": (0.86, 0.97),
    "nut_corner_delta": (-0.20, 0.15),
    "head_corner_frac": (0.86, 0.97),
    "head_corner_delta": (-0.20, 0.10),
    "chamfer_width": (0.03, 0.10),
    "chamfer_delta": (-0.45, 0.45),
    "groove_lum": (0.01, 0.50),    # x min(nut, head)
    "rim_width": (0.02, 0.07),
    "rim_delta": (-0.60, -0.15),
    "washer_ratio": (1.08, 1.30),
    "washer_lum": (0.10, 0.90),
    "logo_contrast": (0.10, 0.65),
    "logo_height": (0.18, 0.32),
    "logo_stroke": (0.60, 1.30),
    "emboss_deg": (0.0, 360.0),
    "highlight_strength": (0.0, 0.50),
    "highlight_dx": (-1.5, 1.5),
    "highlight_dy": (-1.5, 1.5),
    "highlight_radius": (0.25, 1.2),
    "gradient": (0.0, 0.60),
    "gradient_deg": (0.0, 360.0),
    "n_blades": (3, 12),
    "blade_texture": (0.0, 0.45),
    "blade_streaks": (2, 10),
    "blade_phase_deg": (0.0, 360.0),
    "blade_shade": (-0.6, 0.6),
    "blade_radial": (-0.5, 0.5),
    "blur_deg": (0.0, 40.0),
    "defocus_px": (0.0, 2.0),
    "noise_sigma": (0.5, 8.0),
    "crf": (18, 32),
}

# Probabilities of the optional parts and of the nut's relation to the hub.
_P_NUT_EQUAL, _P_NUT_SLIGHT = 0.2, 0.25   # nut == hub (edges only); nut a little brighter
_SLIGHT = (0.03, 0.10)                    # how much brighter, luminance
_P_CHAMFER, _P_GROOVE, _P_RIM, _P_WASHER, _P_MARK, _P_NO_SPOT = 0.5, 0.5, 0.5, 0.3, 0.75, 0.3


def random_appearance(seed: int) -> Appearance:
    """A look drawn from the family with ``numpy.random.default_rng(seed)``.

    Every factor is drawn independently (ranges in :data:`RANDOM_RANGES`), in a
    fixed order and unconditionally, so that an optional part being absent does
    not shift the other draws.  Two physical constraints are kept: the gap ring
    and groove are darker than the faces beside them, and a nut as bright as its
    hub always has a chamfer band (else nothing would mark it).

    Parameters
    ----------
    seed : int
        >= 0; the same seed gives the same appearance.

    Returns
    -------
    Appearance
    """
    if int(seed) < 0:
        raise InputError(f"appearance seed must be >= 0, got {seed}")
    rng = np.random.default_rng(int(seed))
    R = RANDOM_RANGES

    def u(name):
        return float(rng.uniform(*R[name]))

    def i(name):
        lo, hi = R[name]
        return int(rng.integers(lo, hi + 1))

    hub = u("hub_lum")
    nut_free = u("nut_lum")
    nut_mode = rng.uniform()
    slight = float(rng.uniform(*_SLIGHT))
    head = u("head_lum")
    bg, blade = u("background_lum"), u("blade_lum")
    bg_tint = tuple(float(x) for x in 1.0 + rng.uniform(-0.08, 0.08, 3))
    blade_tint = tuple(float(x) for x in 1.0 + rng.uniform(-0.15, 0.15, 3))
    gap_f = u("gap_lum")
    nut_r, head_ratio, hub_ratio, gap_w = u("nut_radius_roi"), u("head_ratio"), u("hub_ratio"), u("gap_width")
    nc_frac, nc_delta = u("nut_corner_frac"), u("nut_corner_delta")
    hc_frac, hc_delta = u("head_corner_frac"), u("head_corner_delta")
    has_chamfer = rng.uniform() < _P_CHAMFER
    ch_w, ch_d = u("chamfer_width"), u("chamfer_delta")
    has_groove = rng.uniform() < _P_GROOVE
    groove_pos = float(rng.uniform(0.15, 0.85))  # where between head and nut flats the groove ends
    groove_f = u("groove_lum")
    has_rim = rng.uniform() < _P_RIM
    rim_w, rim_d = u("rim_width"), u("rim_delta")
    has_washer = rng.uniform() < _P_WASHER
    washer_r, washer_l = min(u("washer_ratio"), 0.95 * hub_ratio), u("washer_lum")
    style = str(rng.choice(LOGO_STYLES))
    logo_c, logo_h, logo_s = u("logo_contrast"), u("logo_height"), u("logo_stroke")
    mark = bool(rng.uniform() < _P_MARK)
    emboss = u("emboss_deg")
    no_spot = rng.uniform() < _P_NO_SPOT
    spot_s, spot_dx, spot_dy, spot_r = u("highlight_strength"), u("highlight_dx"), u("highlight_dy"), u("highlight_radius")
    grad, grad_deg = u("gradient"), u("gradient_deg")
    n_blades, texture, streaks, phase = i("n_blades"), u("blade_texture"), i("blade_streaks"), u("blade_phase_deg")
    shade, radial = u("blade_shade"), u("blade_radial")
    blur, defocus, noise, crf = u("blur_deg"), u("defocus_px"), u("noise_sigma"), i("crf")

    if nut_mode < _P_NUT_EQUAL:
        nut = hub
    elif nut_mode < _P_NUT_EQUAL + _P_NUT_SLIGHT:
        nut = min(hub + slight, 1.0)
    else:
        nut = nut_free
    if nut == hub:
        # edges only: the chamfer band is the nut's only mark, make it visible
        has_chamfer = True
        ch_d = float(np.copysign(max(abs(ch_d), 0.2), ch_d))
    # the groove ends between the head's corners and the nut's flats
    r_flat = 0.95 * _HEX_APOTHEM / head_ratio  # nut flats / R'
    groove_r = 1.0 + groove_pos * max(r_flat - 1.0, 0.0)
    return Appearance(
        hub_lum=hub, nut_lum=nut, head_lum=head, gap_lum=gap_f * min(nut, head),
        background_lum=bg, blade_lum=blade, background_tint=bg_tint, blade_tint=blade_tint,
        nut_radius_roi=nut_r, head_ratio=head_ratio, hub_ratio=hub_ratio, gap_width=gap_w,
        nut_corner_frac=nc_frac, nut_corner_delta=nc_delta, head_corner_frac=hc_frac, head_corner_delta=hc_delta,
        chamfer_width=ch_w if has_chamfer else 0.0, chamfer_delta=ch_d if has_chamfer else 0.0,
        groove_radius=groove_r if has_groove else None, groove_lum=groove_f * min(nut, head),
        rim_width=rim_w if has_rim else 0.0, rim_delta=rim_d,
        washer_ratio=washer_r if has_washer else None, washer_lum=washer_l,
        logo_style=style, logo_contrast=logo_c, logo_height=logo_h, logo_stroke=logo_s, maker_mark=mark,
        emboss_deg=emboss,
        highlight_strength=0.0 if no_spot else spot_s, highlight_dx=spot_dx, highlight_dy=spot_dy,
        highlight_radius=spot_r, gradient=grad, gradient_deg=grad_deg,
        n_blades=n_blades, blade_texture=texture, blade_streaks=streaks, blade_phase_deg=phase,
        blade_shade=shade, blade_radial=radial,
        blur_deg=blur, defocus_px=defocus, noise_sigma=noise, crf=crf,
    )


# --- named looks --------------------------------------------------------------------

def _machined() -> Appearance:
    # The independent-render look: a mid-grey hub; the nut only a narrow band of
    # machined face, a little brighter than the hub, between its hexagonal
    # outline and a dark circular groove around the head; the head is the
    # brightest part with a thin dark rim; thin plain "8.8" and "JD"; textured
    # blades with a gradient.
    head_ratio = 0.62
    return Appearance(
        hub_lum=0.45, nut_lum=0.52, head_lum=0.86, gap_lum=0.10,
        background_lum=0.30, blade_lum=0.40, blade_tint=(0.30, 0.30, 0.32),
        nut_radius_roi=0.32, head_ratio=head_ratio, hub_ratio=1.6, gap_width=0.03,
        nut_corner_frac=0.95, nut_corner_delta=0.06, head_corner_frac=0.94, head_corner_delta=-0.05,
        groove_radius=0.72 / head_ratio, groove_lum=0.14,
        rim_width=0.045, rim_delta=-0.5,
        logo_style="thin", logo_contrast=0.40, logo_height=0.24, logo_stroke=1.0, maker_mark=True,
        n_blades=7, blade_texture=0.35, blade_streaks=7, blade_shade=0.4, blade_radial=0.5,
    )


_LOOKS = {
    "ours": lambda: None,
    "machined": _machined,
    # nut as bright as the hub: only a lighter chamfer band along its edges marks it
    "edges_only": lambda: Appearance(hub_lum=0.35, nut_lum=0.35, nut_corner_delta=0.0,
                                     chamfer_width=0.06, chamfer_delta=0.35),
    "low_contrast_logo": lambda: Appearance(logo_contrast=0.12),
    "embossed": lambda: Appearance(logo_style="embossed", logo_contrast=0.35, logo_stroke=1.3),
    "outlined": lambda: Appearance(logo_style="outlined", logo_contrast=0.5),
    # a specular spot fixed over the screw, partly over the passing logos
    "highlight_faint": lambda: Appearance(logo_contrast=0.45, highlight_strength=0.55, highlight_dx=0.45,
                                          highlight_dy=-0.2, highlight_radius=0.35),
    # 9 rev/s at 30 fps (108 deg per frame) with the exposure smearing the head across 30 deg
    "strobe": lambda: Appearance(blur_deg=30.0),
}

# SynthConfig fields a named look needs besides its appearance (flags still override them).
_LOOK_RUN: dict[str, dict] = {
    "strobe": dict(profile="constant", max_rev_per_s=9.0, fps=30.0),
}

APPEARANCE_PRESETS = tuple(_LOOKS)


def appearance_preset(name: str) -> Appearance | None:
    """Named look (one of :data:`APPEARANCE_PRESETS`); ``"ours"`` is ``None`` (the original look)."""
    if name not in _LOOKS:
        raise InputError(f"unknown appearance {name!r}; expected random or one of {', '.join(APPEARANCE_PRESETS)}")
    return _LOOKS[name]()


def appearance_config(name: str, seed: int = 0) -> dict:
    """SynthConfig fields of a named look or of ``"random"`` (drawn with ``seed``).

    Returns
    -------
    dict
        ``{"appearance": Appearance | None, ...}`` plus the run settings a
        look needs (``strobe``: constant 9 rev/s at 30 fps).
    """
    if name == "random":
        return {"appearance": random_appearance(seed)}
    return {"appearance": appearance_preset(name), **_LOOK_RUN.get(name, {})}
