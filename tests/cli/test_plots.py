"""Rows 6-7: the IAS plot (methods told apart, a plain legend, rpm or rev/s) and the overlay sheet
(a colour key, angle and speed per tile, no empty tile, a bounded size), rendered and looked at."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from engine.plots.tacho import INVALID_LABEL, MAX_SHEET_SIDE, sheet_grid, ias_figure, plot_ias, write_overlay
from engine.tacho.models import FrameResult, Hexagon, TrackResult

from .conftest import cli

METHODS = ("angle differencing", "Hilbert (centre wobble)", "image rotation (correlation)")
#: BGR of the overlay key: outer hexagon, inner hexagon, logo, tracked vertex
KEY_BGR = ((0, 0, 255), (255, 0, 255), (0, 255, 255), (255, 128, 0))


@pytest.fixture(scope="module")
def result(tracked) -> TrackResult:
    _, d = tracked
    return TrackResult.model_validate_json((d / "r.json").read_text())


def _with_flags(res: TrackResult) -> TrackResult:
    frames = [f.model_copy(update={"flags": ["logo_lost"] if i in (20, 21) else (["flip180"] if i == 40 else [])})
              for i, f in enumerate(res.frames)]
    return res.model_copy(update={"frames": frames})


def matplotlib_rgba(colour):
    from matplotlib.colors import to_rgba

    return to_rgba(colour)


def _legend(ax) -> dict[str, object]:
    leg = ax.get_legend()
    return {t.get_text(): h for t, h in zip(leg.get_texts(), leg.legend_handles)}


def test_ias_legend_plain_and_methods_distinguishable(result):
    import matplotlib.pyplot as plt

    fig = ias_figure(_with_flags(result), truth=(np.array([0.0, 3.0]), np.array([5.0, 5.0])))
    try:
        ax1, ax2 = fig.axes
        top, bottom = _legend(ax1), _legend(ax2)
        assert set(METHODS) <= set(top) and "recommended speed" in top and "true speed" in top
        assert INVALID_LABEL in top  # the clip's ends are not confirmed: drawn faint grey
        styles = {(tuple(np.round(matplotlib_rgba(top[m].get_color()), 3)), top[m].get_linestyle()) for m in METHODS}
        assert len(styles) == 3 and len({s[0] for s in styles}) == 3 and len({s[1] for s in styles}) == 3
        assert "frames where the logo was not seen" in bottom
        assert any("wrong end" in t for t in bottom)
        for text in list(top) + list(bottom):
            assert "(raw)" not in text and "_" not in text, text  # no flag names, no jargon
        assert ax1.get_ylabel() == "speed (rpm)"
        rec = next(ln for ln in ax1.get_lines() if ln.get_label() == "recommended speed")
        assert 290 < np.nanmax(rec.get_ydata()) < 310  # 5 rev/s in rpm
    finally:
        plt.close(fig)


def test_ias_units_rev_per_s(result):
    import matplotlib.pyplot as plt

    fig = ias_figure(result, units="rev/s")
    try:
        ax1 = fig.axes[0]
        assert ax1.get_ylabel() == "speed (rev/s)"
        rec = next(ln for ln in ax1.get_lines() if ln.get_label() == "recommended speed")
        assert 4.8 < np.nanmax(rec.get_ydata()) < 5.2
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="units"):
        plot_ias(result, "/dev/null", units="Hz")


def _has_colour(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 30, min_px: int = 20) -> bool:
    bgr = np.array(rgb[::-1], int)
    return int(np.count_nonzero(np.all(np.abs(img.astype(int) - bgr) <= tol, axis=2))) >= min_px


def test_ias_png_shows_each_method(result, tmp_path):
    path = plot_ias(result, str(tmp_path / "ias.png"))
    img = cv2.imread(path)
    assert img is not None and img.shape[:2] == (715, 990)
    for rgb in ((31, 119, 180), (255, 127, 14), (44, 160, 44)):  # tab:blue, tab:orange, tab:green
        assert _has_colour(img, rgb), rgb


def test_track_plot_units_flag(clip, tmp_path):
    r = cli("track", clip, "--workers", "1", "--quiet", "--max-frames", "20", "--plot", "p.png", "--units", "rev/s",
            cwd=tmp_path)
    assert r.returncode in (0, 3), r.stderr
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = cli("track", clip, "--plot", "p.png", "--units", "Hz", cwd=tmp_path)
    assert r.returncode == 2 and "--units" in r.stderr


def _largest_black_square_free(img: np.ndarray, side: int) -> bool:
    """True when no ``side`` x ``side`` block of the image is pure black (an empty tile would be)."""
    black = np.all(img == 0, axis=2).astype(np.int64)
    ii = np.pad(black.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    s = ii[side:, side:] - ii[:-side, side:] - ii[side:, :-side] + ii[:-side, :-side]
    return not np.any(s == side * side)


def _check_sheet(path: str, n_tiles: int) -> np.ndarray:
    img = cv2.imread(path)
    assert img is not None
    h, w = img.shape[:2]
    assert max(h, w) <= MAX_SHEET_SIDE
    rows, cols = sheet_grid(n_tiles)
    assert _largest_black_square_free(img, (w // cols) // 3)
    key = img[-28:]
    for bgr in KEY_BGR:
        assert _has_colour(key, bgr[::-1], tol=40, min_px=5), bgr
    return img


def test_overlay_sheet_of_the_track(tracked):
    _, d = tracked
    img = _check_sheet(str(d / "overlay.png"), 24)
    assert img.shape[1] > img.shape[0]  # 4 x 6 tiles: landscape


@pytest.mark.parametrize("n, grid", [(24, (4, 6)), (9, (3, 3)), (7, (2, 3)), (5, (2, 2)), (3, (1, 3)), (2, (1, 2)),
                                     (1, (1, 1)), (100, (10, 10))])
def test_grid_full(n, grid):
    assert sheet_grid(n) == grid


def test_overlay_captions_and_few_frames(result, clip, tmp_path):
    from engine.plots.tacho import tile_captions

    cap = tile_captions(result, "rpm")
    mid = result.frames[45].index
    assert cap[mid][0].startswith(f"#{mid}  t=1.50 s")
    assert cap[mid][1].startswith("angle ") and cap[mid][1].endswith(" deg")
    assert cap[mid][2] in ("speed 300 rpm", "speed not confirmed")
    assert tile_captions(result, "rev/s")[mid][2] in ("speed 5.00 rev/s", "speed not confirmed")
    path = write_overlay(clip, result, str(tmp_path / "seven.png"), max_frames=7)
    img = _check_sheet(path, 6)
    assert img.shape[1] > img.shape[0]


@pytest.fixture(scope="module")
def portrait(tmp_path_factory):
    """A 1080x1920 (portrait) clip of half a second and a result built from its truth."""
    from engine.synth.video import preset, render_video

    path = tmp_path_factory.mktemp("portrait") / "tall.mp4"
    truth = render_video(path, preset("clean", width=1080, height=1920, seconds=0.5, profile="constant",
                                      max_rev_per_s=2.0))
    size = truth.roi_side_px or 341
    ro, ri = truth.nut_radius_px or 0.3 * size, truth.head_radius_px or 0.2 * size
    frames = [
        FrameResult(index=int(i), t_s=float(t), angle_rad=float(a),
                    outer=Hexagon(x=float(ox), y=float(oy), r=ro, theta=float(a % (np.pi / 3))),
                    inner=Hexagon(x=float(ix), y=float(iy), r=ri, theta=float(a % (np.pi / 3))))
        for i, t, a, ox, oy, ix, iy in zip(truth.frame, truth.t_s, truth.angle_rad, truth.outer_x, truth.outer_y,
                                           truth.inner_x, truth.inner_y)
    ]
    n = len(frames)
    res = TrackResult.model_validate({
        "meta": {"n_frames": n, "fps_nominal": 30, "width": 1080, "height": 1920,
                 "roi": {"center_x": float(truth.outer_x[0]), "center_y": float(truth.outer_y[0]), "size": size},
                 "stages": 2, "profile": "fast", "seed": 0, "elapsed_s": 1.0},
        "frames": [f.model_dump() for f in frames],
        "ias": {"t_s": truth.t_s.tolist(), "rev_per_s": truth.rev_per_s.tolist(),
                "rpm": (60 * truth.rev_per_s).tolist(),
                "valid": [True] * n, "methods": {"differencing": {"rev_per_s": truth.rev_per_s.tolist()},
                                                 "hilbert": {"rev_per_s": truth.rev_per_s.tolist()}}},
    })
    return str(path), res


def test_overlay_portrait_bounded(portrait, tmp_path):
    video, res = portrait
    assert res.meta.roi.size * 3 * 4 > MAX_SHEET_SIDE  # unbounded, 3x tiles would not fit
    img = _check_sheet(write_overlay(video, res, str(tmp_path / "tall.png")), min(24, res.meta.n_frames))
    assert max(img.shape[:2]) <= MAX_SHEET_SIDE
    small = cv2.imread(write_overlay(video, res, str(tmp_path / "small.png"), max_frames=4, max_side=800))
    assert max(small.shape[:2]) <= 800
