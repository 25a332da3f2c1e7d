"""Fidelity of a texture: PSNR and SSIM of renders against photos on statue pixels,
and the leave-one-view-out protocol (texture without view k, render into view k)."""
from __future__ import annotations

import cv2
import numpy as np

from .select import read_rgb


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR in dB (peak 255) of images (H, W, 3) over the pixels of mask (H, W)."""
    d = (a.astype(np.float64) - b.astype(np.float64))[mask]
    mse = float((d ** 2).mean()) if d.size else float("nan")
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def gain_matched(img: np.ndarray, photo: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``img`` (H, W, 3) times the per-channel gain that best fits ``photo`` on ``mask``
    (least squares): the held-out photo's own exposure and white balance, which no
    texture made without it can know."""
    a, b = img[mask].astype(np.float64), photo[mask].astype(np.float64)
    g = (a * b).sum(0) / np.maximum((a * a).sum(0), 1e-12)
    return np.clip(img.astype(np.float64) * g, 0, 255)


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Mean SSIM (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5, K = 0.01, 0.03) of
    the luma of images (H, W, 3) over the pixels of mask (H, W); pixels off the mask
    are set equal in both, so the background does not count."""
    ya = cv2.cvtColor(a.astype(np.float32), cv2.COLOR_RGB2GRAY).astype(np.float64)
    yb = cv2.cvtColor(b.astype(np.float32), cv2.COLOR_RGB2GRAY).astype(np.float64)
    yb = np.where(mask, yb, ya)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(x):
        return cv2.GaussianBlur(x, (11, 11), 1.5)
    ma, mb = blur(ya), blur(yb)
    va, vb, cov = blur(ya * ya) - ma ** 2, blur(yb * yb) - mb ** 2, blur(ya * yb) - ma * mb
    s = ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma ** 2 + mb ** 2 + c1) * (va + vb + c2))
    return float(s[mask].mean())


def leave_one_out(ctx, cfg, vertex_rgb: np.ndarray, k: int, method: str, levelling: bool,
                  blending: bool, mask: np.ndarray | None = None) -> dict:
    """Texture ``ctx`` without view k (by ``method``, with or without levelling and
    blending), render it into view k and compare with photo k on the pixels where the
    surface is hit (and ``mask`` (H, W), e.g. the ground-truth statue pixels); also
    the PSNR after matching the render's exposure to photo k (``psnr_gain``)."""
    import time

    from . import texture_surface
    from .atlas import render
    from .select import raycaster

    t0 = time.perf_counter()
    tex, _ = texture_surface(ctx, cfg, vertex_rgb, method, exclude=[k], levelling=levelling, blending=blending)
    seconds = time.perf_counter() - t0
    ph = ctx.photos[k]
    img, hit = render(tex, raycaster(ctx.V, ctx.F), ph.view)
    photo = read_rgb(ph.path)
    m = hit if mask is None else hit & mask
    # erode: the silhouette's pixels mix statue and background in the photo
    m = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return {"psnr": psnr(img, photo, m), "ssim": ssim(img, photo, m),
            "psnr_gain": psnr(gain_matched(img, photo, m), photo, m), "pixels": int(m.sum()), "seconds": seconds}
