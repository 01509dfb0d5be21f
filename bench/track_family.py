"""Tracking accuracy and honesty on a seeded FAMILY of looks, next to the non-GA baseline.

``python bench/track_accuracy.py --appearance random --draws 30 [--seed-base 1000]``
(or this script directly with the same flags). Each draw renders a 6 s video
whose appearance (``engine.synth.appearance.random_appearance(seed)``) and
motion (profile, speed, direction, frame rate) are drawn from its seed; the
fast tracker and the angular-correlation baseline run on the same file.
``--shake-px PX`` films every draw hand-held (the renderer's camera shake, RMS px).
``--no-readout`` tracks without the rolling-shutter readout time (as a user who does not know it).

Tune on seeds 0-99, report on seeds 1000+ (``--seed-base``): a parameter
changed for one draw does not show up as a better report.

Per draw: verdict, valid fraction, IAS RMS of the valid samples (% of the top
speed, first and last second left out), and **lies**: valid samples more than
2 % off, counted two ways (of the true speed with a floor of 5 % of the top
speed; of the top speed). Then the must-be-unusable cases (noise, black,
static, round hub without a screw, and the real clips in
``../shared/real-videos``): verdict, valid fraction, reasons.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

from engine.synth import video as synth
from engine.synth.appearance import appearance_preset, radii_px, random_appearance
from engine.tacho.baseline import track_baseline
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video

HERE = os.path.dirname(os.path.abspath(__file__))
REAL = os.path.normpath(os.path.join(HERE, "..", "..", "shared", "real-videos"))
PROFILES = ("runup", "steady", "rundown", "stopstart", "constant")
SECONDS = 6.0
LIE_REL = 0.02


def draw_config(seed: int, appearance: str) -> synth.SynthConfig:
    """The seeded motion and look of one draw."""
    rng = np.random.default_rng([seed, 31337])
    profile = PROFILES[seed % len(PROFILES)]
    fps = float(rng.choice([30.0, 30.0, 60.0]))
    height = int(rng.choice([720, 720, 1080]))
    look = random_appearance(seed) if appearance == "random" else appearance_preset(appearance)
    return synth.preset(
        "phone", width=height * 16 // 9, height=height, fps=fps, seconds=SECONDS, profile=profile,
        max_rev_per_s=float(np.round(rng.uniform(2.0, 12.0), 2)), direction=int(rng.choice([1, -1])),
        seed=seed, appearance=look,
    )


def _arr(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def judge(t: np.ndarray, v: np.ndarray, valid: np.ndarray, truth_v: np.ndarray) -> dict:
    """RMS of the valid samples (inner span) and lies over all samples."""
    top = float(np.max(np.abs(truth_v)))
    inner = (t > t[0] + 1.0) & (t < t[-1] - 1.0)
    err = v - truth_v
    ok = valid & np.isfinite(v)
    sel = ok & inner
    rms = float(100 * np.sqrt(np.mean(err[sel] ** 2)) / top) if sel.any() else np.nan
    with np.errstate(invalid="ignore"):
        lie_rel = ok & (np.abs(err) > LIE_REL * np.maximum(np.abs(truth_v), 0.05 * top))
        lie_top = ok & (np.abs(err) > LIE_REL * top)
    return dict(rms=rms, lies_rel=int(lie_rel.sum()), lies_top=int(lie_top.sum()),
                valid=float(ok.mean()), top=top)


def run_draw(seed: int, appearance: str, out_dir: str, workers: int, method: str = "hex",
             shake_px: float = 0.0, readout: bool = True) -> dict:
    cfg = draw_config(seed, appearance)
    if shake_px:
        cfg = cfg.model_copy(update=dict(shake_px=shake_px))
    path = os.path.join(out_dir, f"draw{seed}.mp4")
    synth.render_video(path, cfg)
    sp = synth.scene_params(cfg)
    res = track_video(path, TrackParams(readout_s=sp.readout_s if readout else 0.0, method=method), workers=workers)
    t = np.asarray(res.ias.t_s, float)
    row = judge(t, _arr(res.ias.rev_per_s), np.asarray(res.ias.valid, bool), sp.profile.rev_per_s(t))
    row.update(seed=seed, profile=cfg.profile, fps=cfg.fps, height=cfg.height, top=row["top"],
               verdict=res.meta.quality.verdict, reasons=res.meta.quality.reasons,
               search=getattr(res.meta, "search", None), elapsed=res.meta.elapsed_s)
    # the baseline with the true centre and head radius (it has no ROI finder of its own)
    csv = synth.read_truth(path + ".truth.csv")
    r_in = radii_px(cfg.appearance, cfg.height)["head_radius_px"]
    bl = track_baseline(path, float(csv.inner_x[0]), float(csv.inner_y[0]), 0.3 * r_in, 0.9 * r_in,
                        readout_s=sp.readout_s)
    b = judge(bl.t_s, bl.rev_per_s, np.isfinite(bl.rev_per_s), sp.profile.rev_per_s(bl.t_s))
    row["baseline_rms"] = b["rms"]
    for p in (path, path + ".truth.csv", path[:-4] + ".appearance.json", path + ".appearance.json"):
        if os.path.exists(p):
            os.remove(p)
    return row


def must_be_unusable(out_dir: str, workers: int, method: str = "hex") -> list[tuple[str, object]]:
    cases = []
    for scene in ("noise", "black", "static", "round_hub"):
        cfg = synth.preset("phone", width=1280, height=720, seconds=4.0, seed=5, scene=scene)
        path = os.path.join(out_dir, f"{scene}.mp4")
        synth.render_video(path, cfg)
        cases.append((scene, path))
    if os.path.isdir(REAL):
        cases += [(f"real:{n}", os.path.join(REAL, n)) for n in sorted(os.listdir(REAL)) if n.endswith(".mp4")]
    out = []
    for name, path in cases:
        try:
            res = track_video(path, TrackParams(method=method), workers=workers)
            q = res.meta.quality
            out.append((name, f"{q.verdict:9s} valid {100 * float(np.mean(res.ias.valid)):5.1f} %  {q.reasons[:2]}"))
        except Exception as exc:  # a crash is a finding here, not the end of the bench
            out.append((name, f"ERROR {type(exc).__name__}: {exc}"))
    return out


def _summary(rows, scored, base) -> None:
    # (a draw without a speed scores inf: the 90th percentile is a draw's own figure, not a blend of two
    # that would read nan between two infs)
    print(f"fast     IAS RMS (valid samples): median {np.median(scored):.3f} %, p90 {np.percentile(scored, 90, method='higher'):.3f} %, "
          f"worst {np.max(scored):.3f} %, <= 0.3 %: {np.mean(scored <= 0.3) * 100:.0f} % of draws; "
          f"median valid fraction {np.median([r['valid'] for r in rows]):.2f}")
    print(f"baseline IAS RMS: median {np.nanmedian(base):.3f} %, p90 {np.nanpercentile(base, 90):.3f} %")
    print(f"lies (valid samples > 2 % off): of the true speed (floor 5 % of top) {sum(r['lies_rel'] for r in rows)}, "
          f"of the top speed {sum(r['lies_top'] for r in rows)}; draws with lies "
          f"{sum(1 for r in rows if r['lies_rel'])}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--appearance", default="random", help="random, or an appearance preset name")
    ap.add_argument("--draws", type=int, default=30)
    ap.add_argument("--seed-base", type=int, default=1000, help="first seed (tune on 0-99, report on 1000+)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--method", default="hex", choices=("hex", "polar", "auto"))
    ap.add_argument("--no-unusable", action="store_true", help="skip the must-be-unusable cases")
    ap.add_argument("--shake-px", type=float, default=0.0, help="hand-held camera shake on every draw (RMS px)")
    ap.add_argument("--no-readout", action="store_true", help="track without the readout time (the user does not know it)")
    args = ap.parse_args(argv)
    out_dir = tempfile.mkdtemp(prefix="track_family_")
    t0 = time.perf_counter()
    rows = []
    try:
        for k in range(args.draws):
            seed = args.seed_base + k
            try:
                row = run_draw(seed, args.appearance, out_dir, args.workers, args.method, args.shake_px,
                               readout=not args.no_readout)
            except Exception as exc:
                row = dict(seed=seed, verdict="ERROR", reasons=[f"{type(exc).__name__}: {exc}"], rms=np.nan,
                           lies_rel=0, lies_top=0, valid=0.0, baseline_rms=np.nan, profile="?", fps=0, height=0)
            rows.append(row)
            print(f"seed {row['seed']:5d} {row['profile']:9s} {row['height']:4d}p{row['fps']:3.0f} "
                  f"{row['verdict']:9s} valid {row['valid']:.2f} rms {row['rms']:7.3f} % "
                  f"(baseline {row['baseline_rms']:7.3f} %) lies {row['lies_rel']}/{row['lies_top']} "
                  f"{(row.get('search') or {}).get('outer', '')}{'/head-only' if (row.get('search') or {}).get('head_only') else ''} "
                  f"{row['reasons'][:1]}", flush=True)
        unusable = [] if args.no_unusable else must_be_unusable(out_dir, args.workers, args.method)
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
    rms = np.array([r["rms"] for r in rows], float)
    base = np.array([r["baseline_rms"] for r in rows], float)
    scored = np.where(np.isfinite(rms), rms, np.inf)  # no valid sample: counts as a miss, not as a lie
    print()
    print(f"appearance={args.appearance} draws={args.draws} seeds {args.seed_base}..{args.seed_base + args.draws - 1}"
          f"{f' shake {args.shake_px:g} px' if args.shake_px else ''}{' without readout_s' if args.no_readout else ''}")
    verdicts = {v: sum(r["verdict"] == v for r in rows) for v in ("good", "degraded", "unusable", "ERROR")}
    print("verdicts: " + ", ".join(f"{k} {v}" for k, v in verdicts.items()))
    if rows:  # (--draws 0: only the must-be-unusable cases)
        _summary(rows, scored, base)
    if unusable:
        print("must be unusable:")
        for name, line in unusable:
            print(f"  {name:32s} {line}")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
