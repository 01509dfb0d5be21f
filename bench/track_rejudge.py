"""Re-judge the seeded family offline: track each draw once, then re-run only the parent's assembly.

``python bench/track_rejudge.py --draws 40 --seed-base 0 --cache /tmp/rejudge``

The first run renders each draw (as ``bench/track_family.py`` does), tracks it
with the workers and keeps what they send back (the per-frame records) in
``--cache``; later runs load the records and call
``engine.tacho.pipeline.assemble_result`` on them, which is where the angle is
resolved and every sample is judged. A change to the checks (engine/tacho/
quality.py, the assembly) is then measured on 40 draws in seconds instead of
minutes. A change to what the workers compute needs ``--fresh``.

Prints per draw the verdict, valid fraction, RMS of the valid samples, the RMS
of *all* samples (how good the track is, judged or not) and lies, then the
family summary as track_family.py does. Tune on seeds 0-99 only.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import track_family as fam  # noqa: E402

from engine.synth import video as synth  # noqa: E402
from engine.tacho import pipeline  # noqa: E402
from engine.tacho.models import TrackParams  # noqa: E402


def _records(seed: int, cache: str, workers: int, fresh: bool) -> dict:
    """The draw's records and what assembly needs besides (cached)."""
    path = os.path.join(cache, f"draw{seed}.pkl")
    if os.path.exists(path) and not fresh:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    cfg = fam.draw_config(seed, "random")
    video = os.path.join(cache, f"draw{seed}.mp4")
    synth.render_video(video, cfg)
    sp = synth.scene_params(cfg)
    got = {}
    inner = pipeline.assemble_result

    def capture(records, info, crop, params, unusable_because=None):
        got.update(records=records, info=info, crop=crop, params=params, unusable_because=unusable_because)
        return inner(records, info, crop, params, unusable_because)

    pipeline.assemble_result = capture
    try:
        res = pipeline.track_video(video, TrackParams(readout_s=sp.readout_s, method="hex"), workers=workers)
    finally:
        pipeline.assemble_result = inner
    got.update(profile=cfg.profile, fps=cfg.fps, height=cfg.height, search=res.meta.search)
    for p in (video, video + ".truth.csv", video[:-4] + ".appearance.json", video + ".appearance.json"):
        if os.path.exists(p):
            os.remove(p)
    with open(path + ".tmp", "wb") as fh:
        pickle.dump(got, fh)
    os.replace(path + ".tmp", path)  # a run stopped half-way leaves no broken cache
    return got


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--seed-base", type=int, default=0)
    ap.add_argument("--cache", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "ordertrack_rejudge"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fresh", action="store_true", help="track again (the workers' code changed)")
    ap.add_argument("--seeds", default="", help="comma-separated seeds instead of the range")
    args = ap.parse_args(argv)
    os.makedirs(args.cache, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",") if s] or list(range(args.seed_base, args.seed_base + args.draws))
    rows = []
    t0 = time.perf_counter()
    for seed in seeds:
        got = _records(seed, args.cache, args.workers, args.fresh)
        res = pipeline.assemble_result(got["records"], got["info"], got["crop"], got["params"],
                                       got["unusable_because"])
        t = np.asarray(res.ias.t_s, float)
        truth = synth.scene_params(fam.draw_config(seed, "random")).profile.rev_per_s(t)
        row = fam.judge(t, fam._arr(res.ias.rev_per_s), np.asarray(res.ias.valid, bool), truth)
        v_all = fam._arr(res.ias.methods.differencing.rev_per_s)
        every = fam.judge(t, v_all, np.isfinite(v_all), truth)
        q = res.meta.quality
        row.update(seed=seed, verdict=q.verdict, all_rms=every["rms"])
        rows.append(row)
        print(f"seed {seed:5d} {got['profile']:9s} {got['height']:4d}p{got['fps']:3.0f} {q.verdict:9s} "
              f"valid {row['valid']:.2f} rms {row['rms']:7.3f} % (all samples {every['rms']:8.3f} %) "
              f"lies {row['lies_rel']}/{row['lies_top']} {q.reasons[:1]}", flush=True)
    rms = np.array([r["rms"] for r in rows], float)
    scored = np.where(np.isfinite(rms), rms, np.inf)
    verdicts = {v: sum(r["verdict"] == v for r in rows) for v in ("good", "degraded", "unusable")}
    print()
    print("verdicts: " + ", ".join(f"{k} {v}" for k, v in verdicts.items()))
    print(f"IAS RMS (valid samples): median {np.median(scored):.3f} %, <= 0.3 %: {np.mean(scored <= 0.3) * 100:.0f} % "
          f"of draws; all-sample RMS <= 0.3 % on {sum(r['all_rms'] <= 0.3 for r in rows)} draws")
    print(f"lies: {sum(r['lies_rel'] for r in rows)} (of the top speed {sum(r['lies_top'] for r in rows)}); "
          f"draws with lies {sum(1 for r in rows if r['lies_rel'])}; {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
