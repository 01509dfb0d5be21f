"""Plots and overlays a user looks at (paper Figures 6-7 and 10-11).

* :func:`plot_ias` - IAS over time (both methods and the recommended one)
  above the frame-to-frame angle increments, with flagged frames marked.
* :func:`write_overlay` - the fitted templates drawn over the ROI frames, as
  an mp4 or a PNG contact sheet.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from ..tacho.models import TrackResult
from ..tacho.templates import hexagon_vertices, logo_circles
from ..tacho.video import crop_for, iter_frames


def _arr(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def plot_ias(result: TrackResult, path: str, truth: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Write a PNG of the IAS estimates and the angle increments.

    Parameters
    ----------
    result : TrackResult
    path : str
        Output PNG.
    truth : (t_s, rev_per_s), optional
        A known speed to draw for comparison (synthetic videos).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ias = result.ias
    t = np.asarray(ias.t_s)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    # a sample the tracker could not confirm is drawn faint grey, never as a speed to read off
    series = (
        (ias.methods.differencing, dict(lw=1.0, color="tab:blue"), "angle differencing"),
        (ias.methods.hilbert, dict(lw=1.0, color="tab:orange"), "Hilbert (centre wobble)"),
    )
    for meth, style, label in series:
        v = _arr(meth.rev_per_s)
        ok = np.asarray(meth.valid if meth.valid is not None else np.isfinite(v), bool)
        ax1.plot(t, np.where(ok, np.nan, v), lw=0.6, color="0.8")
        ax1.plot(t, np.where(ok, v, np.nan), label=label, **style)
    rec = _arr(ias.rev_per_s)
    ax1.plot(t, np.where(np.asarray(ias.valid, bool), rec, np.nan), lw=2.0, color="k", alpha=0.6,
             label="recommended (valid samples)")
    ax1.plot([], [], lw=0.6, color="0.8", label="not confirmed (invalid)")
    if truth is not None:
        ax1.plot(truth[0], truth[1], "--", lw=1.0, color="tab:red", label="truth")
    ax1.set_ylabel("speed (rev/s)")
    ax1.grid(alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    title = f"IAS - {result.meta.video or ''}  ({result.meta.profile}, {result.meta.stages} stages)"
    q = getattr(result.meta, "quality", None)
    if q is not None:
        title += f"\nverdict: {q.verdict}, {100 * q.valid_fraction:.0f} % valid"
        if q.reasons:
            title += f" - {q.reasons[0]}"
    ax1.set_title(title, fontsize=9, color="tab:red" if q is not None and q.verdict != "good" else "k")
    ang = _arr([f.angle_rad for f in result.frames])
    tf = np.array([f.t_angle_s if f.t_angle_s is not None else f.t_s for f in result.frames])
    if np.isfinite(ang).sum() > 1:
        inc = np.degrees(np.diff(ang))
        ax2.plot(tf[1:], inc, ".", ms=2, label="compensated increment")
        raw = _arr([f.raw_angle_rad for f in result.frames])
        raw_inc = np.degrees((np.diff(raw) + np.pi) % (2 * np.pi) - np.pi)
        for flag, colour in (("flip180", "tab:red"), ("flip60", "tab:purple"), ("logo_lost", "tab:orange"),
                             ("stage_failed", "k")):
            k = np.array([i for i, f in enumerate(result.frames[1:], 1) if flag in f.flags], dtype=int)
            if k.size:
                ax2.plot(tf[k], raw_inc[k - 1], "x", ms=4, color=colour, label=f"{flag} (raw)")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("angle increment (deg/frame)")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_SCALE = 3  # overlay upscaling so that sub-pixel fits are visible


def _draw(img: np.ndarray, frame, x0: int, y0: int) -> None:
    def pt(x, y):
        return (int(round((x - x0 + 0.5) * _SCALE * 16)), int(round((y - y0 + 0.5) * _SCALE * 16)))

    def poly(h, colour):
        v = hexagon_vertices(h.x, h.y, h.r, h.theta)
        p = np.array([pt(*q) for q in v], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [p], True, colour, 1, cv2.LINE_AA, shift=4)
        cv2.circle(img, pt(h.x, h.y), 3 * 16, colour, -1, cv2.LINE_AA, shift=4)

    if frame.outer is not None:
        poly(frame.outer, (0, 0, 255))
    if frame.inner is not None:
        poly(frame.inner, (255, 0, 255))
        if frame.logo is not None:
            v = frame.logo.axis + (0 if frame.logo.r >= 0 else 3)
            axis_angle = frame.inner.theta + v * np.pi / 3
            p = np.array([frame.logo.s, frame.logo.w, frame.logo.wr, abs(frame.logo.r), frame.logo.dtheta])
            for cx, cy, ro, _ in logo_circles(np.array([frame.inner.x, frame.inner.y]), axis_angle, p):
                cv2.circle(img, pt(cx, cy), max(1, int(ro * _SCALE * 16)), (0, 255, 255), 1, cv2.LINE_AA, shift=4)
        if frame.angle_rad is not None:
            a = frame.angle_rad
            vx = frame.inner.x + frame.inner.r * np.cos(a)
            vy = frame.inner.y - frame.inner.r * np.sin(a)
            cv2.circle(img, pt(vx, vy), 5 * 16, (255, 128, 0), -1, cv2.LINE_AA, shift=4)


def write_overlay(video_path: str, result: TrackResult, out_path: str, max_frames: int = 24) -> str:
    """Draw the fitted templates over the ROI frames.

    ``.png`` writes a contact sheet of up to ``max_frames`` frames spread over
    the video; ``.mp4`` (or any video extension) writes every tracked frame.
    Colours as in the paper's Figure 6: outer hexagon red, inner magenta, logo
    yellow, tracked vertex blue.
    """
    roi = result.meta.roi
    crop = crop_for(roi.center_x, roi.center_y, roi.size, result.meta.width, result.meta.height)
    by_index = {f.index: f for f in result.frames}
    ext = os.path.splitext(out_path)[1].lower()
    side = crop.size * _SCALE
    if ext == ".png":
        n = len(result.frames)
        want = set(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int).tolist())
        tiles = []
        for fr in iter_frames(video_path, crop=crop, gray=False, stop=max(want) + 1):
            if fr.index in want and fr.index in by_index:
                tile = cv2.resize(fr.image, (side, side), interpolation=cv2.INTER_NEAREST)
                _draw(tile, by_index[fr.index], crop.x0, crop.y0)
                cv2.putText(tile, f"#{fr.index} t={fr.t_s:.2f}s", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            (255, 255, 255), 1, cv2.LINE_AA)
                tiles.append(tile)
        cols = int(np.ceil(np.sqrt(len(tiles))))
        rows = int(np.ceil(len(tiles) / cols))
        sheet = np.zeros((rows * side, cols * side, 3), np.uint8)
        for i, tile in enumerate(tiles):
            r, c = divmod(i, cols)
            sheet[r * side : (r + 1) * side, c * side : (c + 1) * side] = tile
        cv2.imwrite(out_path, sheet)
        return out_path
    writer = cv2.VideoWriter(out_path, cv2.VideoWriter_fourcc(*"mp4v"), result.meta.fps_nominal, (side, side))
    try:
        for fr in iter_frames(video_path, crop=crop, gray=False):
            if fr.index not in by_index:
                continue
            tile = cv2.resize(fr.image, (side, side), interpolation=cv2.INTER_NEAREST)
            _draw(tile, by_index[fr.index], crop.x0, crop.y0)
            writer.write(tile)
    finally:
        writer.release()
    return out_path
