"""Reproducible by construction: the same file, seed and settings give the same track (every kernel
bit for bit, the parent's sums to within an ulp), with a cold or a warm numba kernel cache and with 1 or 2 workers, on a video where the tracker
is lost as well as on one where it converges.

A converged track hides both old breaks (its warm starts snap to the same grid points), so the
video that matters here is the lost one: there any last-bit difference in a kernel, or a chunk
that starts elsewhere, grows into a different track. Before the fix, a lost video differed by
55 % RMS of its top speed between a cold and a warm cache, and by 102 % between 1 and 2 workers.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# small chunks, so that a 3 s video is tracked as 4 chunks (each after its warm-up) and
# 2 workers share them out: the pool path with more chunks than workers
CHUNK_FRAMES = 30

_RUN = r"""
import json, sys
import numpy as np
from engine.tacho import kernels, pipeline
from engine.tacho.ga import GAConfig
from engine.tacho.models import TrackParams
from engine.tacho.templates import band_grid, logo_grid

kernels.warm()  # the band GA compiled first, as on a pool worker; with fastmath that made the cache differ
# the kernels on fixed inputs, as bits
rng = np.random.default_rng(0)
img = rng.random((127, 127)).astype(np.float32)
g, lg = band_grid(19, 3, 2, 0.5), logo_grid()
lo, hi = np.array([58.0, 58, 30, 0.0]), np.array([68.0, 68, 45, 1.0])
x, c, _ = kernels.ga_band(img, lo, hi, np.random.default_rng(1), GAConfig(16, generations=6), 0.2, g)
xr, cr, _ = kernels.refine_band(img, x, (hi - lo) * 0.05, lo, hi, 3, 0.5, 0.2, g)
llo, lhi = np.array([1.5, 8, 0.35, 10, -0.14]), np.array([3.5, 22, 0.65, 30, 0.14])
xl, cl, _ = kernels.ga_logo(img, llo, lhi, np.random.default_rng(2), GAConfig(8, generations=3), (63.0, 64.0),
                            0.7, lg, 0.3, 900.0)
s = kernels.band_scores(img, rng.uniform(lo, hi, (40, 4)), 0.2, g)
a, k = kernels.logo_sums(img, (63.0, 64.0), 0.7, rng.uniform(llo, lhi, (40, 5)), lg)
res = {"kernels": [float(v).hex() for v in [*x, c, *xr, cr, *xl, cl, *s, *a, *k]]}

pipeline.CHUNK_FRAMES = int(sys.argv[1])
workers, out = int(sys.argv[2]), sys.argv[3]
for path in sys.argv[4:]:
    r = pipeline.track_video(path, PARAMS, workers=workers)
    r.meta.elapsed_s = 0.0
    res[path] = json.loads(r.model_dump_json())
json.dump(res, open(out, "w"))
""".replace("PARAMS", "TrackParams(method=\"hex\", seed=3, readout_s=0.02)")


def _track(paths: list[str], workers: int, cache_dir: str, out: str) -> dict:
    """``track_video`` of each path in a fresh interpreter whose numba cache is ``cache_dir``."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir, "PYTHONPATH": ROOT}
    subprocess.run([sys.executable, "-c", _RUN, str(CHUNK_FRAMES), str(workers), out, *paths], env=env, cwd=ROOT,
                   check=True, timeout=300)
    with open(out) as fh:
        return json.load(fh)


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> dict[str, str]:
    """A normal 3 s 720p phone render, and a 3 s 720p video of moving noise where the tracker is lost."""
    import cv2

    from engine.synth.video import preset, render_video

    d = tmp_path_factory.mktemp("repro")
    normal = str(d / "normal.mp4")
    render_video(normal, preset("phone", width=1280, height=720, seconds=3.0, seed=4))
    lost = str(d / "lost.mp4")
    rng = np.random.default_rng(0)
    w = cv2.VideoWriter(lost, cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (1280, 720))
    for _ in range(90):
        z = cv2.GaussianBlur(rng.random((180, 320)).astype(np.float32), (0, 0), 1.5)
        z = cv2.resize(z, (1280, 720))
        img = (np.clip((z - z.mean()) * 4.0 + 0.5, 0.0, 1.0) * 255).astype(np.uint8)
        w.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    w.release()
    return {"normal": normal, "lost": lost}


@pytest.fixture(scope="module")
def runs(clips, tmp_path_factory) -> dict[str, dict]:
    """Both clips tracked with a cold (empty) kernel cache, again with it warm (1 worker, fresh
    interpreters), and in this process with 2 workers (whatever this environment's cache holds)."""
    from engine.tacho import pipeline
    from engine.tacho.models import TrackParams

    d = tmp_path_factory.mktemp("runs")
    cache = str(d / "numba-cache")
    os.makedirs(cache)
    paths = [clips["lost"], clips["normal"]]
    out = {"cold cache, 1 worker": _track(paths, 1, cache, str(d / "cold.json"))}
    assert any(f.endswith(".nbi") for _, _, fs in os.walk(cache) for f in fs)  # the cold run filled the cache
    out["warm cache, 1 worker"] = _track(paths, 1, cache, str(d / "warm.json"))
    two = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "CHUNK_FRAMES", CHUNK_FRAMES)
        assert len(pipeline.chunk_bounds(90)) == 4  # more chunks than workers
        for path in paths:
            r = pipeline.track_video(path, TrackParams(method="hex", seed=3, readout_s=0.02), workers=2)
            r.meta.elapsed_s = 0.0
            two[path] = json.loads(r.model_dump_json())
    out["2 workers"] = two
    return out


def _series(res: dict):
    rev = np.array([np.nan if v is None else v for v in res["ias"]["methods"]["differencing"]["rev_per_s"]])
    ang = np.array([np.nan if f["angle_rad"] is None else f["angle_rad"] for f in res["frames"]])
    return rev, ang


def _assert_same_track(a: dict, b: dict, what: str) -> None:
    rev_a, ang_a = _series(a)
    rev_b, ang_b = _series(b)
    assert len(a["frames"]) == len(b["frames"]), what
    top = max(np.nanmax(np.abs(rev_a), initial=0.0), np.nanmax(np.abs(rev_b), initial=0.0), 1e-9)
    d = rev_a - rev_b
    both = np.isfinite(d)
    rms = float(np.sqrt(np.mean(d[both] ** 2))) if both.any() else 0.0
    assert np.array_equal(np.isnan(rev_a), np.isnan(rev_b)), what
    assert rms <= 5e-4 * top, f"{what}: speeds {100 * rms / top:.3g} % RMS of the top speed apart"
    # equal to the last bits but one: numpy's SIMD reductions can round a sum by one ulp
    # differently with the array's alignment in memory, which differs between a fresh
    # interpreter and a long-lived one (seen once in a full run: 6e-13 deg on a lost track);
    # a difference that grows (a kernel, a chunk boundary) is many orders above this
    assert np.allclose(ang_a, ang_b, rtol=1e-12, atol=1e-12, equal_nan=True), \
        f"{what}: angles up to {np.degrees(np.nanmax(np.abs(ang_a - ang_b))):.3g} deg apart"
    diff = _first_difference(a, b)
    assert diff is None, f"{what}: the results differ at {diff}"  # every fit, fitness, flag and speed


def _first_difference(a, b, path="result"):
    """Where two JSON results differ (floats to 1e-12 relative), or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return f"{path} keys"
        return next((d for k in a if (d := _first_difference(a[k], b[k], f"{path}.{k}")) is not None), None)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path} length"
        return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := _first_difference(x, y, f"{path}[{i}]")) is not None),
                    None)
    if isinstance(a, float) and isinstance(b, float):
        return None if math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12) or (a != a and b != b) else f"{path}: {a!r} != {b!r}"
    return None if a == b else f"{path}: {a!r} != {b!r}"


@pytest.mark.parametrize("clip", ["lost", "normal"])
def test_cold_or_warm_cache_and_1_or_2_workers_give_the_same_track(runs, clips, clip):
    path = clips[clip]
    ref = runs["cold cache, 1 worker"][path]
    for name, run in runs.items():
        _assert_same_track(ref, run[path], f"{clip}: cold cache, 1 worker vs {name}")


def test_the_lost_video_is_lost(runs, clips):
    # what makes the test above sharp: the fits do not converge on it (the normal render's do)
    fit = {k: np.array([f["fitness"]["inner"] for f in runs["cold cache, 1 worker"][clips[k]]["frames"]], float)
           for k in ("lost", "normal")}
    assert np.median(fit["lost"]) < np.median(fit["normal"]) - 0.1, {k: float(np.median(v)) for k, v in fit.items()}


def test_kernels_give_the_same_bits_compiled_or_loaded_from_the_cache(runs):
    """The kernels compiled in the cold interpreter and loaded from the cache in the warm one agree to the bit.

    With fastmath, the band GA compiled first (``warm()``, as a pool worker does) and then loaded from the
    cache scored 1 ulp off the freshly compiled one; a lost track grows that into another track.
    """
    assert runs["cold cache, 1 worker"]["kernels"] == runs["warm cache, 1 worker"]["kernels"]
