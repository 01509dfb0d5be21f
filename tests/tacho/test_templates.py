import numpy as np

from engine.tacho.templates import (band_grid, bilinear, hex_band_area, hex_band_points, hexagon_area, logo_grid,
                              logo_points, render_hex_band, render_hexagon)


def test_band_weights_integrate_to_the_geometric_area():
    g = band_grid(n_lam=60, n_in=8, n_out=4, out_fraction=0.5)
    P = np.array([[100.0, 90.0, 50.0, 0.3], [80.0, 70.0, 30.0, 1.0]])
    t = np.array([10.0, 6.0])
    X, Y, w = hex_band_points(P, t, g)
    for k in range(2):
        r, tk = P[k, 2], t[k]
        np.testing.assert_allclose(w[k][w[k] > 0].sum(), hex_band_area(r, tk), rtol=1e-9)
        # outside band: between the hexagon and its outward offset by half the thickness
        outer = hex_band_area(r + 0.5 * tk / np.cos(np.pi / 6), 0.5 * tk)
        np.testing.assert_allclose(-w[k][w[k] < 0].sum(), outer, rtol=1e-9)


def test_raster_area_matches_geometry_subpixel():
    for x, y, r, th in [(50.3, 49.7, 30.0, 0.2), (60.0, 55.5, 41.3, 0.9)]:
        # OpenCV fills every pixel the outline touches: at most half a pixel per unit of outline
        img = render_hexagon((120, 120), x, y, r, th)
        assert 0 <= img.sum() - hexagon_area(r) < 0.75 * 6 * r
        band = render_hex_band((120, 120), x, y, r, th, 8.0)
        assert abs(band.sum() - hex_band_area(r, 8.0)) < 0.75 * 12 * r


def test_band_points_lie_on_the_hexagon_band():
    g = band_grid(n_lam=20, n_in=3, n_out=2)
    X, Y, w = hex_band_points(np.array([[60.0, 60.0, 40.0, 0.4]]), 8.0, g)
    img = render_hex_band((120, 120), 60.0, 60.0, 40.0, 0.4, 8.0).astype(np.float32)
    inside = bilinear(img, X[0], Y[0])
    assert inside[w[0] > 0].mean() > 0.8 and inside[w[0] < 0].mean() < 0.2


def test_bilinear_is_exact_on_a_linear_ramp():
    yy, xx = np.mgrid[0:20, 0:30].astype(np.float32)
    img = 2 * xx + 3 * yy
    X = np.array([1.25, 10.5, 28.9])
    Y = np.array([2.75, 7.5, 18.1])
    np.testing.assert_allclose(bilinear(img, X, Y), 2 * X + 3 * Y, rtol=1e-5)


def test_logo_area_scales_with_size_squared():
    lg = logo_grid()
    _, _, w1 = logo_points(np.array([50.0, 50.0]), 0.0, np.array([[2.0, 10, 0.5, 20, 0]]), lg)
    _, _, w2 = logo_points(np.array([50.0, 50.0]), 0.0, np.array([[4.0, 10, 0.5, 20, 0]]), lg)
    np.testing.assert_allclose(w2.sum() / w1.sum(), 4.0)
