"""Region of interest: where the rotating screw head is.

An explicit centre and size can be given; otherwise :func:`auto_center`
finds the rotation centre from the first seconds of video. The temporal
standard deviation of a rotating scene is rotationally symmetric about the
axis while the static background is not, so the axis is the point about
which that map best matches its own 180-degree rotation; a second pass on the
mean image of a window around it (the turning hexagons average to concentric
rings) refines it below a pixel.

A 180-degree match needs a pattern with even symmetry. A rotor with an odd
number of blades that stops (or turns unevenly) inside the first seconds
leaves its blades in the std map, which then matches its point reflection
nowhere well: seen, 3- and 5-blade rotors whose centre came out 28-54 px
off, so that neither method found anything turning. Each estimate is therefore checked by
how much the map varies around circles about it (:func:`radial_asymmetry`,
which any symmetry satisfies) and replaced by the least asymmetric point
nearby when that one is clearly better.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import BadParameter, NoRotation
from .preprocess import luminance
from .video import iter_frames, prefetched, probe

DEFAULT_SIZE_AT_1080 = 191  # the paper's crop


def default_size(height: int) -> int:
    """The paper's 191 px crop scaled to the frame height (odd)."""
    s = int(round(DEFAULT_SIZE_AT_1080 * height / 1080.0))
    return max(49, s | 1)


def symmetry_center(img: np.ndarray, weight: np.ndarray | None = None) -> tuple[float, float, float]:
    """Point about which ``img`` best matches its 180-degree rotation.

    Uses phase correlation of the image with its point reflection: a shift
    ``d`` between them means the symmetry centre is at ``((w-1) + d_x) / 2``.

    Returns
    -------
    cx, cy : float
        Centre in the image's pixel coordinates.
    response : float
        Phase-correlation peak (0..1), a confidence.
    """
    a = img.astype(np.float32)
    if weight is not None:
        a = a * weight.astype(np.float32)
    a = a - a.mean()
    b = a[::-1, ::-1].copy()
    win = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_32F)
    (dx, dy), response = cv2.phaseCorrelate(b, a, win)
    h, w = a.shape
    # a(p) ~ b(p - d) with b(q) = a(W-1-qx, H-1-qy)  =>  centre = (W-1+dx)/2
    return ((w - 1) + dx) / 2.0, ((h - 1) + dy) / 2.0, float(response)


def radial_asymmetry(img: np.ndarray, cx: float, cy: float, r_max: float,
                     n_angles: int = 96, n_radii: int = 48) -> float:
    """How much ``img`` varies around circles about ``(cx, cy)``: 0 for a radially symmetric image.

    The mean over radii ``1..r_max`` px of the variance along each circle,
    over the variance of the whole disc (so about 1 for no symmetry about it).
    """
    return float(_radial_asymmetries(img.astype(np.float32), np.array([cx]), np.array([cy]), r_max,
                                     n_angles, n_radii)[0])


def _circles(img32: np.ndarray, cx, cy, r_max: float, n_angles: int, n_radii: int, border: int) -> np.ndarray:
    """``img32`` sampled along circles of radii ``1..r_max`` about each centre ``(cx[k], cy[k])``, in one remap:
    float32 ``(k, n_radii, n_angles)`` (``border``: OpenCV's border mode, constant 0 where it is)."""
    r = np.linspace(1.0, max(float(r_max), 2.0), n_radii, dtype=np.float32)
    a = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False, dtype=np.float32)
    cx32 = np.asarray(cx, dtype=np.float64).astype(np.float32)[:, None, None]
    cy32 = np.asarray(cy, dtype=np.float64).astype(np.float32)[:, None, None]
    xs = (cx32 + (r[:, None] * np.cos(a)[None])[None]).astype(np.float32)
    ys = (cy32 + (r[:, None] * np.sin(a)[None])[None]).astype(np.float32)
    k = cx32.shape[0]
    return cv2.remap(img32, xs.reshape(k * n_radii, n_angles), ys.reshape(k * n_radii, n_angles), cv2.INTER_LINEAR,
                     borderMode=border, borderValue=0.0).reshape(k, n_radii, n_angles)


def _radial_asymmetries(img32: np.ndarray, cx: np.ndarray, cy: np.ndarray, r_max: float,
                        n_angles: int = 96, n_radii: int = 48) -> np.ndarray:
    """:func:`radial_asymmetry` about each of the centres ``(cx[k], cy[k])`` of the float32 image, in one remap."""
    ring = _circles(img32, cx, cy, r_max, n_angles, n_radii, cv2.BORDER_REFLECT)
    k = ring.shape[0]
    out = np.ones(k)
    for i in range(k):  # (per centre as one call computes it: the same sums in the same order)
        total = float(ring[i].var())
        if total > 0:
            out[i] = float(np.mean(ring[i].var(axis=1)) / total)
    return out


def _ellipse_asymmetries(img32: np.ndarray, cx: float, cy: float, r_max: float, shapes: np.ndarray, total: float,
                         n_angles: int = 96, n_radii: int = 48) -> np.ndarray:
    """:func:`radial_asymmetry` along ellipses instead of circles, about ``(cx, cy)``: one per shape
    ``(tilt_deg, axis_deg)`` of ``shapes`` (k, 2) (see :func:`~engine.tacho.evidence.plane_to_image`),
    the ellipses' long semi-axes ``1..r_max`` px; in one remap. ``total``: :func:`_circle_var`'s, the one
    scale every shape's variance is taken over."""
    r = np.linspace(1.0, max(float(r_max), 2.0), n_radii)[:, None]
    a = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)[None, :]
    u, v = r * np.cos(a), r * np.sin(a)
    t = np.radians(shapes[:, 0])[:, None, None]
    psi = np.radians(shapes[:, 1])[:, None, None]
    c, s = np.cos(psi), np.sin(psi)
    # (u, v) in the plane's axes (along, across the tilt axis), foreshortened across, into the image's
    al, ac = u[None], v[None] * np.cos(t)
    xs = (cx + al * c - ac * s).astype(np.float32)
    ys = (cy + al * s + ac * c).astype(np.float32)
    k = shapes.shape[0]
    ring = cv2.remap(img32, xs.reshape(k * n_radii, n_angles), ys.reshape(k * n_radii, n_angles), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT).reshape(k, n_radii, n_angles)
    # (each shape's variance along its ellipses over one scale for all: the circles' variance over the disc. A
    # shape's own total would reward one that crosses the rotor's rings, since crossing them adds to both)
    along = ring.var(axis=2).mean(axis=1)
    return along / total if total > 0 else np.ones(k)


def _circle_var(img32, cx, cy, r_max, n_angles=96, n_radii=48) -> float:
    """The variance of ``img32`` over the circles :func:`_ellipse_asymmetries` samples face on."""
    r = np.linspace(1.0, max(float(r_max), 2.0), n_radii)[:, None]
    a = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)[None, :]
    xs = (cx + r * np.cos(a)).astype(np.float32)
    ys = (cy + r * np.sin(a)).astype(np.float32)
    return float(cv2.remap(img32, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT).var())


#: a tilt is taken where the ellipses it gives are this much less asymmetric than circles, and from this tilt on
TILT_GAIN = 0.9
TILT_MIN_DEG = 6.0
TILT_MAX_DEG = 60.0
#: the std map is smoothed by this much (its px) before the ellipses are compared
TILT_SMOOTH_PX = 2.0


def rotor_tilt(std: np.ndarray, cx: float, cy: float, r_max: float) -> tuple[float, float]:
    """How obliquely a rotor is seen, from the temporal standard deviation ``std`` of the frames about its
    centre ``(cx, cy)`` (within ``r_max`` px): ``(tilt_deg, axis_deg)``, ``(0, 0)`` for face on.

    A turning rotor's std is the same all around each circle of its plane; seen at a tilt, those
    circles are ellipses (:func:`~engine.tacho.evidence.plane_to_image`). The shape whose ellipses
    ``std`` varies least along (:func:`_ellipse_asymmetries`; a grid of tilts and axes, then a finer
    one about the best) is taken where it is clearly (:data:`TILT_GAIN`) better than circles and at
    least :data:`TILT_MIN_DEG`: below that, the angles it foreshortens are off by under 0.6 %.
    """
    # (smoothed: a rotor turning by about a fifth of a turn between the frames summed leaves its texture's
    # speckle in the map, which varies along every ellipse alike; the rotor's outline is what tells them apart)
    img = cv2.GaussianBlur(std.astype(np.float32), (0, 0), TILT_SMOOTH_PX)
    total = _circle_var(img, cx, cy, r_max)
    circle = float(_ellipse_asymmetries(img, cx, cy, r_max, np.zeros((1, 2)), total)[0])
    tilts, axes = np.arange(4.0, TILT_MAX_DEG + 1e-9, 4.0), np.arange(0.0, 180.0, 10.0)
    grid = np.array([(t, a) for t in tilts for a in axes])
    v = _ellipse_asymmetries(img, cx, cy, r_max, grid, total)
    t0, a0 = grid[int(np.argmin(v))]
    fine = np.array([(t, a % 180.0) for t in np.arange(max(t0 - 3.0, 1.0), min(t0 + 3.0, TILT_MAX_DEG) + 1e-9, 1.0)
                     for a in np.arange(a0 - 8.0, a0 + 8.0 + 1e-9, 2.0)])
    vf = _ellipse_asymmetries(img, cx, cy, r_max, fine, total)
    i = int(np.argmin(vf))
    if not (vf[i] < TILT_GAIN * circle and fine[i, 0] >= TILT_MIN_DEG):
        return 0.0, 0.0
    tilt, axis = float(fine[i, 0]), float(fine[i, 1])
    # ... and only where the map's rings and rims are where those ellipses put them: how far out each ray
    # meets the map's radial pattern must follow the ellipse too (a shaking camera leaves a rim that is
    # brighter along the shake than across it: seen, a face-on rotor whose std matched 31 deg ellipses best)
    h, w = std.shape
    # (as far as the map reaches: a rotor that fills the frame's height has its rim past r_max)
    geo = _ray_scale_tilt(std, cx, cy, max(r_max, min(cx, cy, w - 1 - cx, h - 1 - cy) - 1.0))
    if geo is None:
        return 0.0, 0.0
    g_tilt, g_axis, explained = geo
    if explained < TILT_EXPLAINED or abs(g_tilt - tilt) > TILT_AGREE_DEG or \
            abs((g_axis - axis + 90.0) % 180.0 - 90.0) > TILT_AGREE_AXIS_DEG:
        return 0.0, 0.0
    return tilt, axis


#: the ellipse fitted to the rays' scales must explain this share of their variation, and agree within these
TILT_EXPLAINED = 0.15
TILT_AGREE_DEG = 5.0
TILT_AGREE_AXIS_DEG = 15.0


def _ray_scale_tilt(std: np.ndarray, cx: float, cy: float, r_max: float, n_rays: int = 72, step: float = 0.01,
                    inner: float = 0.15, reach: int = 40) -> tuple[float, float, float] | None:
    """The tilt ``(tilt_deg, axis_deg, explained)`` of the ellipse that best fits how far out along each of
    ``n_rays`` rays about ``(cx, cy)`` the ``std`` map's radial pattern lies.

    Each ray is sampled at log-spaced radii (``step`` apart, from ``r_max`` in to ``inner * r_max``); its
    scale is the shift (at most ``reach`` steps) that best correlates it with the rays' median profile,
    so a ring at radius ``rho`` on one ray and at ``rho * s`` on another gives ``log s``. An ellipse's rays
    scale as ``1 / sqrt(cos^2 d + sin^2 d / cos^2 tilt)`` (``d`` the ray's angle from its axis). ``explained``
    is the share of the scales' variance that the fitted ellipse accounts for. None without a profile to
    correlate.
    """
    img = cv2.GaussianBlur(std.astype(np.float32), (0, 0), 1.0)
    n_j = int(np.log(1.0 / inner) / step)
    if n_j <= 2 * reach + 8:
        return None
    rho = float(r_max) * np.exp(-step * np.arange(n_j))[None, :]
    ang = np.linspace(0.0, 2.0 * np.pi, n_rays, endpoint=False)
    xs = (cx + rho * np.cos(ang)[:, None]).astype(np.float32)
    ys = (cy + rho * np.sin(ang)[:, None]).astype(np.float32)
    prof = cv2.remap(img, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT).astype(np.float64)
    ref = np.median(prof, axis=0)[reach:n_j - reach]
    ref = ref - ref.mean()
    if not np.linalg.norm(ref) > 0:
        return None
    ref /= np.linalg.norm(ref)
    win = np.lib.stride_tricks.sliding_window_view(prof, ref.size, axis=1)  # (rays, 2 reach + 1, len)
    win = win - win.mean(axis=2, keepdims=True)
    norm = np.linalg.norm(win, axis=2)
    cc = np.einsum("asl,l->as", win, ref) / np.where(norm > 0, norm, np.inf)
    shift = np.argmax(cc, axis=1) - reach  # (the ray's pattern lies exp(-step * shift) times as far out)
    log_s = -step * shift.astype(np.float64)
    log_s -= log_s.mean()
    total = float(log_s @ log_s)
    if not total > 0:
        return None
    tilts = np.arange(1.0, TILT_MAX_DEG + 1e-9, 1.0)
    axes = np.arange(0.0, 180.0, 3.0)
    q = np.cos(np.radians(tilts))[:, None, None]
    d = ang[None, None, :] - np.radians(axes)[None, :, None]
    model = -0.5 * np.log(np.cos(d) ** 2 + np.sin(d) ** 2 / q ** 2)  # (tilts, axes, rays)
    model -= model.mean(axis=2, keepdims=True)
    resid = ((log_s[None, None, :] - model) ** 2).sum(axis=2)
    i, j = np.unravel_index(int(np.argmin(resid)), resid.shape)
    return float(tilts[i]), float(axes[j]), 1.0 - float(resid[i, j]) / total


#: an estimate is replaced by a nearby point this much less radially asymmetric (a clear improvement)
ASYMMETRY_GAIN = 0.7
#: the refinement may leave the mean this much more radially asymmetric (it matches the reflection, not circles)
REFINE_SLACK = 0.1


def _least_asymmetric(img: np.ndarray, cx: float, cy: float, reach: float, r_max: float,
                      here: float | None = None) -> tuple[float, float, float]:
    """The point within ``reach`` px of ``(cx, cy)`` about which ``img`` is most radially symmetric.

    A coarse-to-fine grid search (steps reach/9, then 1/4 and 1/16 of that
    neighbourhood); ``here``: the asymmetry at ``(cx, cy)``, if known. Returns
    ``(x, y, asymmetry)``.
    """
    best = (radial_asymmetry(img, cx, cy, r_max) if here is None else here, cx, cy)
    img32 = img.astype(np.float32)
    step = max(reach / 9.0, 0.25)
    span = reach
    for _ in range(3):
        x_c, y_c = best[1], best[2]
        offsets = np.arange(-span, span + 1e-9, step)
        # the level's grid (rows dy, columns dx) sampled at once; its first least value, as a scan in that order
        xs = np.array([x_c + dx for dy in offsets for dx in offsets])
        ys = np.array([y_c + dy for dy in offsets for dx in offsets])
        v = _radial_asymmetries(img32, xs, ys, r_max)
        i = int(np.argmin(v))
        if v[i] < best[0]:
            best = (float(v[i]), float(xs[i]), float(ys[i]))
        span, step = 2.0 * step, step / 4.0
    return best[1], best[2], best[0]


def _symmetric_center(img: np.ndarray, cx: float, cy: float, reach: float, r_max: float) -> tuple[float, float]:
    """``(cx, cy)``, or the least radially asymmetric point near it if that is clearly better."""
    here = radial_asymmetry(img, cx, cy, r_max)
    x, y, v = _least_asymmetric(img, cx, cy, reach, r_max, here)
    return (x, y) if v < ASYMMETRY_GAIN * here else (cx, cy)


#: the whole map is searched with circles up to this fraction of its height (or width, if less) ...
FAR_RADIUS = 0.45
#: ... about centres on a grid of this fraction of it, at least FAR_MARGIN of it from its edges
FAR_STEP = 0.05
FAR_MARGIN = 0.2


def _roundness(img32: np.ndarray, cx: np.ndarray, cy: np.ndarray, r_max: float, n_angles: int = 96,
               n_radii: int = 48) -> np.ndarray:
    """How far the std map ``img32`` is from constant along circles about each centre: the variance along
    the circles of radii ``1..r_max``, over their mean squared, pooled over them (0: round). Unlike
    :func:`radial_asymmetry`, a ring that holds nothing that moves counts for nothing: circles inside a flat,
    still patch are not round about its centre, they are empty."""
    ring = _circles(img32, cx, cy, r_max, n_angles, n_radii, cv2.BORDER_CONSTANT).astype(np.float64)
    m2 = (ring.mean(axis=2) ** 2).sum(axis=1)
    v = ring.var(axis=2).sum(axis=1)
    return np.where(m2 > 0, v / np.where(m2 > 0, m2, 1.0), np.inf)


#: a point the std map is rounder about replaces the estimate only where the first frames' annulus about it
#: matches itself turned this much better (median peak of the frame pairs' correlation, 0-1)
TURN_GAIN = 0.1
#: frames (of the first seconds, every second one) that check it
TURN_FRAMES = 12


def _turns_about(path: str, points, scale: float, first: int, stop: int) -> list[float]:
    """How well the picture turns about each of ``points`` (the std map's px, at ``scale``): the median, over
    pairs of every second one of the first frames of ``[first, stop)``, of the peak of the circular correlation
    of their annuli about it (their mean over the frames taken out; 0-1, 1: one is the other turned). The
    annulus reaches 0.1-0.9 of the largest radius that fits about every point."""
    from .evidence import AnnulusSampler, pair_rotation  # (here: evidence is the polar method's)

    info = probe(path)
    full = [((x + 0.5) / scale - 0.5, (y + 0.5) / scale - 0.5) for x, y in points]
    r = min(min(x, y, info.width - 1 - x, info.height - 1 - y) for x, y in full)
    r = min(r, 0.45 * min(info.width, info.height))
    if r < 12:
        return [0.0] * len(points)
    n_bins = 360
    samplers = [AnnulusSampler(np.linspace(0.1 * r, 0.9 * r, 16), n_bins, c) for c in full]
    polar: list[list[np.ndarray]] = [[] for _ in points]
    for fr in iter_frames(path, start=first, stop=min(stop, first + 2 * TURN_FRAMES), step=2, luma_plane="uint8"):
        for k, smp in enumerate(samplers):
            polar[k].append(smp.sample(fr.image))
    out = []
    for st in polar:
        if len(st) < 3:
            out.append(0.0)
            continue
        a = np.stack(st)
        spec = np.fft.rfft(a - a.mean(axis=0), axis=2)
        harm = np.arange(1, n_bins // 2)
        _, height = pair_rotation(spec[:, :, harm], harm, n_bins)
        h = height[np.isfinite(height)]
        out.append(float(np.median(h)) if h.size else 0.0)
    return out


def _symmetric_elsewhere(img: np.ndarray, cx: float, cy: float, reach: float) -> tuple[float, float] | None:
    """A point more than ``reach`` px from ``(cx, cy)`` about which the std map ``img`` is clearly rounder
    (:func:`_roundness`, ASYMMETRY_GAIN), or None.

    The point reflection finds the centre of whatever is most symmetric in the map. Where something fixed
    hides part of the rotor, that is the hole it leaves: its rim is the map's strongest edge (seen: a disc
    over a tenth of an 8-blade fan's annulus, its centre taken 198 px off the axis; the fan unusable). The
    rotor turning is what makes the map round about its axis, hole or not: the whole map is searched for
    that, then about the best point as :func:`_least_asymmetric` does."""
    h, w = img.shape
    size = min(h, w)
    r, step, margin = FAR_RADIUS * size, max(FAR_STEP * size, 1.0), FAR_MARGIN * size
    if r < 4 or w - 1 - 2 * margin < 0 or h - 1 - 2 * margin < 0:
        return None
    xs1 = np.arange(margin, w - 1 - margin + 1e-9, step)
    ys1 = np.arange(margin, h - 1 - margin + 1e-9, step)
    xs = np.repeat(xs1[None, :], ys1.size, axis=0).ravel()
    ys = np.repeat(ys1[:, None], xs1.size, axis=1).ravel()
    img32 = img.astype(np.float32)
    v = _roundness(img32, xs, ys, r)
    i = int(np.argmin(v))
    here = float(_roundness(img32, np.array([cx]), np.array([cy]), r)[0])
    if np.hypot(xs[i] - cx, ys[i] - cy) <= reach or not v[i] < ASYMMETRY_GAIN * here:
        return None
    # about the best grid point, the least asymmetric within a grid step (the estimate's own refinement)
    x, y, _ = _least_asymmetric(img, float(xs[i]), float(ys[i]), step, min(r, xs[i], ys[i], w - 1 - xs[i],
                                                                          h - 1 - ys[i]))
    if np.hypot(x - cx, y - cy) <= reach:
        return None
    return x, y


def auto_center(path: str, seconds: float = 4.0, max_frames: int = 60, scale: float = 0.25,
                luma_plane: bool = False, threads: int = 1, tilt: bool = False, search_s: float | None = None):
    """Rotation centre (full-frame px) from the first ``seconds`` of video in which something turns.

    Where nothing turns in the first ``seconds``, the next ``seconds`` are looked at, and so on up to
    ``search_s`` into the video (default ``CENTER_SEARCH_S``): a machine filmed from rest.

    ``luma_plane``: from the decoder's Y plane (:func:`~engine.tacho.video.iter_frames`'
    ``luma_plane``, its bytes) instead of the colour frames' luminance, which spares the
    colour conversion and works on one channel instead of three (about a third of the CPU
    time at 1080p); the centre found moves by a fraction of a pixel. The polar method's.
    With it, ``threads >= 2`` decodes the two halves of those seconds side by side, split
    at a key frame (:func:`_luma_sums_split`): the same centre, sooner. With ``tilt``, returns
    ``(cx, cy, (tilt_deg, axis_deg))``: also how obliquely the rotor is seen (:func:`rotor_tilt`,
    from the same std map).

    Raises
    ------
    InputError
        When nothing in the video turns (no rotation centre to find).
    """
    search_s = CENTER_SEARCH_S if search_s is None else float(search_s)
    info = probe(path)
    n_use = int(min(info.n_frames, max(8, round(seconds * info.fps_nominal))))
    step = max(1, n_use // max_frames)
    # where nothing turns in the first seconds, the next as many seconds, and so on up to search_s (a run-up
    # filmed from rest: seen, a rotor still for its first 5 s "not turning", its run-up lost)
    n_search = max(n_use, int(round(max(search_s, seconds) * info.fps_nominal)))
    first = 0
    while True:
        stop = first + n_use
        sums = _luma_sums_split(path, first, stop, step, scale) if luma_plane and threads >= 2 else None
        acc, acc2, full, count, bytes_in = sums if sums is not None else _sums_in_order(path, first, stop, step,
                                                                                       scale, luma_plane)
        if count < 2 and first == 0:
            raise NoRotation(f"{path}: too few frames to locate the rotating screw automatically")
        if count >= 2:
            mean = acc / count
            std = np.sqrt(np.maximum(acc2 / count - mean**2, 0.0))
            if float(std.max()) >= 0.02:
                break
        if count < 2 or stop >= min(n_search, info.n_frames):  # (n_frames: the container's estimate)
            looked = min(stop, info.n_frames) / info.fps_nominal if info.fps_nominal > 0 else seconds
            raise NoRotation(f"{path}: nothing turns in the first {looked:.3g} s")
        first = stop
    cx, cy, _ = symmetry_center(std)
    h_s, w_s = std.shape
    # (the disc checked: as far as the map reaches about the estimate, at most most of its height)
    r_max = min(cx, cy, w_s - 1 - cx, h_s - 1 - cy, 0.45 * min(h_s, w_s))
    if r_max >= 4:
        cx, cy = _symmetric_center(std, cx, cy, 0.1 * min(h_s, w_s), r_max)
    far = _symmetric_elsewhere(std, cx, cy, 0.1 * min(h_s, w_s))
    if far is not None:
        # (the map's shape alone was seen to mislead both ways: the first frames themselves say which of the
        # two points the picture turns about)
        here, there = _turns_about(path, [(cx, cy), far], scale, first, stop)
        if there > here + TURN_GAIN:
            cx, cy = far
            r_max = min(cx, cy, w_s - 1 - cx, h_s - 1 - cy, 0.45 * min(h_s, w_s))
    shape = rotor_tilt(std, cx, cy, r_max) if tilt and r_max >= 8 else (0.0, 0.0)
    cx, cy = (cx + 0.5) / scale - 0.5, (cy + 0.5) / scale - 0.5
    # refine on the full-resolution mean image around the coarse centre
    size = default_size(info.height)
    half = size // 2
    x0 = int(round(cx)) - half
    y0 = int(round(cy)) - half
    x0 = min(max(x0, 0), info.width - size)
    y0 = min(max(y0, 0), info.height - size)
    mean_roi = full[y0 : y0 + size, x0 : x0 + size].astype(np.float64) / count
    if bytes_in:  # (a sum of 8-bit values: luminance's own scale, as for one frame)
        mean_roi = luminance(mean_roi)
    fx, fy, _ = symmetry_center(mean_roi.astype(np.float64))
    # the refinement keeps the coarse centre where it makes the mean less symmetric
    # about itself (a window it cannot match with its reflection: seen, 24 px off)
    half_r = 0.5 * size - 1.0
    coarse = radial_asymmetry(mean_roi, cx - x0, cy - y0, half_r)
    if radial_asymmetry(mean_roi, fx, fy, half_r) > coarse + REFINE_SLACK:
        return (cx, cy, shape) if tilt else (cx, cy)
    return (x0 + fx, y0 + fy, shape) if tilt else (x0 + fx, y0 + fy)


def _small(image: np.ndarray, scale: float) -> tuple[np.ndarray, bool]:
    """A frame shrunk by ``scale`` as luminance (float64), and whether the frame was 8-bit.

    Shrunk first: only the small copy is converted to luminance; the full frame's sum is
    converted once, and only in the refinement window."""
    bytes_in = image.dtype == np.uint8
    small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return (luminance(small) if bytes_in else small).astype(np.float64), bytes_in


def _sums_in_order(path: str, first: int, stop: int, step: int, scale: float, luma_plane: bool):
    """The sums the centre is found from, over every ``step``-th of the frames ``[first, stop)`` read in
    order: ``(sum, sum of squares)`` of the shrunk luminance, the full frames' sum, their number and
    whether they were 8-bit."""
    acc = acc2 = full = None
    count = 0
    # one decoding pass: the small std map finds the axis roughly, the
    # full-resolution mean (kept as a running sum) then refines it
    # (decoded ahead in a thread: the shrinking and summing below overlap the decoding; two full
    # colour frames ahead at most, 50 MB at 4K)
    bytes_in = True  # the frames are 8-bit (colour, or the Y plane's own bytes); else luminance already
    frames = iter_frames(path, start=first, stop=stop, step=step, gray=luma_plane,
                         luma_plane="uint8" if luma_plane else False)
    for fr in prefetched(frames, depth=2):
        small, bytes_in = _small(fr.image, scale)
        if acc is None:
            acc, acc2 = np.zeros_like(small), np.zeros_like(small)
            # float32 holds the sum of up to 65 793 frames of 8-bit values exactly, at half the memory traffic
            full = np.zeros(fr.image.shape, np.float32)
        acc += small
        acc2 += small * small
        cv2.accumulate(fr.image, full)
        count += 1
    return acc, acc2, full, count, bytes_in


def _luma_sums_split(path: str, first: int, stop: int, step: int, scale: float):
    """:func:`_sums_in_order`'s sums from the Y plane, its two halves decoded side by side; None where no
    key frame splits the frames near their middle or the keyed decode is not OpenCV's
    (:func:`~engine.tacho.video.keyed_luma_agrees`).

    Each half is decoded from its key frame (:func:`~engine.tacho.video.iter_luma_keyed`): no frame
    twice. The shrunk frames are summed here in frame order, as a read in order sums them, and the
    full frames' sums are whole numbers held exactly: the same sums, to the bit. (Seen: the polar
    workers waiting 0.3-0.4 s for the centre of a 1080p run-up, 1.5 of the 2 cores busy.)
    """
    from concurrent.futures import ThreadPoolExecutor

    from .video import KeyedSeekFailed, iter_luma_keyed, keyed_luma_agrees, keyframe_indices

    keys = keyframe_indices(path)
    if keys is None or not keyed_luma_agrees(path):
        return None
    n_use = stop - first
    inside = keys[(keys > first) & (keys < stop)]
    if not inside.size:
        return None
    cut = int(inside[np.argmin(np.abs(inside - (first + n_use / 2.0)))])
    if not n_use / 4.0 <= cut - first <= 3.0 * n_use / 4.0:
        return None  # (a split this uneven gains little)

    def half(a: int, b: int):
        smalls, full = [], None
        for fr in iter_luma_keyed(path, None, a, b):
            if (fr.index - first) % step:
                continue
            smalls.append(_small(fr.image, scale)[0])
            if full is None:
                full = np.zeros(fr.image.shape, np.float32)
            cv2.accumulate(fr.image, full)
        return smalls, full

    try:
        with ThreadPoolExecutor(max_workers=2) as ex:
            (one, full_a), (two, full_b) = ex.map(lambda ab: half(*ab), [(first, cut), (cut, stop)])
    except KeyedSeekFailed:
        return None
    smalls = one + two
    if full_a is None or full_b is None or full_a.shape != full_b.shape:
        return None
    acc, acc2 = np.zeros_like(smalls[0]), np.zeros_like(smalls[0])
    for small in smalls:  # (in frame order: the float64 sums of a read in order)
        acc += small
        acc2 += small * small
    return acc, acc2, full_a + full_b, len(smalls), True


#: how far into a video :func:`auto_center` looks for something turning, s
CENTER_SEARCH_S = 30.0
#: the reason a result gets when nothing turns and no centre was given
NO_ROTATION_REASON = (f"nothing is seen turning (in up to the first {CENTER_SEARCH_S:g} s): no rotation centre found "
                      "(give the centre of the rotating part)")


def rotation_center(path: str, info, center_x: float | None = None, center_y: float | None = None,
                    luma_plane: bool = False, threads: int = 1, tilt: bool = False):
    """The rotation centre to track about, full-frame px, and why the result is unusable if it is.

    A given centre is checked against the frame (:class:`BadParameter`
    ``center`` outside it). Without one, :func:`auto_center`; where nothing
    turns (a black or still video) the frame's middle is returned with
    :data:`NO_ROTATION_REASON`, so that the caller still gives a result with
    a verdict that says why. ``info`` is the file's :func:`probe`; ``luma_plane`` and
    ``threads`` as :func:`auto_center`'s. With ``tilt``, a fourth value: ``(tilt_deg, axis_deg)``
    as :func:`auto_center` finds it, ``(0, 0)`` (face on) where the centre is given or not found.
    """
    face_on = (0.0, 0.0)
    if center_x is None:
        try:
            found = auto_center(path, luma_plane=luma_plane, threads=threads, tilt=tilt)
        except NoRotation:
            if info.n_frames < 2:
                raise
            mid = (info.width - 1) / 2.0, (info.height - 1) / 2.0, NO_ROTATION_REASON
            return mid + (face_on,) if tilt else mid
        return (found[0], found[1], None, found[2]) if tilt else (found[0], found[1], None)
    cx, cy = float(center_x), float(center_y)
    if not (0 <= cx < info.width and 0 <= cy < info.height):
        raise BadParameter(f"center {cx:g},{cy:g} lies outside the {info.width}x{info.height} frame", param="center")
    return (cx, cy, None, face_on) if tilt else (cx, cy, None)
