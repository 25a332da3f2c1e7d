"""``heritage3d synth --mode video``: a hand-held video orbiting one statue, with the
defects real phone videos have and per-frame truth about them.

Trajectory: one loop around the statue with the elevation swinging up and down
twice, smooth hand-held jitter (aim, distance, roll), a few slow passages
(redundant frames), a few jerks of the phone that put the statue partly out of
frame, and motion blur on ``conf.blur_fraction`` of the frames (short bursts of
1-3 frames: the rendered frame convolved with a line kernel in a random
direction; GT depth/labels stay those of the sharp frame). Optionally a visitor
(a box 1.7 m tall) walks through the room.

Besides the scene-mode layout (images/frame_0000.jpg..., gt/...) it writes
``video.mp4`` (the same frames, mp4v, 30 fps) and ``gt/frames.json``: one entry
per frame with ``blurred``, ``blur_px``, ``out_of_frame``, ``outside_fraction``
(share of the statue's vertices projecting outside the image), ``redundant``,
``visitor_pixels``, ``azimuth_deg``, ``elevation_deg``.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from scipy.ndimage import gaussian_filter1d
from tqdm import tqdm

from .. import logger
from ..core.colmap_io import View
from ..core.errors import InputError
from ..core.geometry import camera_rays, intrinsics, look_at, project
from ..core.io import write_json, write_ply
from ..core.labels import BACKGROUND, LabelSchema
from ..core.colmap_io import write_model
from .render import motion_blur
from .scene import make_scene, visible_surface, write_view
from .statue import box

FPS = 30.0


def _smooth_noise(rng, n: int, sigma_frames: float, scale: float, dims: int = 1) -> np.ndarray:
    """(n, dims) low-pass random signal with standard deviation ``scale``."""
    x = gaussian_filter1d(rng.normal(size=(n, dims)), sigma_frames, axis=0, mode="wrap")
    return x / max(x.std(), 1e-12) * scale


def _speed_profile(rng, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame angular step weights (n,) with 1-3 slow passages, and the slow mask."""
    speed = np.ones(n)
    slow = np.zeros(n, bool)
    for _ in range(int(rng.integers(1, 4))):
        length = int(rng.integers(max(2, n // 25), max(3, n // 12)))
        start = int(rng.integers(0, max(1, n - length)))
        slow[start:start + length] = True
    speed[slow] = 0.15
    return speed, slow


def _blur_frames(rng, n: int, fraction: float) -> np.ndarray:
    """Bool (n,): bursts of 1-3 blurred frames, two sharp frames at least between bursts."""
    blurred = np.zeros(n, bool)
    target = int(round(fraction * n))
    for _ in range(100 * n):
        if blurred.sum() >= target:
            break
        length = min(int(rng.integers(1, 4)), target - int(blurred.sum()))
        start = int(rng.integers(0, n - length + 1))
        lo, hi = max(0, start - 2), min(n, start + length + 2)
        if not blurred[lo:hi].any():
            blurred[start:start + length] = True
    return blurred


def _jerk_frames(rng, n: int) -> np.ndarray:
    """(n,) horizontal aim offsets in units of half the image width: a few short jerks."""
    offset = np.zeros(n)
    for _ in range(max(1, n // 100)):
        length = int(rng.integers(3, 6))
        start = int(rng.integers(0, max(1, n - length)))
        offset[start:start + length] = rng.choice([-1, 1]) * rng.uniform(0.9, 1.05)
    return offset


def video_views(rng, conf, top: float) -> tuple[list[View], dict]:
    """The camera of every frame (one shared K) and the trajectory's per-frame facts."""
    n = conf.views
    vfov = np.radians(rng.uniform(45, 50))
    f = 0.5 * conf.height / np.tan(vfov / 2)
    K = intrinsics(f, f, conf.width / 2, conf.height / 2)
    speed, slow = _speed_profile(rng, n)
    steps = np.concatenate([[0.0], speed[1:]])
    az = rng.uniform(0, 2 * np.pi) + 2 * np.pi * (n - 1) / n * np.cumsum(steps) / steps.sum()
    s = np.arange(n) / n
    el = np.radians(18 + 13 * np.sin(2 * np.pi * 2 * s + rng.uniform(0, 2 * np.pi)))
    # distance such that the statue fills ~75 % of the frame height
    r = top * 0.5 / 0.75 / np.tan(vfov / 2) * (1 + 0.04 * np.sin(2 * np.pi * 3 * s)) \
        * (1 + _smooth_noise(rng, n, 6, 0.02)[:, 0])
    aim = _smooth_noise(rng, n, 4, 0.04, 3)
    roll = _smooth_noise(rng, n, 5, 2.0)[:, 0]
    jerk = _jerk_frames(rng, n)
    hfov_half = np.arctan(conf.width / 2 / f)
    target0 = np.array([0.0, 0.0, top * 0.5])
    views = []
    for i in range(n):
        center = target0 + r[i] * np.array([np.cos(az[i]) * np.cos(el[i]),
                                            np.sin(az[i]) * np.cos(el[i]), np.sin(el[i])])
        target = target0 + aim[i]
        if jerk[i]:
            # turn the aim sideways so the statue centre lands near the image border
            R0, _ = look_at(center, target)
            target = target + R0[0] * np.linalg.norm(target - center) * np.tan(hfov_half) * jerk[i]
        R, t = look_at(center, target)
        c, sn = np.cos(np.radians(roll[i])), np.sin(np.radians(roll[i]))
        Rr = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
        views.append(View(f"frame_{i:04d}.jpg", K, Rr @ R, Rr @ t, conf.width, conf.height))
    step = np.degrees(np.abs(np.diff(np.unwrap(az), prepend=az[0])))
    facts = {"azimuth_deg": np.degrees(az) % 360, "elevation_deg": np.degrees(el), "slow": slow,
             "jerk": jerk != 0, "step_deg": step}
    return views, facts


class Visitor:
    """A box-shaped visitor walking a straight line through the room during the video."""

    def __init__(self, rng, n: int, room_half: float = 5.0):
        side = rng.choice([-1, 1]) * rng.uniform(3.0, 4.0)
        self.start = np.array([-room_half, side, 0.0])
        self.end = np.array([room_half, side, 0.0])
        self.n = n
        self.color = rng.uniform(0.2, 0.8, 3)
        self.mesh = box([0, 0, 0.85], [0.5, 0.3, 1.7])

    def composite(self, frame: int, view: View, image, depth, labels, key_dir) -> int:
        """Draw the visitor where it is nearer than the scene; returns its pixel count."""
        pos = self.start + (self.end - self.start) * frame / max(1, self.n - 1)
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(o3d.core.Tensor((self.mesh.vertices + pos).astype(np.float32)),
                         o3d.core.Tensor(self.mesh.triangles.astype(np.uint32)))
        H, W = view.height, view.width
        dirs = camera_rays(view.K, W, H).reshape(-1, 3) @ view.R
        rays = np.concatenate([np.broadcast_to(view.center, dirs.shape), dirs], -1).astype(np.float32)
        hit = rc.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy().reshape(H, W)
        front = np.isfinite(t) & (t < depth)
        if front.any():
            normal = hit["primitive_normals"].numpy().reshape(H, W, 3)[front]
            shade = 0.3 + 0.7 * np.abs(normal @ key_dir)
            rgb = np.clip(self.color * shade[:, None], 0, 1) ** (1 / 2.2) * 255
            image[front] = rgb.astype(np.uint8)
            depth[front] = t[front]
            labels[front] = BACKGROUND
        return int(front.sum())


def render_video(conf, out: Path, schema: LabelSchema, coco_images: list, coco_anns: list,
                 scan=None) -> dict:
    """Render ``conf.views`` frames of a hand-held orbit into ``out`` (see the module doc);
    returns the record for gt/scene.json."""
    if not 0 <= conf.blur_fraction <= 0.6:  # bursts of <= 3 blurred frames, 2 sharp ones between
        raise InputError(f"--blur-fraction must be between 0 and 0.6 in video mode, got {conf.blur_fraction}")
    rng = np.random.default_rng([conf.seed, 0])
    scene, record = make_scene(rng, schema, scan)
    views, facts = video_views(rng, conf, record["top"])
    n = len(views)
    blurred = _blur_frames(rng, n, conf.blur_fraction)
    blur_px = np.where(blurred, rng.uniform(0.025, 0.05, n) * conf.width, 0.0)
    blur_angle = rng.uniform(0, 180, n)
    visitor = Visitor(rng, n) if conf.moving_object else None
    corners = scene.statue.vertices
    writer = cv2.VideoWriter(str(out / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), FPS,
                             (conf.width, conf.height))
    frames = []
    try:
        for i, v in enumerate(tqdm(views, desc="render video", unit="frame", leave=False)):
            image, depth, labels = scene.render(v)
            visitor_px = visitor.composite(i, v, image, depth, labels, scene.lighting.key_dir) \
                if visitor else 0
            if blurred[i]:
                image = motion_blur(image, blur_px[i], blur_angle[i])
            write_view(out, v, image, depth, labels, schema, coco_images, coco_anns)
            writer.write(np.ascontiguousarray(image[..., ::-1]))
            uv, z = project(corners, v.K, v.R, v.t)
            inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < v.width) & (uv[:, 1] >= 0) & (uv[:, 1] < v.height)
            outside = float(1 - inside.mean())
            frames.append({"index": i, "name": v.name, "blurred": bool(blurred[i]),
                           "blur_px": round(float(blur_px[i]), 2),
                           "blur_angle_deg": round(float(blur_angle[i]), 1) if blurred[i] else None,
                           "out_of_frame": outside > 0.05, "outside_fraction": round(outside, 4),
                           "jerk": bool(facts["jerk"][i]), "redundant": bool(facts["slow"][i]),
                           "visitor_pixels": visitor_px,
                           "azimuth_deg": round(float(facts["azimuth_deg"][i]), 3),
                           "elevation_deg": round(float(facts["elevation_deg"][i]), 3)})
    finally:
        writer.release()
    write_model(out / "gt" / "sparse", views)
    write_ply(out / "gt" / "points.ply", visible_surface(scene, views, conf.surface_points, rng))
    write_json(out / "gt" / "frames.json", {"fps": FPS, "video": "video.mp4", "frames": frames})
    summary = {"frames": n, "blurred": int(blurred.sum()),
               "out_of_frame": sum(f["out_of_frame"] for f in frames),
               "redundant": int(facts["slow"].sum()),
               "visitor_frames": sum(f["visitor_pixels"] > 0 for f in frames)}
    logger.info("synth video: %s", summary)
    return {**record, "video": summary}
