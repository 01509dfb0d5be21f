"""Polar tracking on a seeded FAMILY of rotors without a screw: accuracy, lies and stated aliases.

``python bench/rotor_family.py [--draws 20] [--seed-base 1000] [--method polar|auto] [--shake-px PX]``

Each draw renders a rotor (``scene="round_hub"``: a round hub cap, no screw
head) whose look and motion come from its seed: 3-12 blades, a plain hub, a
paint mark on the hub or a strip of tape on one blade, speeds below and above
the blade-pass aliasing limit (half a blade pitch per frame), exposure blur,
30 or 60 fps, 720p or 1080p, crf 18-32. The tracker (``--method``, default
``polar``) runs on the file; per draw the table gives the verdict, the valid
fraction, the IAS RMS of the valid samples (% of the top speed, first and
last second left out) and **lies** (valid samples more than 2 % off the true
speed, with a floor of 5 % of the top speed). An ambiguous draw (a blade alias
left open) must have no valid sample and the true speed among its
candidates: one candidate within 3 % of the true median speed over the
stretch the candidates describe (``meta.ambiguity.candidates_t_s``): "truth
listed". ``--shake-px`` adds a hand-held camera's shake to every draw;
``--no-readout`` tracks without the readout time (as a user who does not know it).
``--spokes`` gives every draw 16-48 blades instead (a spoked wheel, a gear's teeth, a
fine-bladed impeller); ``--guard`` puts a fan guard (radial wires and rings, fixed)
in front of every rotor; ``--occluder`` something large fixed in front of part of it
(:func:`occluder`: a belt over the rim and leaving it, a bar across it, or a round
thing at its edge), composited onto the rendered frames; ``--dim`` films every draw
in poor light (sensor noise 8-25 grey levels, the scene 30-100 % as bright);
``--from-rest`` runs every rotor up after a rest of 3-8 s (over 1-3 s, then 5 s less
the ramp at its top speed: a machine filmed from standstill). Each leaves the rest of
each draw as it was.

Tune on seeds 0-99, report on seeds 1000+.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import cv2
import numpy as np

from engine.synth import video as synth
from engine.synth.appearance import Appearance
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video

PROFILES = ("steady", "runup", "rundown", "constant", "stopstart")
SECONDS = 5.0
LIE_REL = 0.02


SPOKES = (16, 20, 24, 30, 36, 40, 48)


def draw_config(seed: int, spokes: bool = False, guard: bool = False, dim: bool = False, from_rest: bool = False
                ) -> tuple[synth.SynthConfig, str]:
    """The seeded rotor of one draw, and the name of its marker (``dim``: filmed in poor light, ``from_rest``:
    run up after a long rest; see main's ``--dim`` and ``--from-rest``)."""
    rng = np.random.default_rng([seed, 4242])
    n_blades = int(rng.integers(3, 13))
    if spokes:  # (from a stream of its own: the rest of the draw is unchanged)
        n_blades = int(np.random.default_rng([seed, 991]).choice(SPOKES))
    fps = float(rng.choice([30.0, 30.0, 60.0]))
    height = int(rng.choice([720, 720, 1080]))
    marker = str(rng.choice(["none", "hub_mark", "tape"], p=[0.4, 0.3, 0.3]))
    # below or above the blade-pass limit (half a blade pitch per frame) in equal measure
    limit = fps / (2.0 * n_blades)
    top = float(np.clip(limit * rng.uniform(0.3, 0.9) if rng.random() < 0.5 else limit * rng.uniform(1.2, 4.0),
                        0.5, 14.0))
    look = Appearance(
        n_blades=n_blades,
        blade_lum=float(rng.uniform(0.15, 0.7)), background_lum=float(rng.uniform(0.2, 0.8)),
        hub_lum=float(rng.uniform(0.1, 0.8)),
        blade_texture=float(rng.uniform(0.0, 0.3)), blade_shade=float(rng.uniform(-0.4, 0.4)),
        hub_mark_lum=float(rng.uniform(0.0, 1.0)) if marker == "hub_mark" else None,
        tape_lum=float(rng.uniform(0.8, 1.0)) if marker == "tape" else None,
    )
    if guard:
        g = np.random.default_rng([seed, 4343])
        look = look.model_copy(update=dict(guard_wires=int(g.integers(12, 73)), guard_rings=int(g.integers(2, 11)),
                                           guard_lum=float(g.uniform(0.05, 0.95)),
                                           guard_wire_px=float(g.uniform(1.5, 5.0))))
    cfg = synth.preset(
        "phone", width=height * 16 // 9, height=height, fps=fps, seconds=SECONDS,
        profile=PROFILES[seed % len(PROFILES)], max_rev_per_s=round(top, 2), direction=int(rng.choice([1, -1])),
        seed=seed, scene="round_hub", appearance=look, quality=int(rng.integers(18, 33)),
        exposure_s=float(rng.uniform(0.0005, 0.012)),
        # the renderer's hub wobble is a once-per-revolution feature of its own: off or on at random
        wobble_px=0.0 if rng.random() < 0.5 else None,
    )
    if from_rest:  # (from a stream of its own: the look is unchanged, the motion a run-up after a rest)
        g = np.random.default_rng([seed, 7171])
        still, ramp = float(g.uniform(3.0, 8.0)), float(g.uniform(1.0, 3.0))
        cfg = cfg.model_copy(update=dict(seconds=SECONDS + still, profile="runup",
                                         profile_kw=dict(start_s=still, end_s=still + ramp)))
    if dim:  # (from a stream of its own: the rest of the draw is unchanged)
        g = np.random.default_rng([seed, 6161])
        sigma, light = float(g.uniform(8.0, 25.0)), float(g.uniform(0.3, 1.0))
        a = cfg.appearance
        cfg = cfg.model_copy(update=dict(noise_sigma=sigma, appearance=a.model_copy(update=dict(
            blade_lum=a.blade_lum * light, background_lum=a.background_lum * light, hub_lum=a.hub_lum * light))))
    return cfg, marker


OCCLUDERS = ("belt", "bar", "corner")


def occluder(seed: int, width: int, height: int, center_xy, hub_px: float):
    """Something large fixed in front of part of the rotor, drawn from its own seeded stream: its kind,
    its coverage (float32 ``(height, width)``, 0-1, edges blurred 0.6-2.5 px) and its 8-bit grey (a
    level 5-95 % with a faint blurred texture).

    ``belt``: 8-20 % of its radius wide, round half of a rim (28-45 % of the frame's height) and off it
    along the two tangents, as over a pulley; ``bar``: 0.3-1 hub diameters wide, straight across the
    rotor 30-100 % of that radius from its axis (a bracket, an arm); ``corner``: a disc of 30-60 % of
    the radius centred 70-110 % of it out (a housing, a hand)."""
    g = np.random.default_rng([seed, 5151])
    kind = str(g.choice(OCCLUDERS))
    cx, cy = float(center_xy[0]), float(center_xy[1])
    cover = np.zeros((height, width), np.uint8)
    reach = min(width, height) * float(g.uniform(0.28, 0.45))
    a0 = float(g.uniform(0.0, 2.0 * np.pi))
    far = 4 * max(width, height)

    def pt(v):
        return tuple(int(round(x)) for x in v)

    if kind == "belt":
        w = max(2, int(float(g.uniform(0.08, 0.2)) * reach))
        cv2.ellipse(cover, pt((cx, cy)), (int(reach), int(reach)), float(np.degrees(a0)), 0, 180, 255, w)
        for side in (0.0, np.pi):
            a = a0 + side
            p = np.array([cx + reach * np.cos(a), cy + reach * np.sin(a)])
            tangent = np.array([np.sin(a), -np.cos(a)]) * (1.0 if side == 0.0 else -1.0)
            cv2.line(cover, pt(p), pt(p + far * tangent), 255, w)
    elif kind == "bar":
        w = max(2, int(float(g.uniform(0.15, 0.5)) * 2.0 * hub_px))
        n = np.array([np.cos(a0), np.sin(a0)])
        p = np.array([cx, cy]) + float(g.uniform(0.3, 1.0)) * reach * n
        along = np.array([-n[1], n[0]])
        cv2.line(cover, pt(p - far * along), pt(p + far * along), 255, w)
    else:
        n = np.array([np.cos(a0), np.sin(a0)])
        c = np.array([cx, cy]) + float(g.uniform(0.7, 1.1)) * reach * n
        cv2.circle(cover, pt(c), int(float(g.uniform(0.3, 0.6)) * reach), 255, -1)
    cover = cv2.GaussianBlur(cover, (0, 0), float(g.uniform(0.6, 2.5))).astype(np.float32) / 255.0
    texture = cv2.GaussianBlur(g.normal(0.0, float(g.uniform(0.0, 12.0)), (height, width)).astype(np.float32),
                               (0, 0), 3.0)
    grey = np.clip(float(g.uniform(0.05, 0.95)) * 255.0 + texture, 0.0, 255.0)
    return kind, cover, grey


def render_occluded(path: str, cfg: synth.SynthConfig, seed: int) -> str:
    """Render ``cfg`` with :func:`occluder` composited onto the luma of every frame, lit by the frame's mean
    level (the scene's light drifts); returns the occluder's kind."""
    sp = synth.scene_params(cfg)
    kind, cover, grey = occluder(seed, cfg.width, cfg.height, sp.center_xy, sp.look.hub_1080 * cfg.height / 1080.0)
    h = cfg.height

    def cover_up(_, i420):
        y = i420[:h].astype(np.float32)
        lit = grey * (float(y.mean()) / 128.0)
        i420[:h] = np.clip(np.rint(y + cover * (lit - y)), 0, 255).astype(np.uint8)

    synth.render_video(path, cfg, frame_hook=cover_up)
    return kind


def _arr(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def score(res, truth_rev_per_s) -> dict:
    """A polar result against the truth (``truth_rev_per_s(t_s)``, signed rev/s): its verdict, valid
    fraction, IAS RMS (% of the top speed, the first and last second left out), lies, and for an
    ambiguous result whether the truth is listed and how far the nearest candidate is (%)."""
    t = np.asarray(res.ias.t_s, float)
    truth = truth_rev_per_s(t)
    top = float(np.max(np.abs(truth)))
    valid = np.asarray(res.ias.valid, bool)
    v = _arr(res.ias.rev_per_s)
    ok = valid & np.isfinite(v)
    inner = (t > t[0] + 1.0) & (t < t[-1] - 1.0)
    err = v - truth
    rms = float(100 * np.sqrt(np.mean(err[ok & inner] ** 2)) / top) if (ok & inner).any() else np.nan
    with np.errstate(invalid="ignore"):
        lies = int((ok & (np.abs(err) > LIE_REL * np.maximum(np.abs(truth), 0.05 * top))).sum())
    amb = res.meta.ambiguity
    listed = nearest = None
    if amb and amb["candidates_rpm"]:
        # the candidates are the median speeds of the longest stretch followed without a break
        # (candidates_t_s): the truth is listed when one is within 3 % of the true median speed there
        # (a stop-start's other stretches can sit on other aliases, and the low-passed speed is smeared
        # across the breaks, so the whole measured curve moved by an alias is no test)
        span = amb.get("candidates_t_s") or (float(t[0]), float(t[-1]))
        within = (t >= span[0]) & (t <= span[1])
        true_rpm = 60.0 * float(np.median(truth[within])) if within.any() else np.nan
        # (and how far the nearest is, % of the true speed; of 5 % of the top speed at the least, as the
        # lies' floor: a stretch that is mostly a standstill has a true median near 0 rpm)
        nearest = 100.0 * min(abs(c - true_rpm) for c in amb["candidates_rpm"]) / max(abs(true_rpm),
                                                                                      0.05 * 60.0 * top)
        listed = bool(np.isfinite(true_rpm)) and nearest <= 3.0
    return dict(top=top, verdict=res.meta.quality.verdict, valid=float(valid.mean()), rms=rms, lies=lies,
                ambiguous=bool(amb), listed=listed, nearest=nearest, method=res.meta.method,
                resolved_by=(res.meta.polar or {}).get("resolved_by"), reasons=res.meta.quality.reasons)


def run_draw(seed: int, out_dir: str, method: str, shake_px: float = 0.0, readout: bool = True,
             spokes: bool = False, guard: bool = False, occluded: bool = False, dim: bool = False,
             from_rest: bool = False) -> dict:
    cfg, marker = draw_config(seed, spokes, guard, dim, from_rest)
    if shake_px:
        cfg = cfg.model_copy(update=dict(shake_px=shake_px))
    path = os.path.join(out_dir, f"rotor{seed}.mp4")
    if occluded:
        marker = f"{marker}+{render_occluded(path, cfg, seed)}"
    else:
        synth.render_video(path, cfg)
    sp = synth.scene_params(cfg)
    res = track_video(path, TrackParams(readout_s=sp.readout_s if readout else 0.0, method=method), workers=1)
    scored = score(res, sp.profile.rev_per_s)
    os.remove(path)
    for extra in (path + ".truth.csv", path[:-4] + ".appearance.json", path + ".appearance.json"):
        if os.path.exists(extra):
            os.remove(extra)
    limit = cfg.fps / (2.0 * cfg.appearance.n_blades)
    return dict(seed=seed, blades=cfg.appearance.n_blades, marker=marker, profile=cfg.profile, fps=cfg.fps,
                height=cfg.height, above=scored["top"] > limit, **scored)


def outcome(r) -> str:
    """One draw's scores (:func:`score`, with ``above``) as its line of the table ends."""
    near = "" if r["nearest"] is None else f" (nearest {r['nearest']:.2f} %)"
    how = f"ambiguous, truth {'listed' if r['listed'] else 'NOT listed'}{near}" if r["ambiguous"] else \
        f"resolved by {r['resolved_by']}"
    return (f"top {r['top']:5.2f} rev/s {'above' if r['above'] else 'below'} {r['verdict']:9s} "
            f"valid {r['valid']:.2f} rms {r['rms']:7.3f} % lies {r['lies']} {how}")


def summary(rows) -> None:
    """Print the family's verdicts, RMS over the unambiguous draws, the candidates' listing and the lies."""
    clear = [r for r in rows if not r["ambiguous"] and np.isfinite(r["rms"])]
    rms = np.array([r["rms"] for r in clear])
    amb = [r for r in rows if r["ambiguous"]]
    print("verdicts: " + ", ".join(f"{v} {sum(r['verdict'] == v for r in rows)}"
                                   for v in ("good", "degraded", "unusable")))
    if rms.size:
        print(f"unambiguous with valid samples: {rms.size}; IAS RMS median {np.median(rms):.3f} %, "
              f"p90 {np.percentile(rms, 90):.3f} %, worst {rms.max():.3f} %")
    near = np.array([r["nearest"] for r in amb if r["nearest"] is not None])
    print(f"ambiguous: {len(amb)}, true speed among the candidates in {sum(bool(r['listed']) for r in amb)}, "
          f"valid samples in them {sum(r['valid'] > 0 for r in amb)}"
          + (f"; nearest candidate median {np.median(near):.2f} %, worst {near.max():.2f} % off" if near.size else ""))
    print(f"lies (valid samples > 2 % off): {sum(r['lies'] for r in rows)} in {sum(r['lies'] > 0 for r in rows)} draws")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--seed-base", type=int, default=1000, help="first seed (tune on 0-99, report on 1000+)")
    ap.add_argument("--method", default="polar", choices=("polar", "auto"))
    ap.add_argument("--shake-px", type=float, default=0.0, help="hand-held camera shake on every draw (RMS px)")
    ap.add_argument("--no-readout", action="store_true", help="track without the readout time (the user does not know it)")
    ap.add_argument("--spokes", action="store_true", help="16-48 blades: spoked wheels, gear teeth")
    ap.add_argument("--guard", action="store_true", help="a fan guard (wires fixed in front of the rotor) on every draw")
    ap.add_argument("--dim", action="store_true",
                    help="poor light on every draw: sensor noise 8-25 grey levels, the scene 30-100 %% as bright")
    ap.add_argument("--occluder", action="store_true",
                    help="a belt, a bar or a round thing fixed in front of part of every rotor")
    ap.add_argument("--from-rest", action="store_true",
                    help="every draw run up after a rest of 3-8 s (a machine filmed from standstill)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for seed in range(args.seed_base, args.seed_base + args.draws):
            r = run_draw(seed, d, args.method, args.shake_px, readout=not args.no_readout, spokes=args.spokes,
                         guard=args.guard, occluded=args.occluder, dim=args.dim, from_rest=args.from_rest)
            rows.append(r)
            print(f"seed {r['seed']:5d} {r['blades']:2d} blades {r['marker']:{15 if args.occluder else 8}s} {r['profile']:9s} "
                  f"{r['height']:4d}p {r['fps']:.0f} {outcome(r)}", flush=True)
    print(f"\nrotors={len(rows)} seeds {args.seed_base}..{args.seed_base + args.draws - 1} method={args.method}"
          f"{f' shake {args.shake_px:g} px' if args.shake_px else ''}{' spokes' if args.spokes else ''}"
          f"{' guard' if args.guard else ''}{' occluder' if args.occluder else ''}{' dim' if args.dim else ''}"
          f"{' from rest' if args.from_rest else ''}")
    summary(rows)
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
