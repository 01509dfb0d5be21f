"""Image preprocessing of a cropped ROI (paper section 2.3).

BT.601 luminance, MATLAB-equivalent adaptive (Bradley) threshold, Otsu's
threshold and Sobel edges, plus the smooth search image the template matcher
samples. All functions take and return 2-D numpy arrays, no hidden state.
"""

from __future__ import annotations

import cv2
import numpy as np

# ITU-R BT.601-7 luma weights, in OpenCV's B, G, R channel order.
_BT601_BGR = np.array([0.114, 0.587, 0.299], dtype=np.float32)


def luminance(bgr: np.ndarray) -> np.ndarray:
    """BT.601 luminance of a colour image, eq. (10) of the paper.

    Parameters
    ----------
    bgr : ndarray, shape (H, W, 3) uint8, or (H, W)
        Image in OpenCV channel order; a 2-D image is taken as grey already.

    Returns
    -------
    Y : ndarray, shape (H, W), float32 in [0, 1]
    """
    if bgr.ndim == 2:
        return bgr.astype(np.float32) / 255.0
    return (bgr.astype(np.float32) @ _BT601_BGR) * np.float32(1.0 / 255.0)


def adaptive_window(shape: tuple[int, int]) -> tuple[int, int]:
    """MATLAB ``adaptthresh`` default neighbourhood: ``2*floor(size/16)+1`` per axis."""
    return (2 * (shape[0] // 16) + 1, 2 * (shape[1] // 16) + 1)


def adaptive_threshold_level(
    gray: np.ndarray, sensitivity: float = 0.5, polarity: str = "bright"
) -> np.ndarray:
    """Local threshold of MATLAB ``adaptthresh(I, s, 'Statistic', 'mean')``.

    The local mean over the default window (box filter, replicate border) is
    scaled by ``0.6 + (1 - s)`` for a bright foreground, ``0.4 + s`` for a
    dark one, and clipped to [0, 1].

    Parameters
    ----------
    gray : ndarray, shape (H, W), float in [0, 1]
    sensitivity : float in [0, 1]
    polarity : {"bright", "dark"}

    Returns
    -------
    T : ndarray, shape (H, W), float32
    """
    if not 0.0 <= sensitivity <= 1.0:
        raise ValueError("sensitivity must be in [0, 1]")
    if polarity == "bright":
        scale = 0.6 + (1.0 - sensitivity)
    elif polarity == "dark":
        scale = 0.4 + sensitivity
    else:
        raise ValueError("polarity must be 'bright' or 'dark'")
    wy, wx = adaptive_window(gray.shape)
    mean = cv2.boxFilter(gray.astype(np.float32), -1, (wx, wy), normalize=True, borderType=cv2.BORDER_REPLICATE)
    return np.clip(mean * np.float32(scale), 0.0, 1.0)


def adaptive_threshold(gray: np.ndarray, sensitivity: float = 0.5, polarity: str = "bright") -> np.ndarray:
    """Binary image equal to MATLAB ``imbinarize(I, 'adaptive', ...)``: ``I > T``.

    Returns
    -------
    bw : ndarray, shape (H, W), bool
    """
    return gray > adaptive_threshold_level(gray, sensitivity, polarity)


def otsu_level(gray: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of a [0, 1] image (maximum between-class variance)."""
    hist, edges = np.histogram(np.clip(gray, 0.0, 1.0), bins=bins, range=(0.0, 1.0))
    p = hist.astype(np.float64) / max(hist.sum(), 1)
    centers = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(p)
    mu = np.cumsum(p * centers)
    mu_t = mu[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mu_t * w0 - mu) ** 2 / (w0 * (1.0 - w0))
    between[~np.isfinite(between)] = 0.0
    # an empty gap between the classes gives a plateau: take its middle
    top = np.flatnonzero(between >= between.max() * (1.0 - 1e-9))
    return float(edges[int(round(0.5 * (top[0] + top[-1]))) + 1])


def otsu_threshold(gray: np.ndarray) -> np.ndarray:
    """Binary image ``I > otsu_level(I)``."""
    return gray > otsu_level(gray)


def sobel_edges(gray: np.ndarray) -> np.ndarray:
    """Sobel gradient magnitude thresholded like MATLAB ``edge(I, 'sobel')``.

    The automatic cut-off is ``sqrt(4 * mean(|grad|^2))`` (no thinning).
    """
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    mag2 = gx * gx + gy * gy
    return mag2 > 4.0 * float(mag2.mean())


def binarize(gray: np.ndarray, method: str = "adaptive", sensitivity: float = 0.5, polarity: str = "bright") -> np.ndarray:
    """Dispatch to the selected binarisation ("adaptive", "otsu", "sobel")."""
    if method == "adaptive":
        return adaptive_threshold(gray, sensitivity, polarity)
    if method == "otsu":
        return otsu_threshold(gray)
    if method == "sobel":
        return sobel_edges(gray)
    raise ValueError(f"unknown threshold method {method!r}")


def search_image(bw: np.ndarray, sigma_px: float = 0.8) -> np.ndarray:
    """Lightly smoothed binary image that templates are scored on.

    The paper scores binary templates on a binary image; sampling a slightly
    blurred copy bilinearly makes the score continuous in the template
    parameters, which is what lets the fit resolve below the pixel grid.
    """
    img = bw.astype(np.float32)
    if sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)
    return img


def ink_image(gray: np.ndarray, window: int) -> np.ndarray:
    """Local darkness ``max(0, (m - I) / m)`` against the local mean ``m``.

    Embossed markings (the "8.8" logo) are strokes a few tens of percent
    darker than the face around them; faint ones vanish in any binary image,
    but stay visible as relative darkness, whatever the light falling on the
    face (the ratio cancels a multiplicative light gradient or highlight).

    Parameters
    ----------
    gray : ndarray, shape (H, W), float in [0, 1]
    window : int
        Side of the local-mean box, px (odd; a few stroke widths).
    """
    g = gray.astype(np.float32)
    m = cv2.boxFilter(g, -1, (window, window), normalize=True, borderType=cv2.BORDER_REPLICATE)
    return np.clip((m - g) / np.maximum(m, 1e-3), 0.0, 1.0)
