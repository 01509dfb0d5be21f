"""Tracking accuracy of the video tachometer against rendered truth, GA vs a non-GA baseline.

Renders synthetic fan videos (engine.synth.video) covering every speed profile
(runup, steady, rundown, stopstart, constant 5 rev/s = 60 deg/frame at 30 fps,
steady near 14 rev/s at 30 fps), 1080p and 720p, 30 and 60 fps, both
directions, and the spot_faint, blurred_runup and vfr presets; tracks each
with the product (``track_video``, profile "fast", auto-ROI, 2 workers), one
also with profile "paper" (optionally on its first ``--paper-frames``
frames only), and runs the correlation baseline (engine.tacho.baseline) on each
with the truth centre of the first frame.

One row per video and method:

* ``ias_rms`` / ``ias_max``: IAS error in % of the maximum true |speed|, on
  the valid samples, first and last second excluded (on spans shorter than
  5 s, 20 % at each end); ``valid`` is the valid fraction in that window.
* ``ang_rms``: angle RMS error (deg) at ``frame.t_angle_s`` after removing
  the median offset, which is printed (mod 360, in [-180, 180)) as
  ``offset``: the product's absolute zero should match the truth's, 0; the
  baseline measures from its first frame, so its offset is just minus the
  first truth angle. Truth angle and speed come from the analytic profile of
  the render (checked against the truth CSV to 1e-6 rad).
* ``flips``: jumps of the angle error between consecutive frames > 30 deg.
* ``hil_rms``: Hilbert-only IAS RMS (%) where that method is valid, ``wob``
  the video's wobble radius (px).
* ``roi``: auto-ROI centre distance from the mean truth outer centre (px).
* ``fps``: frames tracked per second of wall time (auto-ROI included).

Targets (fast): IAS RMS <= 0.3 %, max <= 2 %, no flips, auto-ROI <= 3 px,
Hilbert RMS <= 1 % where the wobble is >= 1.5 px (over the samples the
product marks valid; the product marks Hilbert invalid above a quarter turn
per frame, where the hexagon's six-fold centre bias aliases onto the wobble,
so a video turning faster than that all along has no Hilbert rows and fails
only if it had frames within that range), and IAS RMS no worse than
the baseline's on the same video. Paper rows are judged alike against the
baseline on the same span; baseline rows against the IAS and flip targets
only (for information).

    PYTHONPATH=. nice python bench/track_accuracy.py [--quick] [--out DIR] [--keep]
        [--paper-frames N] [--only SUBSTRING] [--json FILE] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

from engine.synth import video as synth  # noqa: E402
from engine.tacho.baseline import track_baseline  # noqa: E402
from engine.tacho.models import TrackParams  # noqa: E402
from engine.tacho.pipeline import track_video  # noqa: E402
from engine.synth.scene import R_INNER_1080  # noqa: E402

TARGET_IAS_RMS = 0.3  # % of max |speed|
TARGET_IAS_MAX = 2.0
TARGET_ROI_PX = 3.0
TARGET_HIL_RMS = 1.0
HIL_MIN_WOBBLE_PX = 1.5
FLIP_DEG = 30.0
WORKERS = 2  # default of --workers


@dataclass
class Case:
    name: str
    preset: str
    overrides: dict
    paper: bool = False


def cases(quick: bool) -> list[Case]:
    """The benchmark videos; ``quick``: 720p only, 6 s."""
    hd, fhd = dict(width=1280, height=720), dict(width=1920, height=1080)
    c = [
        Case("runup_1080p30_ccw", "phone", dict(**fhd, fps=30, profile="runup", max_rev_per_s=10, direction=1, seed=1),
             paper=True),
        Case("steady_720p60_cw", "phone", dict(**hd, fps=60, profile="steady", max_rev_per_s=8, direction=-1, seed=2)),
        Case("rundown_1080p60_cw", "phone", dict(**fhd, fps=60, profile="rundown", max_rev_per_s=10, direction=-1,
                                                 seed=3)),
        Case("stopstart_720p30_ccw", "phone", dict(**hd, fps=30, profile="stopstart", max_rev_per_s=8, direction=1,
                                                   seed=4)),
        Case("const5_1080p30_ccw", "phone", dict(**fhd, fps=30, profile="constant", max_rev_per_s=5, direction=1,
                                                 seed=5)),
        Case("const5_720p30_cw", "phone", dict(**hd, fps=30, profile="constant", max_rev_per_s=5, direction=-1, seed=6)),
        Case("steady14_720p30_ccw", "phone", dict(**hd, fps=30, profile="steady", max_rev_per_s=14, direction=1,
                                                  seed=7)),
        Case("wobble3_720p30_cw", "phone", dict(**hd, fps=30, profile="steady", max_rev_per_s=8, direction=-1,
                                                wobble_px=3.0, seed=12)),
        Case("spotfaint_1080p30_cw", "spot_faint", dict(**fhd, fps=30, profile="steady", max_rev_per_s=8, direction=-1,
                                                        seed=8)),
        Case("blurrun_1080p30_ccw", "blurred_runup", dict(**fhd, fps=30, direction=1, seed=9)),
        Case("vfr_720p30_cw", "vfr", dict(**hd, fps=30, profile="runup", max_rev_per_s=10, direction=-1, seed=10)),
        Case("vfr_1080p60_ccw", "vfr", dict(**fhd, fps=60, profile="stopstart", max_rev_per_s=8, direction=1, seed=11)),
    ]
    for case in c:
        case.overrides["seconds"] = 6.0 if quick else 10.0
        if quick:
            case.overrides.update(hd)
            case.name = case.name.replace("1080p", "720p")
    return c


# --- truth and metrics ---------------------------------------------------------

@dataclass
class Truth:
    config: synth.SynthConfig
    csv: synth.SynthTruth
    profile: synth.SpeedProfile  # exact analytic angle / speed at any time
    readout_s: float
    wobble_px: float
    r_inner_px: float

    def angle(self, t):
        return self.profile.angle_rad(np.asarray(t, float))

    def speed(self, t):
        return self.profile.rev_per_s(np.asarray(t, float))


def load_truth(path: str, cfg: synth.SynthConfig) -> Truth:
    csv = synth.read_truth(path + ".truth.csv")
    prof = synth.scene_params(cfg).profile
    # the analytic profile must reproduce the truth file (else the bench is wrong)
    gap = float(np.abs(prof.angle_rad(csv.t_s) - csv.angle_rad).max())
    if gap > 1e-6:
        raise RuntimeError(f"{path}: truth CSV and analytic profile differ by {gap:g} rad")
    k = cfg.height / 1080.0
    return Truth(
        config=cfg, csv=csv, profile=prof,
        readout_s=0.6 / cfg.fps if cfg.readout_s is None else cfg.readout_s,
        wobble_px=2.0 * k if cfg.wobble_px is None else cfg.wobble_px,
        r_inner_px=R_INNER_1080 * k,
    )


def window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Samples away from the ends: 1 s each side, or 20 % on spans under 5 s."""
    edge = 1.0 if (t1 - t0) >= 5.0 else 0.2 * (t1 - t0)
    return (t >= t0 + edge) & (t <= t1 - edge)


def _arr(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


@dataclass
class Row:
    video: str
    method: str
    frames: int
    ias_rms: float
    ias_max: float
    valid: float
    ang_rms: float
    offset: float
    flips: int
    hil_rms: float = np.nan
    hil_possible: int = 0  # window frames at most a quarter turn per frame (Hilbert's stated range)
    hil_valid: float = np.nan
    wobble: float = np.nan
    roi: float = np.nan
    fps: float = np.nan
    verdict: str = ""
    why: list = field(default_factory=list)
    diag: dict = field(default_factory=dict)


def series_metrics(truth: Truth, t_ias, ias, t_ang, ang, t_span) -> dict:
    """Errors of one IAS and angle series; ``t_span`` = (first, last) time compared."""
    vmax = float(np.abs(truth.speed(np.linspace(t_span[0], t_span[1], 2001))).max())
    win = window(t_ias, *t_span)
    ok = win & np.isfinite(ias)
    err = (ias - truth.speed(t_ias)) / vmax * 100.0
    out = dict(vmax=vmax, valid=float(ok.sum() / max(win.sum(), 1)),
               ias_rms=float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else np.nan,
               ias_max=float(np.abs(err[ok]).max()) if ok.any() else np.nan,
               ias_err=err, ias_ok=ok)
    fin = np.isfinite(ang)
    e = np.degrees(ang - truth.angle(t_ang))
    if fin.sum() >= 2:
        off = float(np.median(e[fin]))
        # the truth angle is unwrapped from an arbitrary start: compare the zero mod 360
        out.update(offset_raw=off, offset=(off + 180.0) % 360.0 - 180.0,
                   ang_rms=float(np.sqrt(np.mean((e[fin] - off) ** 2))))
        ef, idx = e[fin], np.flatnonzero(fin)
        jumps = np.flatnonzero(np.abs(np.diff(ef)) > FLIP_DEG)
        out.update(flips=int(jumps.size), flip_frames=[int(idx[j + 1]) for j in jumps], ang_err=e)
    else:
        out.update(offset_raw=0.0, offset=np.nan, ang_rms=np.nan, flips=0, flip_frames=[], ang_err=e)
    return out


def product_row(case: Case, truth: Truth, res, method: str) -> Row:
    t_ias = np.asarray(res.ias.t_s, float)
    ias = _arr(res.ias.rev_per_s)
    t_ang = np.array([f.t_angle_s for f in res.frames], float)
    ang = _arr(f.angle_rad for f in res.frames)
    idx = np.array([f.index for f in res.frames])
    t_span = (float(truth.csv.t_s[idx[0]]), float(truth.csv.t_s[idx[-1]]))
    m = series_metrics(truth, t_ias, ias, t_ang, ang, t_span)
    hil = _arr(res.ias.methods.hilbert.rev_per_s)
    hv = np.asarray(res.ias.methods.hilbert.valid, bool) & np.isfinite(hil)
    win = window(t_ias, *t_span)
    hok = hv & win
    herr = (hil - truth.speed(t_ias)) / m["vmax"] * 100.0
    roi = res.meta.roi
    roi_d = float(np.hypot(roi.center_x - truth.csv.outer_x.mean(), roi.center_y - truth.csv.outer_y.mean()))
    # decoder timestamps vs truth (the product reads the real pts)
    t_dec = np.array([f.t_s for f in res.frames])
    dt_max = float(np.abs(t_dec - truth.csv.t_s[idx]).max())
    row = Row(
        video=case.name, method=method, frames=len(res.frames), ias_rms=m["ias_rms"], ias_max=m["ias_max"],
        valid=m["valid"], ang_rms=m["ang_rms"], offset=m["offset"], flips=m["flips"],
        hil_rms=float(np.sqrt(np.mean(herr[hok] ** 2))) if hok.any() else np.nan,
        hil_valid=float(hok.sum() / max(win.sum(), 1)), wobble=truth.wobble_px, roi=roi_d,
        fps=len(res.frames) / max(res.meta.elapsed_s, 1e-9),
        hil_possible=int((win & (np.abs(truth.speed(t_ias)) * np.median(np.diff(t_ias)) <= 0.25)).sum()),
    )
    row.diag = product_diag(res, m, truth, dt_max)
    return row


def _runs(mask: np.ndarray, limit: int = 6) -> list:
    """``[first, last]`` index pairs of the True runs of ``mask`` (at most ``limit``)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    starts, ends = np.r_[idx[0], idx[cut + 1]], np.r_[idx[cut], idx[-1]]
    return [[int(a), int(b)] for a, b in list(zip(starts, ends))[:limit]]


def product_diag(res, m: dict, truth: Truth, dt_max: float) -> dict:
    """What a tracker owner needs to see for a failing row."""
    flags = Counter(fl for f in res.frames for fl in f.flags)
    d = dict(flags=dict(flags), n_flagged=res.meta.n_flagged, pts_err_max_s=dt_max,
             hilbert_wobble_px=getattr(res.meta, "hilbert_wobble_px", None),
             hilbert_noise_px=getattr(res.meta, "hilbert_noise_px", None))

    def frame_info(k):
        f = res.frames[k]
        ae = m["ang_err"][k]
        v = float(truth.speed(f.t_s))
        return dict(i=f.index, t=round(f.t_s, 3), true_rev_s=round(v, 2),
                    true_deg_frame=round(v * 360.0 / truth.config.fps, 1),
                    ang_err_deg=None if not np.isfinite(ae) else round(float(ae - m["offset_raw"]), 1),
                    fit_outer=_r(f.fitness.outer), fit_inner=_r(f.fitness.inner), fit_logo=_r(f.fitness.logo),
                    margin=_r(f.fitness.logo_margin, 4), flags=f.flags)

    d["flips"] = [frame_info(k) for k in m["flip_frames"][:8]]
    err, ok = m["ias_err"], m["ias_ok"]
    if ok.any():
        k = int(np.flatnonzero(ok)[np.argmax(np.abs(err[ok]))])
        d["worst_ias"] = dict(frame_info(k), ias_err_pct=round(float(err[k]), 3))
    lost = np.array(["logo_lost" in f.flags for f in res.frames])
    d["logo_lost_runs"] = _runs(lost)
    fit_i = _arr(f.fitness.inner for f in res.frames)
    marg = _arr(f.fitness.logo_margin for f in res.frames)
    d["fit_inner_min"] = _r(np.nanmin(fit_i)) if np.isfinite(fit_i).any() else None
    d["fit_inner_med"] = _r(np.nanmedian(fit_i)) if np.isfinite(fit_i).any() else None
    d["margin_med"] = _r(np.nanmedian(marg), 4) if np.isfinite(marg).any() else None
    return d


def _r(v, nd=3):
    return None if v is None or not np.isfinite(v) else round(float(v), nd)


def baseline_row(case: Case, truth: Truth, bl, method: str = "baseline") -> Row:
    n = bl.t_s.size
    t_span = (float(truth.csv.t_s[0]), float(truth.csv.t_s[n - 1]))
    # the baseline measures the turn since its first frame: its offset is ~ -angle0
    m = series_metrics(truth, bl.t_s, bl.rev_per_s, bl.t_s, bl.angle_rad, t_span)
    row = Row(video=case.name, method=method, frames=n, ias_rms=m["ias_rms"], ias_max=m["ias_max"],
              valid=m["valid"], ang_rms=m["ang_rms"], offset=m["offset"], flips=m["flips"],
              fps=n / max(bl.elapsed_s, 1e-9))
    row.diag = dict(flip_frames=m["flip_frames"][:8], peak_min=_r(float(bl.peak.min())),
                    peak_med=_r(float(np.median(bl.peak))))
    return row


def judge(row: Row, ref: Row | None) -> None:
    why = []
    if not np.isfinite(row.ias_rms) or row.ias_rms > TARGET_IAS_RMS:
        why.append("ias_rms")
    if not np.isfinite(row.ias_max) or row.ias_max > TARGET_IAS_MAX:
        why.append("ias_max")
    if row.flips:
        why.append("flips")
    if row.method != "baseline" and not row.method.startswith("baseline"):
        if not np.isfinite(row.roi) or row.roi > TARGET_ROI_PX:
            why.append("roi")
        # Hilbert: where it says valid it must be right; it must say valid
        # somewhere when the video turns at most a quarter turn per frame
        if row.wobble >= HIL_MIN_WOBBLE_PX:
            if np.isfinite(row.hil_rms) and row.hil_rms > TARGET_HIL_RMS:
                why.append("hilbert")
            elif not np.isfinite(row.hil_rms) and row.hil_possible > 0:
                why.append("hilbert_invalid")
        if ref is not None and np.isfinite(ref.ias_rms) and not (row.ias_rms <= ref.ias_rms):
            why.append("worse_than_baseline")
    row.why = why
    row.verdict = "FAIL" if why else "PASS"


# --- table --------------------------------------------------------------------

COLS = [("video", 22, "s"), ("method", 12, "s"), ("frames", 6, "d"), ("ias_rms%", 8, ".3f"), ("ias_max%", 8, ".3f"),
        ("valid", 5, ".2f"), ("ang_rms°", 8, ".3f"), ("offset°", 8, ".1f"), ("flips", 5, "d"),
        ("hil_rms%", 8, ".3f"), ("wob_px", 6, ".2f"), ("roi_px", 6, ".2f"), ("fps", 6, ".1f"), ("", 4, "s"),
        ("failed", 0, "s")]


def header() -> str:
    return " ".join(f"{n:>{w}}" if f != "s" or n in ("",) else f"{n:<{w}}" for n, w, f in COLS).rstrip()


def fmt(row: Row) -> str:
    vals = [row.video, row.method, row.frames, row.ias_rms, row.ias_max, row.valid, row.ang_rms, row.offset,
            row.flips, row.hil_rms, row.wobble, row.roi, row.fps, row.verdict, ",".join(row.why)]
    out = []
    for (_, w, f), v in zip(COLS, vals):
        if f == "s":
            out.append(f"{v:<{w}}")
        elif isinstance(v, float) and not np.isfinite(v):
            out.append(f"{'-':>{w}}")
        else:
            out.append(f"{v:>{w}{f}}")
    return " ".join(out).rstrip()


def describe(case: Case, cfg: synth.SynthConfig, truth: Truth) -> str:
    return (f"{case.name}: preset={case.preset} {cfg.width}x{cfg.height} {cfg.fps:g} fps {cfg.seconds:g} s "
            f"profile={cfg.profile} max={cfg.max_rev_per_s:g} rev/s dir={cfg.direction:+d} "
            f"readout={truth.readout_s * 1e3:.1f} ms exposure={cfg.exposure_s * 1e3:.1f} ms "
            f"wobble={truth.wobble_px:.2f} px logo={cfg.logo_contrast:g} frames={truth.csv.t_s.size}")


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_case(case: Case, out_dir: str, keep: bool, paper_frames: int | None,
             workers: int = WORKERS) -> tuple[list[Row], str]:
    path = os.path.join(out_dir, case.name + ".mp4")
    cfg = synth.preset(case.preset, **case.overrides)
    t0 = time.perf_counter()
    synth.render_video(path, cfg)
    log(f"[{case.name}] rendered in {time.perf_counter() - t0:.1f} s")
    truth = load_truth(path, cfg)
    desc = describe(case, cfg, truth)
    rows: list[Row] = []
    try:
        r_in = truth.r_inner_px
        cx, cy = float(truth.csv.inner_x[0]), float(truth.csv.inner_y[0])
        bl = track_baseline(path, cx, cy, 0.3 * r_in, 0.9 * r_in, readout_s=truth.readout_s)
        base = baseline_row(case, truth, bl)
        judge(base, None)
        log(f"[{case.name}] baseline {bl.elapsed_s:.1f} s")

        # (the camera is known: a global shutter is told as such, 0 would mean an unknown readout)
        res = track_video(path, TrackParams(profile="fast", readout_s=max(truth.readout_s, 1e-6)), workers=workers)
        fast = product_row(case, truth, res, "fast")
        judge(fast, base)
        log(f"[{case.name}] fast {res.meta.elapsed_s:.1f} s")
        rows += [fast, base]

        if case.paper:
            n = truth.csv.t_s.size if not paper_frames else min(paper_frames, truth.csv.t_s.size)
            res_p = track_video(path, TrackParams(profile="paper", readout_s=max(truth.readout_s, 1e-6)), workers=workers,
                                max_frames=n)
            label = "paper" if n == truth.csv.t_s.size else f"paper[:{n}]"
            paper = product_row(case, truth, res_p, label)
            if n < truth.csv.t_s.size:
                bl_p = track_baseline(path, cx, cy, 0.3 * r_in, 0.9 * r_in, readout_s=truth.readout_s, max_frames=n)
                base_p = baseline_row(case, truth, bl_p, f"baseline[:{n}]")
                judge(base_p, None)
                fast_p = fast_span_row(case, truth, res, n)
                judge(fast_p, base_p)
                judge(paper, base_p)
                rows += [paper, fast_p, base_p]
            else:
                judge(paper, base)
                rows.append(paper)
            log(f"[{case.name}] paper {res_p.meta.elapsed_s:.1f} s for {n} frames")
    finally:
        if not keep:
            for p in (path, path + ".truth.csv"):
                if os.path.exists(p):
                    os.remove(p)
    return rows, desc


def fast_span_row(case: Case, truth: Truth, res, n: int) -> Row:
    """The full fast run scored on the paper run's span (same edges), for a like-for-like row."""
    sub = res.model_copy(deep=True)
    sub.frames = sub.frames[:n]
    for key in ("t_s", "rev_per_s", "rpm", "valid"):
        setattr(sub.ias, key, getattr(sub.ias, key)[:n])
    for meth in (sub.ias.methods.differencing, sub.ias.methods.hilbert):
        meth.rev_per_s = meth.rev_per_s[:n]
        meth.valid = None if meth.valid is None else meth.valid[:n]
    sub.meta.elapsed_s = res.meta.elapsed_s * n / max(len(res.frames), 1)
    return product_row(case, truth, sub, f"fast[:{n}]")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a == "--appearance" or a.startswith("--appearance=") for a in argv):
        # the seeded appearance family (bench/track_family.py): --appearance random --draws 30 --seed-base 1000
        import track_family

        return track_family.main(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="reduced set: 720p only, 6 s clips")
    ap.add_argument("--out", help="directory for the rendered videos (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the rendered videos and truth files")
    ap.add_argument("--paper-frames", type=int, default=None,
                    help="track only the first N frames with profile=paper (default: the whole video)")
    ap.add_argument("--only", action="append", help="run only the videos whose name contains this (repeatable)")
    ap.add_argument("--json", help="also write all rows (with diagnostics) to this file")
    ap.add_argument("--workers", type=int, default=WORKERS,
                    help=f"track_video workers (default {WORKERS}; 1 tracks in one process, no chunks)")
    args = ap.parse_args(argv)
    if args.paper_frames is not None and args.paper_frames < 8:
        ap.error("--paper-frames must be >= 8")
    if args.workers < 1:
        ap.error("--workers must be >= 1")

    todo = cases(args.quick)
    if args.only:
        todo = [c for c in todo if any(s in c.name for s in args.only)]
        if not todo:
            ap.error("no video matches --only")
    tmp = None
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        out_dir = args.out
    else:
        out_dir = tmp = tempfile.mkdtemp(prefix="track_accuracy_")
    keep = args.keep
    t_start = time.perf_counter()
    rows: list[Row] = []
    descs: list[str] = []
    try:
        for case in todo:
            r, desc = run_case(case, out_dir, keep, args.paper_frames, args.workers)
            rows += r
            descs.append(desc)
            for row in r:
                log(fmt(row))
    finally:
        if tmp is not None and not keep:
            shutil.rmtree(tmp, ignore_errors=True)

    print(f"Engine: {engine_revision()}; track_video workers={args.workers}")
    print("Videos:")
    for d in descs:
        print("  " + d)
    print()
    print(header())
    for row in rows:
        print(fmt(row))
    print()
    fails = [r for r in rows if r.verdict == "FAIL"]
    print("Diagnostics of FAIL rows:" if fails else "No FAIL rows.")
    for r in fails:
        print(f"  {r.video} / {r.method}: failed {', '.join(r.why)}")
        print("    " + json.dumps(r.diag, default=_json_default))
    print()
    print("Summary:")
    for meth in sorted({r.method.split("[")[0] for r in rows}):
        sel = [r for r in rows if r.method.split("[")[0] == meth]
        n_pass = sum(r.verdict == "PASS" for r in sel)
        med = np.nanmedian([r.ias_rms for r in sel]) if sel else np.nan
        print(f"  {meth:<9} {n_pass}/{len(sel)} PASS, median IAS RMS {med:.3f} %, "
              f"median angle RMS {np.nanmedian([r.ang_rms for r in sel]):.3f} deg, "
              f"flips {sum(r.flips for r in sel)}")
    crit = Counter(w for r in rows if r.method.startswith("fast") for w in r.why)
    if crit:
        print("  fast failures by criterion: " + ", ".join(f"{k} {v}" for k, v in crit.most_common()))
    print(f"  targets: IAS RMS <= {TARGET_IAS_RMS} %, max <= {TARGET_IAS_MAX} %, 0 flips, auto-ROI <= {TARGET_ROI_PX} px, "
          f"Hilbert RMS <= {TARGET_HIL_RMS} % where wobble >= {HIL_MIN_WOBBLE_PX} px, fast/paper IAS RMS <= baseline")
    print(f"  wall time {time.perf_counter() - t_start:.0f} s" + (f"; videos kept in {out_dir}" if keep else ""))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{k: v for k, v in r.__dict__.items()} for r in rows], fh, indent=1, default=_json_default)
    return 1 if any(r.verdict == "FAIL" and not r.method.startswith("baseline") for r in rows) else 0


def engine_revision() -> str:
    """Commit of the checkout and whether engine/ has uncommitted changes (others may edit it)."""
    import subprocess

    root = os.path.dirname(HERE)
    try:
        rev = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--", "engine"], capture_output=True,
                               text=True, timeout=10).stdout.split("\n")
    except (OSError, subprocess.SubprocessError):
        return "unknown (no git)"
    changed = sorted(line[3:] for line in dirty if line.strip())
    return (rev or "unknown") + (f" + uncommitted {', '.join(changed)}" if changed else " (clean)")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
