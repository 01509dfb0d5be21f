import numpy as np

from engine.tacho.preprocess import (adaptive_threshold, adaptive_threshold_level, adaptive_window, luminance, otsu_level,
                               sobel_edges)


def test_luminance_is_bt601():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    b, g, r = (bgr[..., i].astype(float) for i in range(3))
    np.testing.assert_allclose(luminance(bgr), (0.299 * r + 0.587 * g + 0.114 * b) / 255, atol=1e-6)


def _reference_level(img, s, polarity):
    # straightforward MATLAB adaptthresh('mean'): replicate padding, window mean
    wy, wx = adaptive_window(img.shape)
    pad = np.pad(img, ((wy // 2, wy // 2), (wx // 2, wx // 2)), mode="edge")
    mean = np.empty_like(img)
    for i in range(img.shape[0]):
        for j in range(img.shape[1]):
            mean[i, j] = pad[i : i + wy, j : j + wx].mean()
    scale = 0.6 + (1 - s) if polarity == "bright" else 0.4 + s
    return np.clip(scale * mean, 0, 1)


def test_adaptive_threshold_matches_reference_formula():
    rng = np.random.default_rng(1)
    img = np.clip(rng.random((48, 40)) * np.linspace(0.3, 1, 40)[None, :], 0, 1).astype(np.float32)
    assert adaptive_window(img.shape) == (7, 5)
    for s in (0.3, 0.7, 0.99):
        for pol in ("bright", "dark"):
            ref = _reference_level(img.astype(np.float64), s, pol)
            np.testing.assert_allclose(adaptive_threshold_level(img, s, pol), ref, atol=1e-5)
            assert (adaptive_threshold(img, s, pol) == (img > ref)).mean() > 0.999


def test_otsu_separates_two_classes():
    rng = np.random.default_rng(2)
    img = np.concatenate([rng.normal(0.2, 0.03, 500), rng.normal(0.7, 0.03, 500)]).clip(0, 1)
    level = otsu_level(img)
    assert 0.3 < level < 0.6


def test_sobel_finds_a_step_edge():
    img = np.zeros((20, 20), np.float32)
    img[:, 10:] = 1.0
    edges = sobel_edges(img)
    assert edges[:, 9:11].all() and not edges[:, :7].any() and not edges[:, 13:].any()
