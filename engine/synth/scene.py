"""Scene model and per-frame rasteriser of the synthetic fan video.

Coordinates are full-frame pixels, x to the right, y down, pixel centres at
integer coordinates (OpenCV convention).  Angles are counter-clockwise positive
as seen in the video (y up), so an image direction ``(dx, dy)`` has angle
``atan2(-dy, dx)``.

Two resolutions are used because only the screw region must be exact:

* the whole frame (wall, blades, hub, light) is rendered at 1/4 resolution and
  upscaled; blade motion blur there is the analytic time average of a periodic
  box pattern (no sub-samples needed);
* a box around the nut (~2.6 R_outer) is rendered per pixel with signed
  distances, a 1-px linear ramp for anti-aliasing, per-row times for the
  rolling shutter and time sub-samples over the exposure for motion blur.

Sizes are given at 1080p and scale with the frame height.  What the parts look
like (sizes, luminances, logo style, blades, ...) is a :class:`Look`; its
defaults are the original look, drawn by exactly the original operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from engine.synth.profiles import SpeedProfile

# --- geometry at 1080p, px -------------------------------------------------
R_OUTER_1080 = 78.0      # nut (outer hexagon) circumradius
R_INNER_1080 = 50.0      # screw head (inner hexagon) circumradius
HUB_1080 = 1.5 * R_OUTER_1080
GAP_1080 = 3.5           # shadow ring around the screw head
BLADE_TIP_FRAC_H = 0.42  # blade tip radius / frame height
SHROUD_FRAC_H = 0.445
N_BLADES = 10
LOGO_RADIAL = 0.55       # logo centre distance from the screw centre / R'
EIGHT_HEIGHT_1080 = 13.0  # height of one "8", px

# --- materials (linear grey 0..1, RGB tints) --------------------------------
WALL_RGB = np.array([0.40, 0.42, 0.41], np.float32)
BLADE_RGB = np.array([0.20, 0.24, 0.31], np.float32)
SHROUD_RGB = np.array([0.10, 0.10, 0.11], np.float32)
HUB_G = 0.15
NUT_G = 0.62
SHADOW_G = 0.07
SCREW_G = 0.82
METAL_TINT = np.array([1.0, 0.985, 0.95], np.float32)
LOGO_DEPTH = 0.6  # fraction of face brightness removed by a strong logo stroke

LOWRES = 4  # background downscale factor

LOGO_STYLES = ("printed", "embossed", "outlined", "thin")
# stroke width of each style / the original: hollow letters need wide strokes to show
# their outline, "thin" is a plain font's hairline
STYLE_STROKE = {"printed": 1.0, "embossed": 1.0, "outlined": 1.8, "thin": 0.6}


@dataclass(frozen=True)
class Look:
    """What the fan, hub, nut and screw look like; the defaults are the original look.

    Resolved from an :class:`engine.synth.appearance.Appearance` by
    ``engine.synth.video.scene_params``.  Sizes ``*_1080`` are px at 1080p and
    scale with the frame height; luminances ``*_g`` are linear grey 0..1 before
    the light gain; ``*_delta`` are relative brightness changes (+ lighter).

    Attributes
    ----------
    r_outer_1080, r_inner_1080 : float
        Nut (outer hexagon) and screw-head (inner hexagon) circumradii.
    hub_1080 : float
        Hub radius.
    gap_1080 : float
        Width of the dark (``gap_g``) ring around the screw head.
    eight_height_1080 : float
        Height of one "8" of the logo.
    logo_radial : float
        Logo centre distance from the screw centre / R'.
    n_blades : int
    wall_rgb, blade_rgb : tuple of float
        Background and blade colours.
    nut_corner_frac, nut_corner_delta : float
        The nut's corners beyond ``frac * R`` (its conical chamfer) change brightness by ``delta``.
    head_corner_frac, head_corner_delta : float
        The same for the screw head.
    chamfer_1080, chamfer_delta : float
        Band of that width along the inside of the nut's hexagon edges (0 = none).
    groove_1080, groove_g : float
        Outer radius of a dark circular groove around the screw head (0 = none), its grey.
    rim_1080, rim_delta : float
        Band of that width along the inside of the screw head's edges (0 = none).
    washer_1080, washer_g : float
        Radius of a washer disc under the nut (0 = none), its grey.
    logo_style : {"printed", "embossed", "outlined", "thin"}
    logo_depth : float
        Fraction of the face brightness a logo stroke removes (times ``SceneParams.logo_contrast``).
    logo_stroke : float
        Stroke width / the style's usual width (:data:`STYLE_STROKE` x the original).
    maker_mark : bool
        Draw "JD" opposite "8.8".
    emboss_xy : tuple of float
        Screen offset (px at 1080p, y down) from an embossed stroke's dark to its light copy.
    blade_texture, blade_streaks, blade_phase_rad : float, int, float
        Radial streaks on the blades: relative amplitude, streaks per blade, phase.
    blade_shade : float
        Brightness ramp across a blade, leading to trailing edge, relative peak-peak.
    blade_radial : float
        Brightness ramp along a blade, root to tip, relative peak-peak.
    round_hub : bool
        A round hub cap (radius ``cap_1080``, grey ``cap_g``) instead of nut, screw and logos.
    mark_1080, mark_at_1080, mark_g : float
        A round paint mark on the cap (``round_hub``): its radius (0 = none), its centre's
        distance from the axis (in the direction of the truth angle) and its grey.
    tape_length, tape_at, tape_width, tape_g : float
        A strip of reflective tape across one blade: its length along the blade (fraction of
        the blade, 0 = none), its centre (root 0 .. tip 1), its width (fraction of the
        blade's width) and its grey.
    """

    r_outer_1080: float = R_OUTER_1080
    r_inner_1080: float = R_INNER_1080
    hub_1080: float = HUB_1080
    gap_1080: float = GAP_1080
    eight_height_1080: float = EIGHT_HEIGHT_1080
    logo_radial: float = LOGO_RADIAL
    n_blades: int = N_BLADES
    wall_rgb: tuple[float, float, float] = (0.40, 0.42, 0.41)
    blade_rgb: tuple[float, float, float] = (0.20, 0.24, 0.31)
    hub_g: float = HUB_G
    nut_g: float = NUT_G
    gap_g: float = SHADOW_G
    screw_g: float = SCREW_G
    nut_corner_frac: float = 0.93
    nut_corner_delta: float = -0.12
    head_corner_frac: float = 0.92
    head_corner_delta: float = -0.10
    chamfer_1080: float = 0.0
    chamfer_delta: float = 0.0
    groove_1080: float = 0.0
    groove_g: float = 0.0
    rim_1080: float = 0.0
    rim_delta: float = 0.0
    washer_1080: float = 0.0
    washer_g: float = 0.0
    logo_style: str = "printed"
    logo_depth: float = LOGO_DEPTH
    logo_stroke: float = 1.0
    maker_mark: bool = True
    emboss_xy: tuple[float, float] = (0.0, 0.0)
    blade_texture: float = 0.0
    blade_streaks: int = 6
    blade_phase_rad: float = 0.0
    blade_shade: float = 0.0
    blade_radial: float = 0.0
    round_hub: bool = False
    cap_1080: float = R_OUTER_1080
    cap_g: float = NUT_G
    mark_1080: float = 0.0
    mark_at_1080: float = 0.0
    mark_g: float = 0.0
    tape_length: float = 0.0
    tape_at: float = 0.6
    tape_width: float = 0.5
    tape_g: float = 0.0
    guard_wires: int = 0
    guard_rings: int = 0
    guard_g: float = 0.75
    guard_w_1080: float = 3.0

    @property
    def extent_1080(self) -> float:
        """Largest radius drawn at full resolution (nut, washer or cap), px at 1080p."""
        return max(self.r_outer_1080, self.washer_1080, self.cap_1080 if self.round_hub else 0.0)


DEFAULT_LOOK = Look()


@dataclass(frozen=True)
class SceneParams:
    """Everything that fixes the rendered scene (derived from a SynthConfig).

    Attributes
    ----------
    width, height : int
        Frame size, px.
    profile : SpeedProfile
        Truth rotation.
    center_xy : tuple of float
        Rotation-axis image position (mean outer-hexagon centre), px.
    readout_s, exposure_s : float
        Rolling-shutter readout of a full frame and exposure time, s.
    wobble_px, wobble_phase_rad : float
        Radius (px) and phase of the once-per-rev circle of the outer centre.
    inner_wobble_ratio : float
        Inner-centre wobble radius / outer.
    parallax_xy : tuple of float
        Constant inner-centre offset, px.
    logo_contrast : float
        Logo stroke strength, 0..1.
    look : Look
        Materials and shapes; the default is the original look.
    defocus_px : float
        Constant Gaussian defocus sigma (added in quadrature to autofocus blur), px.
    """

    width: int
    height: int
    profile: SpeedProfile
    center_xy: tuple[float, float]
    readout_s: float
    exposure_s: float
    wobble_px: float
    wobble_phase_rad: float
    inner_wobble_ratio: float
    parallax_xy: tuple[float, float]
    logo_contrast: float
    # light: gain(t) = 1 + sum a_i sin(2 pi f_i t + p_i)
    gain_terms: tuple[tuple[float, float, float], ...] = ()
    gradient_xy: tuple[float, float] = (0.0, 0.0)   # relative gain per frame height
    spot_xy: tuple[float, float] | None = None      # highlight centre offset from the screw, px
    spot_radius_px: float = 1.0
    spot_strength: float = 0.0
    # autofocus episodes: (t_start_s, duration_s, peak_sigma_px, peak_scale)
    af_episodes: tuple[tuple[float, float, float, float], ...] = ()
    max_subsamples: int = 24
    look: Look = DEFAULT_LOOK
    defocus_px: float = 0.0

    @property
    def k(self) -> float:
        """Scale of the 1080p sizes."""
        return self.height / 1080.0


# --- time-dependent quantities --------------------------------------------

def gain_at(p: SceneParams, t_s: float) -> float:
    """Global illumination gain at ``t_s`` (s)."""
    g = 1.0
    for a, f_hz, ph in p.gain_terms:
        g += a * np.sin(2.0 * np.pi * f_hz * t_s + ph)
    return float(g)


def autofocus_at(p: SceneParams, t_s: float) -> tuple[float, float]:
    """Gaussian blur sigma (px) and zoom factor of the autofocus at ``t_s``."""
    sigma, zoom = 0.0, 1.0
    for t0, dur, s_max, z_max in p.af_episodes:
        if t0 <= t_s <= t0 + dur:
            env = np.sin(np.pi * (t_s - t0) / dur) ** 2
            sigma = max(sigma, s_max * env)
            zoom += z_max * env
    return float(sigma), float(zoom)


def _zoomed(p: SceneParams, xy: np.ndarray, zoom: float) -> np.ndarray:
    fc = np.array([(p.width - 1) / 2.0, (p.height - 1) / 2.0])
    return fc + zoom * (np.asarray(xy, np.float64) - fc)


def centers_at(p: SceneParams, angle_rad: np.ndarray, zoom: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner hexagon image centres for rotation angles.

    Parameters
    ----------
    angle_rad : ndarray, shape (n,)
    zoom : float
        Autofocus scale about the frame centre.

    Returns
    -------
    outer_xy, inner_xy : ndarray, shape (n, 2), px
    """
    a = np.asarray(angle_rad, np.float64) + p.wobble_phase_rad
    circ = np.stack([np.cos(a), -np.sin(a)], axis=-1)
    c0 = np.asarray(p.center_xy, np.float64)
    outer = c0 + p.wobble_px * circ
    inner = c0 + np.asarray(p.parallax_xy) + p.inner_wobble_ratio * p.wobble_px * circ
    return _zoomed(p, outer, zoom), _zoomed(p, inner, zoom)


def n_subsamples(p: SceneParams, t_s: float) -> int:
    """Exposure sub-samples so that the nut corners move <= ~2 px between them."""
    if p.exposure_s <= 0:
        return 1
    t = np.array([t_s, t_s + p.readout_s * 0.5, t_s + p.readout_s])
    rev = float(np.abs(p.profile.rev_per_s(t)).max()) * 1.05
    travel_px = 2.0 * np.pi * rev * p.exposure_s * p.look.r_outer_1080 * p.k
    return int(np.clip(np.ceil(travel_px / 2.0), 1, p.max_subsamples))


# --- signed distances (px, negative inside) ----------------------------------

def sd_hexagon(u: np.ndarray, v: np.ndarray, circumradius: float) -> np.ndarray:
    """Exact signed distance to a regular hexagon with a vertex on the +u axis."""
    r = circumradius * 0.8660254037844386  # apothem
    kx, ky, kz = -0.8660254037844386, 0.5, 0.5773502691896258
    px, py = np.abs(u), np.abs(v)  # flat edges at |v| = apothem, vertices at (+-R, 0)
    d = 2.0 * np.minimum(kx * px + ky * py, 0.0)
    px = px - d * kx
    py = py - d * ky
    px = px - np.clip(px, -kz * r, kz * r)
    py = py - r
    return np.sqrt(px * px + py * py) * np.sign(py)


def _sd_ring(x, y, cx, cy, r_mid, half_t):
    return np.abs(np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - r_mid) - half_t


def _sd_disc(x, y, cx, cy, r):
    return np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - r


def _sd_segment(x, y, ax, ay, bx, by, half_t):
    dx, dy = bx - ax, by - ay
    h = np.clip(((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    return np.sqrt((x - ax - h * dx) ** 2 + (y - ay - h * dy) ** 2) - half_t


def _sd_half_ring(x, y, cx, cy, r_mid, half_t, axis: str, sign: float):
    """Half of a ring: the side where ``sign * (coord - c) >= 0`` on ``axis``."""
    ring = _sd_ring(x, y, cx, cy, r_mid, half_t)
    if axis == "x":
        keep = sign * (x - cx) >= 0
        ends = np.minimum(_sd_disc(x, y, cx, cy + r_mid, half_t), _sd_disc(x, y, cx, cy - r_mid, half_t))
    else:
        keep = sign * (y - cy) >= 0
        ends = np.minimum(_sd_disc(x, y, cx + r_mid, cy, half_t), _sd_disc(x, y, cx - r_mid, cy, half_t))
    return np.where(keep, ring, ends)


def sd_logo_88(tx: np.ndarray, ty: np.ndarray, h8: float, stroke: float = 1.0, plain: bool = False) -> np.ndarray:
    """Signed distance to "8.8" in text coordinates (x right, y up, centred on the 8s).

    Each "8" is two stacked rings (outer radius ``ro``), the dot sits on the
    baseline between them (the paper's 5-circle logo model, Table 1).
    ``stroke`` scales the stroke width; ``plain`` draws the 8s of a plain
    font instead (upper loop smaller than the lower one).
    """
    ro = h8 / 3.9
    ht = 0.19 * ro * stroke
    w8 = 1.9 * ro
    d = _sd_disc(tx, ty, 0.0, -h8 / 2 + 0.42 * ro, 0.42 * ro * min(1.0, 0.4 + 0.6 * stroke))
    if plain:
        rb = h8 / 3.54  # lower loop; the upper is 0.82 of it, the two overlap by 0.1 rb
        loops = ((-h8 / 2 + rb, rb), (h8 / 2 - 0.82 * rb, 0.82 * rb))
    else:
        loops = ((-0.95 * ro, ro), (0.95 * ro, ro))
    for sx in (-w8, w8):
        for sy, r_out in loops:
            d = np.minimum(d, _sd_ring(tx, ty, sx, sy, r_out - ht, ht))
    return d


def sd_logo_jd(tx: np.ndarray, ty: np.ndarray, h8: float, stroke: float = 1.0) -> np.ndarray:
    """Signed distance to "JD" in text coordinates (x right, y up, centred); ``stroke`` scales the width."""
    ro = h8 / 3.9
    ht = 0.21 * ro * stroke
    top, bot = h8 / 2 - ht, -h8 / 2 + ht
    # J: stem and a hook (lower half ring)
    jx = -1.1 * ro
    rh = 0.55 * ro
    hook_cy = bot + rh
    d = _sd_segment(tx, ty, jx, top, jx, hook_cy, ht)
    d = np.minimum(d, _sd_segment(tx, ty, jx - 0.5 * ro, top, jx + 0.35 * ro, top, ht))
    d = np.minimum(d, _sd_half_ring(tx, ty, jx - rh, hook_cy, rh, ht, "y", -1.0))
    # D: stem, bars and a right half ring
    dx0 = 0.45 * ro
    rd = (top - bot) / 2
    d = np.minimum(d, _sd_segment(tx, ty, dx0, top, dx0, bot, ht))
    d = np.minimum(d, _sd_segment(tx, ty, dx0, top, dx0 + 0.5 * ro, top, ht))
    d = np.minimum(d, _sd_segment(tx, ty, dx0, bot, dx0 + 0.5 * ro, bot, ht))
    d = np.minimum(d, _sd_half_ring(tx, ty, dx0 + 0.5 * ro, 0.0, rd, ht, "x", 1.0))
    return d


def _cov(sd: np.ndarray) -> np.ndarray:
    """Pixel coverage from a signed distance: 1-px linear ramp."""
    return np.clip(0.5 - sd, 0.0, 1.0)


# --- background at low resolution ------------------------------------------

class _Background:
    """Low-resolution wall/blades/hub renderer with cached static layers."""

    def __init__(self, p: SceneParams):
        self.p = p
        self.h4 = -(-p.height // LOWRES)
        self.w4 = -(-p.width // LOWRES)
        # Low-res pixel j covers full-res x in [4j, 4j+4): its centre is 4j+1.5,
        # which is also how cv2.resize (INTER_LINEAR) aligns the upscaled grid.
        self.xs = (np.arange(self.w4, dtype=np.float32) * LOWRES + (LOWRES - 1) / 2.0)
        self.ys = (np.arange(self.h4, dtype=np.float32) * LOWRES + (LOWRES - 1) / 2.0)
        self._cache_zoom = None

    def _static(self, zoom: float) -> None:
        if self._cache_zoom == zoom:
            return
        p, k, L = self.p, self.p.k, self.p.look
        c = _zoomed(p, p.center_xy, zoom)
        dx = self.xs[None, :] - np.float32(c[0])
        dy = self.ys[:, None] - np.float32(c[1])
        r = np.sqrt(dx * dx + dy * dy)
        phi = np.arctan2(-dy, dx)
        r_tip = BLADE_TIP_FRAC_H * p.height * zoom
        r_root = 0.8 * L.hub_1080 * k * zoom
        x = np.clip((r - r_root) / (r_tip - r_root), 0.0, 1.0)
        scale = L.n_blades / (2 * np.pi)
        self.blade_w = (0.52 - 0.16 * x).astype(np.float32)             # fraction of a period
        self.q_static = (phi * scale - 0.10 * x * x).astype(np.float32)  # swept-back blades
        self.half_px_q = (0.5 * LOWRES * scale / np.maximum(r, 1.0)).astype(np.float32)
        radial = np.clip((r_tip - r) / LOWRES + 0.5, 0, 1) * (0.85 + 0.3 * x)  # tips catch more light
        fx = self.xs[None, :] / p.width - 0.5
        fy = self.ys[:, None] / p.height - 0.5
        wall = (1.0 - 0.35 * (fx * fx + fy * fy))[..., None] * np.array(L.wall_rgb, np.float32)  # mild vignette
        shroud = np.clip(0.5 - (np.abs(r - SHROUD_FRAC_H * p.height * zoom) - 0.012 * p.height * zoom) / LOWRES, 0, 1)[..., None]
        wall = wall * (1 - shroud) + SHROUD_RGB * shroud
        hub = _cov((r - L.hub_1080 * k * zoom) / LOWRES)[..., None]
        grad = light_gradient(p, self.xs[None, :], self.ys[:, None])[..., None]
        blade_rgb = np.array(L.blade_rgb, np.float32)
        if L.blade_radial:
            blade_rgb = blade_rgb * (1.0 + L.blade_radial * (x - 0.5))[..., None]  # root to tip
        # frame = gain * (base + blade_delta * blade_coverage + blade_tex * texture)
        self.base = ((wall * (1 - hub) + L.hub_g * METAL_TINT * hub) * grad).astype(np.float32)
        self.blade_delta = ((blade_rgb - wall) * ((1 - hub) * radial[..., None]) * grad).astype(np.float32)
        self.textured = bool(L.blade_texture or L.blade_shade)
        if self.textured:
            # the texture modulates the blade's own brightness, so it never goes negative
            self.blade_tex = (blade_rgb * ((1 - hub) * radial[..., None]) * grad).astype(np.float32)
        self.taped = L.tape_length > 0
        if self.taped:
            # a strip across blade 0 only (once per turn), its ends softened over a low-res px
            along = np.clip(0.5 - (np.abs(x - L.tape_at) - 0.5 * L.tape_length) * (r_tip - r_root) / LOWRES, 0, 1)
            tape_rgb = np.full(3, L.tape_g, np.float32)
            self.tape_delta = ((tape_rgb - blade_rgb) * ((1 - hub) * (radial * along)[..., None]) * grad).astype(np.float32)
            self.tape_half = (0.5 * L.tape_width * self.blade_w).astype(np.float32)  # half width, blade periods
        spot = spot_field(p, self.xs[None, :], self.ys[:, None], zoom)
        if spot is not None:
            self.base += spot[..., None]
        self._cache_zoom = zoom

    def _texture_prim(self, q: np.ndarray) -> np.ndarray:
        """Integral over [0, q] blade periods of (blade brightness factor - 1) on the blades.

        Across a blade (``x`` = position in the period, width ``w``) the factor
        is ``1 + shade (x/w - 1/2) + texture sin(2 pi n x/w + phase)``; both
        terms integrate to 0 over a blade, so the integral is periodic.
        """
        L, w = self.p.look, self.blade_w
        m = np.minimum(q - np.floor(q), w)
        out = np.float32(L.blade_shade) * (m * m / (2.0 * w) - 0.5 * m)
        if L.blade_texture:
            n = float(L.blade_streaks)
            amp = np.float32(L.blade_texture / (2.0 * np.pi * n)) * w
            ph = np.float32(L.blade_phase_rad)
            out += amp * (np.cos(ph) - np.cos((2.0 * np.pi * n) * m / w + ph))
        return out

    def render(self, t_s: float, zoom: float, gain: float, sigma_px: float) -> np.ndarray:
        """Full-size uint8 RGB background, shape (height, width, 3)."""
        p = self.p
        self._static(zoom)
        t_rows = t_s + p.readout_s * self.ys.astype(np.float64) / p.height
        half = p.exposure_s / 2.0
        a_lo = p.profile.angle_rad(t_rows - half)
        a_hi = p.profile.angle_rad(t_rows + half)
        scale = p.look.n_blades / (2 * np.pi)
        # Blade coverage averaged over the exposure: the pattern is a periodic box
        # in q (blade periods), the exposure sweeps q over [q_c - hw, q_c + hw],
        # and the mean of a box is a difference of its closed-form integral.
        q_c = self.q_static - (0.5 * scale * (a_lo + a_hi)).astype(np.float32)[:, None]
        dq = (np.abs(a_hi - a_lo) * 0.5 * scale).astype(np.float32)[:, None]
        hw = np.maximum(self.half_px_q, dq)  # at least one low-res pixel: anti-aliasing
        w = self.blade_w

        def prim(q):
            fl = np.floor(q)
            return fl * w + np.minimum(q - fl, w)

        blade = (prim(q_c + hw) - prim(q_c - hw)) / (2.0 * hw)
        img = self.base + self.blade_delta * blade[..., None]
        if self.textured:
            tex = (self._texture_prim(q_c + hw) - self._texture_prim(q_c - hw)) / (2.0 * hw)
            img += self.blade_tex * tex[..., None]
        if self.taped:
            # the strip's coverage averaged over the exposure, as the blades': it repeats
            # once per turn (every n_blades blade periods), centred on blade 0
            n_b, half = np.float32(p.look.n_blades), self.tape_half
            lo = 0.5 * w - half

            def tprim(q):
                qq = q - lo
                fl = np.floor(qq / n_b)
                return fl * (2.0 * half) + np.minimum(qq - n_b * fl, 2.0 * half)

            img += self.tape_delta * ((tprim(q_c + hw) - tprim(q_c - hw)) / (2.0 * hw))[..., None]
        img8 = cv2.convertScaleAbs(img, alpha=255.0 * gain)  # saturating, values are >= 0
        if sigma_px > 0.05:
            img8 = cv2.GaussianBlur(img8, (0, 0), sigma_px / LOWRES)
        return cv2.resize(img8, (p.width, p.height), interpolation=cv2.INTER_LINEAR)


def light_gradient(p: SceneParams, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fixed relative light gradient at image positions (px), broadcast shape."""
    gx, gy = p.gradient_xy
    return (1.0 + gx * (x - (p.width - 1) / 2.0) / p.height + gy * (y - (p.height - 1) / 2.0) / p.height).astype(np.float32)


def spot_field(p: SceneParams, x: np.ndarray, y: np.ndarray, zoom: float) -> np.ndarray | None:
    """Additive specular highlight (fixed on screen) at image positions, or None."""
    if p.spot_xy is None or p.spot_strength <= 0:
        return None
    s = _zoomed(p, np.asarray(p.center_xy) + np.asarray(p.spot_xy), zoom)
    rs = p.spot_radius_px * zoom
    return (p.spot_strength * np.exp(-((x - s[0]) ** 2 + (y - s[1]) ** 2) / (2 * rs * rs))).astype(np.float32)


# --- the screw region at full resolution --------------------------------------

def _roi_box(p: SceneParams, zoom: float, sigma_px: float) -> tuple[int, int, int, int]:
    """Full-resolution box: the nut with its wobble, plus the blur margin."""
    c = _zoomed(p, p.center_xy, zoom)
    half = zoom * (p.look.extent_1080 * p.k + 1.1 * p.wobble_px + 3.0) + np.ceil(3.0 * sigma_px) + 1.0
    x0 = max(int(np.floor(c[0] - half)), 0)
    y0 = max(int(np.floor(c[1] - half)), 0)
    x1 = min(int(np.ceil(c[0] + half)) + 1, p.width)
    y1 = min(int(np.ceil(c[1] + half)) + 1, p.height)
    return x0, y0, x1, y1


def _sub(lo: float, hi: float, n: int) -> slice:
    return slice(int(np.clip(np.floor(lo), 0, n)), int(np.clip(np.ceil(hi) + 1, 0, n)))


def _logo_ink(L: Look, sd_fn, tx, ty, h8: float, stroke: float, depth, d_txy) -> np.ndarray:
    """Factor a logo multiplies the screw face by, in its box (text coordinates ``tx, ty``, px).

    Printed and thin strokes darken the face; outlined ones darken only a thin
    line along the stroke boundary; embossed ones are a light copy shifted
    towards the light and a dark copy shifted away (their overlap cancels).
    """
    style = L.logo_style
    kw = dict(plain=True) if style == "thin" and sd_fn is sd_logo_88 else {}
    if style == "embossed":
        dtx, dty = d_txy
        lit = _cov(sd_fn(tx - dtx, ty - dty, h8, stroke, **kw))
        shade = _cov(sd_fn(tx + dtx, ty + dty, h8, stroke, **kw))
        return 1.0 + depth * (lit - shade)
    sd = sd_fn(tx, ty, h8, stroke, **kw)
    if style == "outlined":
        sd = np.abs(sd) - np.float32(0.3 + 0.04 * h8)  # a line ~0.6 px + 8 % of the stroke height wide
    return 1.0 - depth * _cov(sd)


def _render_roi(p: SceneParams, t_s: float, zoom: float, box) -> tuple[np.ndarray, np.ndarray | None]:
    """Time-averaged metal grey (times hub alpha) and hub alpha over the box.

    Returns
    -------
    grey_alpha : ndarray, shape (h, w), float32
    alpha : ndarray, shape (h, w), float32, or None when the hub covers the whole box
    """
    L = p.look
    # The original look takes the original code path: same operations, same bytes.
    orig = L == DEFAULT_LOOK
    x0, y0, x1, y1 = box
    k = p.k * zoom
    xs = np.arange(x0, x1, dtype=np.float32)
    ys = np.arange(y0, y1, dtype=np.float64)
    nx, ny = len(xs), len(ys)
    n = n_subsamples(p, t_s)
    offsets = (np.arange(n) + 0.5) / n - 0.5
    R_o, R_i = L.r_outer_1080 * k, L.r_inner_1080 * k
    R_hub, gap = L.hub_1080 * k, L.gap_1080 * k
    h8 = L.eight_height_1080 * k
    u_logo = L.logo_radial * R_i
    emb_x, emb_y = L.emboss_xy[0] * k, L.emboss_xy[1] * k
    stroke = L.logo_stroke * STYLE_STROKE[L.logo_style]
    if orig:
        logo_half = 0.26 * R_i + 2.0
    else:
        # "8.8" spans +-(0.75 + 0.05 stroke) h8 along the text, outline and emboss offset on top
        logo_half = max(0.26 * R_i, (0.84 + 0.05 * stroke) * h8) + float(np.hypot(emb_x, emb_y)) + 2.0
    depth = np.float32(L.logo_depth * p.logo_contrast)
    marks = ((1.0, sd_logo_88), (-1.0, sd_logo_jd)) if L.maker_mark else ((1.0, sd_logo_88),)
    chamfer, rim = L.chamfer_1080 * k, L.rim_1080 * k
    R_groove, R_washer, R_cap = L.groove_1080 * k, L.washer_1080 * k, L.cap_1080 * k
    c_mid = _zoomed(p, p.center_xy, zoom)
    corner = np.hypot(max(c_mid[0] - x0, x1 - 1 - c_mid[0]), max(c_mid[1] - y0, y1 - 1 - c_mid[1]))
    need_alpha = corner > R_hub - zoom * p.wobble_px - 2.0
    acc_ga = np.zeros((ny, nx), np.float32)
    acc_a = np.zeros_like(acc_ga) if need_alpha else None
    t_rows = t_s + p.readout_s * ys / p.height
    y_mid = 0.5 * (y0 + y1 - 1)
    for off in offsets:
        t = t_rows + off * p.exposure_s
        a = p.profile.angle_rad(t)
        c_out, c_in = centers_at(p, a, zoom)
        ca = np.cos(a).astype(np.float32)[:, None]
        sa = np.sin(a).astype(np.float32)[:, None]
        dx = xs[None, :] - c_out[:, 0].astype(np.float32)[:, None]
        dy = (ys - c_out[:, 1]).astype(np.float32)[:, None]
        if L.round_hub:
            # a domed cap with a turned ring: rotationally symmetric, nothing to track
            r_c = np.sqrt(dx * dx + dy * dy)
            cap = L.cap_g * (1.0 - 0.25 * (r_c / R_cap) ** 2) * (1.0 - 0.3 * _cov(np.abs(r_c - 0.72 * R_cap) - 0.6 * k))
            if L.mark_1080 > 0:
                # a paint mark on the cap, in the direction of the truth angle: seen once per turn
                at = L.mark_at_1080 * k
                ex, ey = dx - at * ca, dy + at * sa
                cap = cap + (L.mark_g - cap) * _cov(np.sqrt(ex * ex + ey * ey) - L.mark_1080 * k)
            g = L.hub_g + (cap - L.hub_g) * _cov(r_c - R_cap)
        else:
            # local frame: u towards the reference vertex, v 90 deg counter-clockwise
            u = dx * ca - dy * sa
            v = -dx * sa - dy * ca
            r_o = np.sqrt(u * u + v * v)
            nut = L.nut_g * (1.0 + L.nut_corner_delta * _cov(L.nut_corner_frac * R_o - r_o))  # chamfered corners
            sd_o = sd_hexagon(u, v, R_o)
            if chamfer > 0:
                # a lighter or darker band along the hexagon edges
                nut = nut * (1.0 + L.chamfer_delta * (1.0 - _cov(sd_o + chamfer)))
            under = L.hub_g
            if R_washer > 0:
                under = L.hub_g + (L.washer_g - L.hub_g) * _cov(r_o - R_washer)
            g = under + (nut - under) * _cov(sd_o)
            # The screw head only needs a sub-box around its centre at this sub-sample.
            j = int(np.clip(round(y_mid - y0), 0, ny - 1))
            cix, ciy = c_in[j]
            li = R_i + gap + 2.0 if R_groove <= 0 else max(R_i + gap, R_groove) + 2.0
            sy, sx = _sub(ciy - li - y0, ciy + li - y0, ny), _sub(cix - li - x0, cix + li - x0, nx)
            cs, ss = ca[sy], sa[sy]
            dxi = xs[None, sx] - c_in[sy, 0].astype(np.float32)[:, None]
            dyi = (ys[sy] - c_in[sy, 1]).astype(np.float32)[:, None]
            ui = dxi * cs - dyi * ss
            vi = -dxi * ss - dyi * cs
            sd_i = sd_hexagon(ui, vi, R_i)
            r_i = np.sqrt(ui * ui + vi * vi)
            gi = g[sy, sx]
            if R_groove > 0:
                gi = gi + (L.groove_g - gi) * _cov(r_i - R_groove)
            gi = gi + (L.gap_g - gi) * _cov(sd_i - gap)
            face = L.screw_g * (1.0 + L.head_corner_delta * _cov(L.head_corner_frac * R_i - r_i))
            if rim > 0:
                face = face * (1.0 + L.rim_delta * (1.0 - _cov(sd_i + rim)))
            if depth > 0:
                # Logos only in their own small boxes; text "up" points radially outwards.
                for sign, sd_fn in marks:
                    lx = cix + sign * u_logo * np.cos(a[j]) - x0
                    ly = ciy - sign * u_logo * np.sin(a[j]) - y0
                    by = _sub(ly - logo_half - sy.start, ly + logo_half - sy.start, sy.stop - sy.start)
                    bx = _sub(lx - logo_half - sx.start, lx + logo_half - sx.start, sx.stop - sx.start)
                    ul, vl = ui[by, bx], vi[by, bx]
                    if orig:
                        sd = sd_fn(-sign * vl, sign * ul - u_logo, h8)
                        face[by, bx] *= 1.0 - depth * _cov(sd)
                        continue
                    # the emboss light direction is fixed on screen: turn it into text coordinates
                    cb, sb = cs[by], ss[by]
                    du, dv = emb_x * cb - emb_y * sb, -emb_x * sb - emb_y * cb
                    face[by, bx] *= _logo_ink(L, sd_fn, -sign * vl, sign * ul - u_logo, h8, stroke, depth,
                                              (-sign * dv, sign * du))
            g[sy, sx] = gi + (face - gi) * _cov(sd_i)
        if need_alpha:
            alpha = _cov(np.sqrt(dx * dx + dy * dy) - R_hub)
            acc_ga += g * alpha
            acc_a += alpha
        else:
            acc_ga += g
    inv = np.float32(1.0 / n)
    acc_ga *= inv
    if acc_a is not None:
        acc_a *= inv
    return acc_ga, acc_a


class FrameRenderer:
    """Renders noise-free RGB frames of a scene; keeps cached static layers."""

    def __init__(self, p: SceneParams):
        self.p = p
        self.bg = _Background(p)
        self._guard = (None, None, None)  # (zoom, coverage, the wires' grey at gain 1)

    def _guard_layers(self, zoom: float) -> tuple[np.ndarray, np.ndarray]:
        """The guard's wire coverage 0..1 and its grey (0..255 at gain 1), full resolution, shape
        (height, width, 1), float32."""
        if self._guard[0] == zoom:
            return self._guard[1], self._guard[2]
        p, L = self.p, self.p.look
        c = _zoomed(p, p.center_xy, zoom)
        xs = np.arange(p.width, dtype=np.float32)[None, :] - np.float32(c[0])
        ys = np.arange(p.height, dtype=np.float32)[:, None] - np.float32(c[1])
        r = np.sqrt(xs * xs + ys * ys)
        half = np.float32(0.5 * L.guard_w_1080 * p.k * zoom)
        r_in = 1.15 * L.hub_1080 * p.k * zoom
        r_out = SHROUD_FRAC_H * p.height * zoom
        cov = np.zeros_like(r)
        if L.guard_wires:
            # distance to the nearest radial wire: r |sin| of the angle to it
            pitch = np.float32(2.0 * np.pi / L.guard_wires)
            phi = np.arctan2(ys, xs) + np.float32(0.5) * pitch  # (no wire on the +x axis, where marks start)
            d_phi = phi - pitch * np.round(phi / pitch)
            cov = np.maximum(cov, np.clip(0.5 - (r * np.abs(np.sin(d_phi)) - half), 0, 1))
        for k in range(L.guard_rings):
            rk = r_in + (r_out - r_in) * (k + 1) / (L.guard_rings + 1)
            cov = np.maximum(cov, np.clip(0.5 - (np.abs(r - rk) - half), 0, 1))
        inside = np.clip(np.minimum(r - r_in, r_out - r) + 0.5, 0, 1)
        cov = (cov * inside).astype(np.float32)[..., None]
        wire = (np.float32(255.0 * L.guard_g) * light_gradient(p, xs + np.float32(c[0]), ys + np.float32(c[1])))
        self._guard = (zoom, cov, wire[..., None].astype(np.float32))
        return self._guard[1], self._guard[2]

    def render(self, t_s: float) -> np.ndarray:
        """RGB uint8 frame, shape (height, width, 3), whose row 0 is exposed at ``t_s``."""
        p = self.p
        sigma, zoom = autofocus_at(p, t_s)
        if p.defocus_px > 0:
            sigma = float(np.hypot(sigma, p.defocus_px))
        gain = gain_at(p, t_s)
        frame = self.bg.render(t_s, zoom, gain, sigma)
        box = _roi_box(p, zoom, sigma)
        x0, y0, x1, y1 = box
        ga, alpha = _render_roi(p, t_s, zoom, box)
        xs = np.arange(x0, x1, dtype=np.float32)[None, :]
        ys = np.arange(y0, y1, dtype=np.float32)[:, None]
        metal = (ga * light_gradient(p, xs, ys))[..., None] * METAL_TINT
        spot = spot_field(p, xs, ys, zoom)
        if spot is not None:
            metal += (spot if alpha is None else spot * alpha)[..., None]
        if alpha is None:
            roi = metal
        else:
            bg = frame[y0:y1, x0:x1].astype(np.float32) * np.float32(1.0 / (255.0 * gain))
            roi = bg * (1.0 - alpha)[..., None] + metal
        if sigma > 0.05:
            m = int(np.ceil(3.0 * sigma))
            roi = cv2.GaussianBlur(roi, (0, 0), sigma)
            # Only the interior saw all its neighbours; the margin keeps the background's own blur.
            frame[y0 + m:y1 - m, x0 + m:x1 - m] = cv2.convertScaleAbs(roi[m:-m, m:-m], alpha=255.0 * gain)
        else:
            frame[y0:y1, x0:x1] = cv2.convertScaleAbs(roi, alpha=255.0 * gain)
        if p.look.guard_wires or p.look.guard_rings:
            # the guard is in front of everything, lit as the scene is (and as sharp: it is what is focused on
            # least, but its blur is left out)
            cov, wire = self._guard_layers(zoom)
            frame = np.clip(frame * (1.0 - cov) + (np.float32(gain) * wire) * cov, 0, 255).astype(np.uint8)
        return frame

    def truth(self, t_s: float) -> tuple[float, float, np.ndarray, np.ndarray]:
        """Angle (rad), speed (rev/s), outer and inner centre (px) at ``t_s``."""
        _, zoom = autofocus_at(self.p, t_s)
        a = self.p.profile.angle_rad(np.array([t_s]))
        o, i = centers_at(self.p, a, zoom)
        return float(a[0]), float(self.p.profile.rev_per_s(np.array([t_s]))[0]), o[0], i[0]
