"""The compiled scoring loops against their numpy definitions."""

import cv2
import numpy as np

from engine.tacho import kernels
from engine.tacho.templates import band_grid, logo_grid, render_hex_band


def _smooth_image(seed=0, size=191):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((size, size)) > 0.5).astype(np.float32), (0, 0), 2.0)


def test_band_scores_equal_the_numpy_definition():
    img = _smooth_image()
    g = band_grid(n_lam=28, n_in=3, n_out=2, out_fraction=0.5)
    rng = np.random.default_rng(1)
    # candidates inside, and some reaching over the border (replicated)
    P = np.vstack([rng.uniform([80, 80, 40, 0], [110, 110, 60, 1], (16, 4)),
                   [[10.0, 15.0, 40.0, 0.2], [185.0, 180.0, 30.0, 0.9]]])
    fast = kernels.band_scores(img, P, 0.2, g)
    ref = kernels.band_scores_reference(img, P, 0.2, g)
    # cv2.remap rounds bilinear weights to 1/32 px; the kernel does not
    np.testing.assert_allclose(fast, ref, atol=2e-3)
    assert np.corrcoef(fast, ref)[0, 1] > 0.999


def test_band_score_is_one_on_its_own_raster_and_drops_off_it():
    g = band_grid(n_lam=40, n_in=3, n_out=2, out_fraction=0.5)
    x, y, r, th, t = 95.3, 96.8, 50.0, 0.35, 10.0
    band = render_hex_band((191, 191), x, y, r, th, t).astype(np.float32)
    # the tracker scores a filled template: inside the edge 1, outside 0
    from engine.tacho.templates import render_hexagon

    filled = render_hexagon((191, 191), x, y, r, th).astype(np.float32)
    assert band.sum() < filled.sum()
    s = kernels.band_scores(filled, np.array([[x, y, r, th], [x + 4, y, r, th], [x, y, r, th + 0.2]]), t / r, g)
    assert s[0] > 0.97 and s[1] < s[0] - 0.05 and s[2] < s[0] - 0.05


def test_logo_sums_equal_the_numpy_definition():
    img = _smooth_image(2)
    lg = logo_grid()
    rng = np.random.default_rng(3)
    P = rng.uniform([2, 10, 0.4, -30, -0.1], [4, 20, 0.6, 30, 0.1], (9, 5))
    area, ink = kernels.logo_sums(img, (95.0, 96.0), 0.7, P, lg)
    area_r, ink_r = kernels.logo_sums_reference(img, (95.0, 96.0), 0.7, P, lg)
    np.testing.assert_allclose(area, area_r, rtol=1e-12)
    np.testing.assert_allclose(ink, ink_r, rtol=2e-3)


def test_compiled_ga_and_refiner_replay_engine_ga_exactly():
    from engine.tacho import ga
    from engine.tacho.templates import render_hexagon

    g = band_grid(n_lam=28, n_in=3, n_out=2, out_fraction=0.5)
    img = cv2.GaussianBlur(render_hexagon((191, 191), 95.3, 96.1, 50.0, 0.3).astype(np.float32), (0, 0), 0.8)
    lo, hi = np.array([92, 93, 47, 0.2]), np.array([98, 99, 53, 0.4])

    def cost(P):
        return 1.0 - kernels.band_scores(img, P, 0.2, g)

    for seed, cfg in [(0, ga.GAConfig(population=16, generations=6, sigma0=0.35)), (1, ga.GAConfig(40, generations=10))]:
        ref = ga.minimize(cost, lo, hi, np.random.default_rng(seed), cfg, initial=((lo + hi) / 2)[None])
        x, c, n = kernels.ga_band(img, lo, hi, np.random.default_rng(seed), cfg, 0.2, g, initial=((lo + hi) / 2)[None])
        np.testing.assert_array_equal(x, ref.x)
        assert (c, n) == (ref.cost, ref.n_evals)
        xr, cr, nr = ga.refine(cost, x, (hi - lo) * 0.05, lo, hi, iterations=3, shrink=0.5)
        xk, ck, nk = kernels.refine_band(img, x, (hi - lo) * 0.05, lo, hi, 3, 0.5, 0.2, g)
        np.testing.assert_array_equal(xk, xr)
        assert (ck, nk) == (cr, nr)
    # and it finds the rendered hexagon
    assert np.abs(xk[:2] - [95.3, 96.1]).max() < 0.3 and abs(xk[3] - 0.3) < np.radians(1)


def test_compiled_logo_ga_replays_engine_ga_exactly():
    from engine.tacho import ga

    img = _smooth_image(4)
    lg = logo_grid()
    lo, hi = np.array([1.5, 8, 0.35, 10, -0.14]), np.array([3.5, 22, 0.65, 30, 0.14])
    args = ((95.0, 96.0), 0.7, lg, 0.3, 900.0)

    def cost(P):
        return kernels.logo_costs(img, args[0], args[1], P, lg, args[3], args[4])

    cfg = ga.GAConfig(population=8, generations=3, sigma0=0.35)
    ref = ga.minimize(cost, lo, hi, np.random.default_rng(7), cfg, initial=((lo + hi) / 2)[None])
    x, c, n = kernels.ga_logo(img, lo, hi, np.random.default_rng(7), cfg, *args, initial=((lo + hi) / 2)[None])
    np.testing.assert_array_equal(x, ref.x)
    assert n == ref.n_evals and abs(c - ref.cost) < 1e-12
    xr, cr, nr = ga.refine(cost, x, (hi - lo) * 0.05, lo, hi, iterations=2, shrink=0.5)
    xk, ck, nk = kernels.refine_logo(img, x, (hi - lo) * 0.05, lo, hi, 2, 0.5, *args)
    np.testing.assert_allclose(xk, xr, rtol=1e-10)
    assert nk == nr and abs(ck - cr) < 1e-12  # the compiled cost may round its last bit otherwise


def test_kernels_are_strict_ieee_and_compiled_once_whatever_the_callers_pass():
    """No fastmath (it let a kernel's last bits depend on where it was compiled: cache vs fresh), and
    every call site casts to the one specialisation (float32 C image, float64 C arrays, Python scalars)."""
    from engine.tacho import ga

    dispatchers = [kernels._band_scores, kernels._logo_sums, kernels._ga, kernels._refine, kernels._costs]
    for d in dispatchers:
        assert not d.targetoptions.get("fastmath"), d
    g = band_grid(n_lam=12, n_in=3, n_out=2, out_fraction=0.5)
    lg = logo_grid()
    img64 = _smooth_image(5, 64).astype(np.float64)
    wide = np.zeros((64, 128), np.float32)
    wide[:, ::2] = _smooth_image(6, 64)
    for img in (img64, wide[:, ::2], _smooth_image(7, 64)):  # float64, strided, float32
        kernels.band_scores(img, [[32, 32, 20, 0]], np.float32(0.2), g)  # ints, a list, a numpy scalar
        kernels.band_scores(img, np.asfortranarray([[32.0, 32, 20, 0], [31, 33, 21, 0.5]]), 0.2, g)  # F order
        lo, hi = np.array([30, 30, 18, 0]), [34.0, 34.0, 22.0, 1.0]
        x, _, _ = kernels.ga_band(img, lo, hi, np.random.default_rng(0), ga.GAConfig(8, generations=2), 0.2, g)
        kernels.refine_band(img, np.repeat(x, 2)[::2], np.float32([0.1] * 4), lo, hi, np.int32(2), 0.5, 0.2, g)
        kernels.refine_band(img, x, [0.1] * 4, lo, hi, 0, 0.5, 0.2, g)  # no iteration: scores the start
        P = np.asfortranarray([[3.0, 12, 0.5, 20, 0.0], [3, 12, 0.5, 20, 0.1]])
        kernels.logo_sums(img, (32, 32), 0, P, lg)
        lo5, hi5 = [2, 10, 0.4, 15, -0.1], np.array([4, 14, 0.6, 25, 0.1])
        xl, _, _ = kernels.ga_logo(img, lo5, hi5, np.random.default_rng(1), ga.GAConfig(8, generations=2),
                                   (32, 32), 0.3, lg, 0.3, 900)
        kernels.refine_logo(img, xl, [0.1] * 5, lo5, hi5, 1, 0.5, (32, 32), 0.3, lg, 0.3, 900)
    for d in dispatchers:
        assert len(d.signatures) <= 1, (d, d.signatures)
