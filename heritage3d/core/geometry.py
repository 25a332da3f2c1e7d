"""Camera geometry in COLMAP's conventions.

World-to-camera poses ``x_cam = R @ x_world + t``; pixel centres at +0.5
(pixel (row i, col j) has centre (u, v) = (j + 0.5, i + 0.5)); depth = camera z.
Units are the scene's (metres for ``heritage3d synth``).
"""
from __future__ import annotations

import cv2
import numpy as np


def _check(name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) pinhole calibration matrix."""
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], float)


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R (3,3), t (3,)) of a camera at ``center`` looking at ``target``
    with image-up roughly along ``up`` (COLMAP: x right, y down, z forward)."""
    center = np.asarray(center, float)
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


def camera_center(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3,) centre in world coordinates of world-to-camera (R (3,3), t (3,))."""
    return -_check("R", R, (3, 3)).T @ _check("t", t, (3,))


def pixel_grid(width: int, height: int) -> np.ndarray:
    """(H, W, 2) pixel-centre coordinates (u, v) = (col + 0.5, row + 0.5)."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([u, v], -1)


def camera_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions with z = 1, so distance along a ray is depth."""
    K = _check("K", K, (3, 3))
    uv = pixel_grid(width, height)
    ones = np.ones(uv.shape[:2] + (1,))
    return np.concatenate([uv, ones], -1) @ np.linalg.inv(K).T


def depth_to_points(depth: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Back-project depth (H, W) through K (3,3) and world-to-camera (R, t) -> (H, W, 3)
    world points; non-finite depth gives non-finite points."""
    depth = _check("depth", depth, (None, None))
    rays = camera_rays(K, depth.shape[1], depth.shape[0])
    cam = rays * depth[..., None]
    return (cam - _check("t", t, (3,))) @ _check("R", R, (3, 3))


def pixels_to_points(rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, K: np.ndarray, R: np.ndarray,
                     t: np.ndarray) -> np.ndarray:
    """World points (M, 3) float64 of pixels (rows (M,), cols (M,)) at z-depths (M,)
    through K (3,3) and world-to-camera (R, t): :func:`depth_to_points` for a few pixels."""
    uv1 = np.stack([np.asarray(cols) + 0.5, np.asarray(rows) + 0.5, np.ones(len(rows))], 1)
    cam = (uv1 @ np.linalg.inv(_check("K", K, (3, 3))).T) * np.asarray(depth, np.float64)[:, None]
    return (cam - _check("t", t, (3,))) @ _check("R", R, (3, 3))


def project(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) -> pixel coordinates (N, 2) (u, v) and depth (N,); float32
    points are projected in float32 (fusion projects every point into every view),
    others in float64."""
    points = _check("points", points, (None, 3))
    dt = np.float32 if points.dtype == np.float32 else np.float64
    cam = points @ _check("R", R, (3, 3)).T.astype(dt) + _check("t", t, (3,)).astype(dt)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam @ _check("K", K, (3, 3)).T.astype(dt))[:, :2] / z[:, None]
    return uv, z


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle in degrees of the rotation Ra @ Rb.T (both (3, 3))."""
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def relative_rotation_errors(est: dict[str, np.ndarray], gt: dict[str, np.ndarray]) -> np.ndarray:
    """Errors in degrees of the relative rotation R_i R_j^T over every pair of views
    present in both dicts (name -> world-to-camera R); no alignment needed."""
    names = sorted(set(est) & set(gt))
    errs = [rotation_angle_deg(est[a] @ est[b].T, gt[a] @ gt[b].T)
            for i, a in enumerate(names) for b in names[i + 1:]]
    return np.asarray(errs)


def normals_from_depth(depth: np.ndarray, K: np.ndarray, radius: int = 2,
                       max_jump: float | None = None) -> np.ndarray:
    """(H, W, 3) float32 unit normals in the camera frame, facing the camera; 0 where the
    depth (H, W) (camera z, 0 = invalid) is invalid. The back-projected points are
    averaged over valid pixels in (2 radius + 1)^2 windows and differenced over +-radius
    pixels: plain 1-pixel differences of a depth map with 0.1 % noise tilt normals by
    several degrees, more than COLMAP's fusion accepts (10 deg).

    ``max_jump`` None: where no surface can be fitted (a lone pixel) the normal faces the
    camera along the ray. A number: the normal is 0 (unknown) wherever the pixels the
    estimate uses ((4 radius + 1)^2 around it) hold an invalid depth or depths more than
    ``max_jump`` x the pixel's apart, so that silhouettes do not get normals averaged
    across foreground and background (fusion: such tilted normals made a false ground
    plane for the statue frame)."""
    depth = _check("depth", depth, (None, None))
    H, W = depth.shape
    # float32, per-channel arithmetic (reductions over a last axis of 3 are slow), closed-form
    # rays, no boolean indexing: the float64 (H, W, 3) version took 60 % of the filter's time
    Ki = np.linalg.inv(K).astype(np.float32)
    u = np.arange(W, dtype=np.float32) + 0.5
    v = (np.arange(H, dtype=np.float32) + 0.5)[:, None]
    rx, ry = Ki[0, 0] * u + Ki[0, 1] * v + Ki[0, 2], Ki[1, 0] * u + Ki[1, 1] * v + Ki[1, 2]  # ray (rx, ry, 1)
    z = depth.astype(np.float32)
    valid = depth > 0
    m = valid.astype(np.float32)
    k = (2 * radius + 1,) * 2
    wsum = cv2.boxFilter(m, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    Ps = cv2.boxFilter(np.dstack([rx * z * m, ry * z * m, z * m]), -1, k, normalize=False,
                       borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        Ps /= np.where(wsum > 0, wsum, np.nan)[..., None]  # mean points, nan without any

    def diff(axis: int) -> list[np.ndarray]:
        """Central difference of the mean points over +-radius along axis (0 rows, 1
        columns), one-sided where one side has none (off the image or no valid depth)."""
        fwd, bwd = np.full_like(Ps, np.nan), np.full_like(Ps, np.nan)
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[axis], hi[axis] = slice(None, -radius), slice(radius, None)
        fwd[tuple(lo)], bwd[tuple(hi)] = Ps[tuple(hi)], Ps[tuple(lo)]
        has_f, has_b = np.isfinite(fwd[..., 2])[..., None], np.isfinite(bwd[..., 2])[..., None]
        d = np.where(has_f, fwd, Ps) - np.where(has_b, bwd, Ps)
        return [d[..., c] for c in range(3)]

    (a0, a1, a2), (b0, b1, b2) = diff(1), diff(0)
    nx, ny, nz = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    ok = valid & np.isfinite(norm) & (norm > 0)
    # where no surface can be fitted (a lone pixel): face the camera along the ray
    inv_ray = 1.0 / np.sqrt(rx * rx + ry * ry + 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(ok, 1.0 / norm, 0.0).astype(np.float32)
    n = [np.where(ok, c * scale, -r * inv_ray) for c, r in ((nx, rx), (ny, ry), (nz, 1.0))]
    # facing the camera (n . ray < 0), and 0 where the depth is invalid
    sign = np.where(n[0] * rx + n[1] * ry + n[2] > 0, -1.0, 1.0).astype(np.float32) * valid
    n = np.stack([c * sign for c in n], -1).astype(np.float32)
    if max_jump is not None:
        k = np.ones((4 * radius + 1,) * 2, np.uint8)
        d = depth.astype(np.float32)
        lo = cv2.erode(np.where(valid, d, 0).astype(np.float32), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        hi = cv2.dilate(d, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        n[(lo <= 0) | (hi - lo > max_jump * d)] = 0
    return n
