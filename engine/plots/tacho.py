"""Plots and overlays a user looks at (paper Figures 6-7 and 10-11).

* :func:`plot_ias` - IAS over time (every method, each in its own colour and
  line style, and the recommended one; samples that are not confirmed faint
  grey) above the frame-to-frame angle change, with flagged frames marked in
  plain words; in rpm or rev/s.
* :func:`write_overlay` - the fitted templates drawn over the ROI frames, as
  an mp4 or a PNG contact sheet (captioned tiles, a colour key, bounded size).
"""

from __future__ import annotations

import os
import textwrap

import cv2
import numpy as np

from ..tacho.models import TrackResult
from ..tacho.templates import hexagon_vertices, logo_circles
from ..tacho.video import crop_for, iter_frames


def _arr(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


#: speed units of the plots: name -> factor from rev/s
UNITS = {"rpm": 60.0, "rev/s": 1.0}


def _factor(units: str) -> float:
    try:
        return UNITS[units]
    except KeyError:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}") from None


#: the speed estimates, each with its own colour *and* line style (told apart in grey print too)
METHOD_STYLES = (
    ("differencing", "angle differencing", dict(color="tab:blue", ls="-", lw=1.1)),
    ("hilbert", "Hilbert (centre wobble)", dict(color="tab:orange", ls="--", lw=1.1)),
    ("correlation", "image rotation (correlation)", dict(color="tab:green", ls=":", lw=1.6)),
)

#: frame flags in the lower panel, in plain words
FLAG_STYLES = (
    ("flip180", "logo seen at the wrong end (corrected by 180 deg)", dict(marker="x", color="tab:red")),
    ("flip60", "logo on the wrong diagonal (corrected by 60 deg)", dict(marker="+", color="tab:purple")),
    ("logo_lost", "frames where the logo was not seen", dict(marker="o", mfc="none", color="tab:orange")),
    ("stage_failed", "frames where the screw head was not found", dict(marker="s", mfc="none", color="k")),
)

INVALID_LABEL = "not confirmed by the image (do not read off)"


def ias_figure(result: TrackResult, truth: tuple[np.ndarray, np.ndarray] | None = None, units: str = "rpm"):
    """The matplotlib figure :func:`plot_ias` writes (the caller closes it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = _factor(units)
    ias = result.ias
    t = np.asarray(ias.t_s)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    # a sample the tracker could not confirm is drawn faint grey, never as a speed to read off
    any_invalid = False
    for name, label, style in METHOD_STYLES:
        meth = getattr(ias.methods, name, None)
        if meth is None:
            continue
        v = k * _arr(meth.rev_per_s)
        ok = np.asarray(meth.valid if meth.valid is not None else np.isfinite(v), bool)
        any_invalid |= bool(np.any(~ok & np.isfinite(v)))
        ax1.plot(t, np.where(ok, np.nan, v), lw=0.6, color="0.8", ls=style["ls"])
        ax1.plot(t, np.where(ok, v, np.nan), label=label, **style)
    rec = k * _arr(ias.rev_per_s)
    ax1.plot(t, np.where(np.asarray(ias.valid, bool), rec, np.nan), lw=3.0, color="k", alpha=0.45,
             label="recommended speed", zorder=0)
    if any_invalid:
        ax1.plot([], [], lw=1.0, color="0.8", label=INVALID_LABEL)
    if truth is not None:
        ax1.plot(truth[0], k * np.asarray(truth[1], dtype=float), "-.", lw=1.0, color="tab:red", label="true speed")
    ax1.set_ylabel(f"speed ({units})")
    ax1.grid(alpha=0.3)
    ax1.legend(loc="best", fontsize=8, framealpha=0.85)
    title = f"speed of {result.meta.video or 'the video'}  ({result.meta.profile} profile, {result.meta.stages} stages)"
    q = getattr(result.meta, "quality", None)
    if q is not None:
        title += f"\nverdict: {q.verdict}, {100 * q.valid_fraction:.0f} % of the samples confirmed"
        if q.reasons:
            title += "\n" + textwrap.shorten(q.reasons[0], 130, placeholder=" ...")
    ax1.set_title(title, fontsize=9, color="tab:red" if q is not None and q.verdict != "good" else "k")
    ang = _arr([f.angle_rad for f in result.frames])
    tf = np.array([f.t_angle_s if f.t_angle_s is not None else f.t_s for f in result.frames])
    if np.isfinite(ang).sum() > 1:
        inc = np.degrees(np.diff(ang))
        ax2.plot(tf[1:], inc, ".", ms=2, color="tab:blue", label="angle change per frame")
        raw = _arr([f.raw_angle_rad for f in result.frames])
        raw_inc = np.degrees((np.diff(raw) + np.pi) % (2 * np.pi) - np.pi)
        for flag, label, style in FLAG_STYLES:
            idx = np.array([i for i, f in enumerate(result.frames[1:], 1) if flag in f.flags], dtype=int)
            if idx.size:
                # where the raw measurement was, before the correction
                y = np.where(np.isfinite(raw_inc[idx - 1]), raw_inc[idx - 1], inc[idx - 1])
                ax2.plot(tf[idx], y, ls="none", ms=4, label=label, **style)
        ax2.legend(loc="best", fontsize=7, framealpha=0.85)
    else:
        ax2.text(0.5, 0.5, "no shaft angle measured", transform=ax2.transAxes, ha="center", va="center", color="0.4")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("angle change (deg/frame)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_ias(result: TrackResult, path: str, truth: tuple[np.ndarray, np.ndarray] | None = None,
             units: str = "rpm") -> str:
    """Write a PNG of the speed estimates and the angle change per frame.

    Parameters
    ----------
    result : TrackResult
    path : str
        Output PNG.
    truth : (t_s, rev_per_s), optional
        A known speed to draw for comparison (synthetic videos), rev/s.
    units : "rpm" or "rev/s"
        Speed axis.

    Returns
    -------
    str
        ``path``.
    """
    import matplotlib.pyplot as plt

    fig = ias_figure(result, truth, units)
    try:
        fig.savefig(path, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path


_SCALE = 3  # overlay upscaling so that sub-pixel fits are visible
#: colours (BGR) of the overlay, as in the paper's Figure 6
OUTER, INNER, LOGO, VERTEX = (0, 0, 255), (255, 0, 255), (0, 255, 255), (255, 128, 0)
KEY = ((OUTER, "outer hexagon", "line"), (INNER, "inner hexagon", "line"), (LOGO, "8.8 logo", "ring"),
       (VERTEX, "tracked vertex (the angle)", "dot"))
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _draw(img: np.ndarray, frame, x0: int, y0: int, scale: float = _SCALE) -> None:
    def pt(x, y):
        return (int(round((x - x0 + 0.5) * scale * 16)), int(round((y - y0 + 0.5) * scale * 16)))

    def poly(h, colour):
        v = hexagon_vertices(h.x, h.y, h.r, h.theta)
        p = np.array([pt(*q) for q in v], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [p], True, colour, 1, cv2.LINE_AA, shift=4)
        cv2.circle(img, pt(h.x, h.y), 3 * 16, colour, -1, cv2.LINE_AA, shift=4)

    if frame.outer is not None:
        poly(frame.outer, OUTER)
    if frame.inner is not None:
        poly(frame.inner, INNER)
        if frame.logo is not None:
            v = frame.logo.axis + (0 if frame.logo.r >= 0 else 3)
            axis_angle = frame.inner.theta + v * np.pi / 3
            p = np.array([frame.logo.s, frame.logo.w, frame.logo.wr, abs(frame.logo.r), frame.logo.dtheta])
            for cx, cy, ro, _ in logo_circles(np.array([frame.inner.x, frame.inner.y]), axis_angle, p):
                cv2.circle(img, pt(cx, cy), max(1, int(ro * scale * 16)), LOGO, 1, cv2.LINE_AA, shift=4)
        if frame.angle_rad is not None:
            a = frame.angle_rad
            vx = frame.inner.x + frame.inner.r * np.cos(a)
            vy = frame.inner.y - frame.inner.r * np.sin(a)
            cv2.circle(img, pt(vx, vy), 5 * 16, VERTEX, -1, cv2.LINE_AA, shift=4)


def sheet_grid(n: int) -> tuple[int, int]:
    """(rows, cols) of a full grid of at most ``n`` tiles, cols >= rows (landscape), as many tiles as
    such a grid allows: 24 -> 4 x 6, 9 -> 3 x 3, 7 -> 2 x 3."""
    for k in range(max(n, 1), 0, -1):
        for rows in range(int(np.sqrt(k)), 0, -1):
            if k % rows == 0 and k // rows <= 3 * rows:
                return rows, k // rows
    return 1, 1  # pragma: no cover


def _text_scale(lines: list[str], width: int, start: float) -> float:
    """The largest font scale <= ``start`` at which every line fits ``width`` px."""
    scale = start
    while scale > 0.3:
        if all(cv2.getTextSize(ln, _FONT, scale, 1)[0][0] <= width for ln in lines):
            break
        scale -= 0.05
    return scale


def tile_captions(result: TrackResult, units: str) -> dict[int, list[str]]:
    """Frame index -> the caption lines of its tile: index and time, angle, speed."""
    k = _factor(units)
    t = np.asarray(result.ias.t_s, dtype=float)
    out = {}
    for f in result.frames:
        lines = [f"#{f.index}  t={f.t_s:.2f} s"]
        lines.append("angle not measured" if f.angle_rad is None else f"angle {np.degrees(f.angle_rad) % 360:.1f} deg")
        speed = "speed unknown"
        if t.size:
            j = int(np.argmin(np.abs(t - f.t_s)))
            v = result.ias.rev_per_s[j]
            if v is not None and result.ias.valid[j]:
                speed = f"speed {k * v:.0f} rpm" if units == "rpm" else f"speed {k * v:.2f} rev/s"
            elif v is not None:
                speed = "speed not confirmed"
        lines.append(speed)
        out[f.index] = lines
    return out


def _key_strip(width: int, font_scale: float) -> np.ndarray:
    """The colour key, wrapped onto as many rows as ``width`` needs."""
    pad, sw = 8, 22
    th = cv2.getTextSize("Ag", _FONT, font_scale, 1)[0][1]
    row_h = max(th, 12) + 2 * pad
    items, row, x = [], 0, pad
    for colour, label, kind in KEY:
        w = sw + 6 + cv2.getTextSize(label, _FONT, font_scale, 1)[0][0] + 2 * pad
        if x > pad and x + w > width:
            row, x = row + 1, pad
        items.append((row, x, colour, label, kind))
        x += w
    strip = np.full(((row + 1) * row_h, width, 3), 32, np.uint8)
    for r, x0, colour, label, kind in items:
        yc = r * row_h + row_h // 2
        if kind == "line":
            cv2.line(strip, (x0, yc), (x0 + sw, yc), colour, 2, cv2.LINE_AA)
        elif kind == "ring":
            cv2.circle(strip, (x0 + sw // 2, yc), 7, colour, 1, cv2.LINE_AA)
        else:
            cv2.circle(strip, (x0 + sw // 2, yc), 6, colour, -1, cv2.LINE_AA)
        cv2.putText(strip, label, (x0 + sw + 6, yc + th // 2), _FONT, font_scale, (255, 255, 255), 1, cv2.LINE_AA)
    return strip


#: the longest side of an overlay sheet, px
MAX_SHEET_SIDE = 2400


def _sheet(tiles: list[tuple[np.ndarray, list[str]]], side: int) -> np.ndarray:
    rows, cols = sheet_grid(len(tiles))
    if rows * cols < len(tiles):  # keep an evenly spread subset: a full grid, no empty tile
        keep = np.linspace(0, len(tiles) - 1, rows * cols).round().astype(int)
        tiles = [tiles[i] for i in keep]
    font = _text_scale([ln for _, lines in tiles for ln in lines], side - 8, 0.6 if side >= 400 else 0.45)
    line_h = cv2.getTextSize("Ag", _FONT, font, 1)[0][1] + 8
    cap_h = 3 * line_h + 6
    key = _key_strip(cols * side, font)
    sheet = np.zeros((rows * (side + cap_h) + key.shape[0], cols * side, 3), np.uint8)
    for i, (tile, lines) in enumerate(tiles):
        r, c = divmod(i, cols)
        y0, x0 = r * (side + cap_h), c * side
        sheet[y0 : y0 + side, x0 : x0 + side] = tile
        cap = sheet[y0 + side : y0 + side + cap_h, x0 : x0 + side]
        cap[:] = 16
        for j, ln in enumerate(lines):
            cv2.putText(cap, ln, (4, (j + 1) * line_h), _FONT, font, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.rectangle(sheet, (x0, y0), (x0 + side - 1, y0 + side + cap_h - 1), (80, 80, 80), 1)
    sheet[rows * (side + cap_h) :] = key
    return sheet


def write_overlay(video_path: str, result: TrackResult, out_path: str, max_frames: int = 24, units: str = "rpm",
                  max_side: int = MAX_SHEET_SIDE) -> str:
    """Draw the fitted templates over the ROI frames.

    ``.png`` writes a contact sheet of up to ``max_frames`` frames spread over
    the video: a full grid (no empty tile), each tile captioned with its frame,
    time, shaft angle and speed (in ``units``), a colour key below, and no
    side longer than ``max_side`` px. ``.mp4`` (or any video extension)
    writes every tracked frame. Colours as in the paper's Figure 6: outer
    hexagon red, inner magenta, logo yellow, tracked vertex blue.
    """
    from ..errors import InputError

    _factor(units)
    roi = result.meta.roi
    crop = crop_for(roi.center_x, roi.center_y, roi.size, result.meta.width, result.meta.height)
    by_index = {f.index: f for f in result.frames}
    ext = os.path.splitext(out_path)[1].lower()
    if ext == ".png":
        indices = sorted(by_index)
        rows, cols = sheet_grid(min(max_frames, len(indices)))
        spread = np.linspace(0, len(indices) - 1, rows * cols).round().astype(int) if indices else []
        pick = [indices[i] for i in spread]
        want = set(pick)
        # tiles: 3x the ROI (at least 240 px, for the captions), shrunk to keep the sheet within max_side;
        # the captions and the key take about 110 px at most below the tiles
        side = max(crop.size * _SCALE, 240)
        side = int(min(side, max_side // cols, (max_side - 110) // rows - 70))
        side = max(side, 96)
        scale = side / crop.size
        captions = tile_captions(result, units)
        tiles = []
        if want:
            for fr in iter_frames(video_path, crop=crop, gray=False, stop=max(want) + 1):
                if fr.index in want:
                    tile = cv2.resize(fr.image, (side, side), interpolation=cv2.INTER_NEAREST)
                    _draw(tile, by_index[fr.index], crop.x0, crop.y0, scale)
                    tiles.append((tile, captions[fr.index]))
        if not tiles:
            raise InputError(f"overlay: no tracked frame could be read from {video_path}")
        sheet = _sheet(tiles, side)
        if max(sheet.shape[:2]) > max_side:  # a very wide key or many rows: scale the whole sheet down
            f = max_side / max(sheet.shape[:2])
            sheet = cv2.resize(sheet, (int(sheet.shape[1] * f), int(sheet.shape[0] * f)), interpolation=cv2.INTER_AREA)
        if not cv2.imwrite(out_path, sheet):
            raise OSError(f"cannot write {out_path}")
        return out_path
    side = crop.size * _SCALE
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
