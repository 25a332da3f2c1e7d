"""The indexed model's labels rendered back into every registered photo.

For each view of the workspace:

- pixels with a depth (the reconstruct stage's filtered depth maps: the occlusion
  test is the view's own depth) are back-projected and take the part of the nearest
  model point within max(``tol_voxels`` voxels, ``tol_depth`` x depth); none within
  reach = background (the room, or surface the model dropped);
- pixels without a depth take the nearest-in-depth model point splatted there
  (z-buffer of the model points, squares of about one voxel footprint), so holes in a
  reconstructed depth map are filled from the model;
- the view's label map is then resampled into the original photo's geometry when
  ``WS/sparse`` holds the photo's (distorted) camera: each photo pixel's ray through
  that camera, distortion included, lands on a view pixel (nearest).

Written into ``WS/model``: ``views/<image stem>.png`` (uint8 label map: part label
id, 0 body, 255 background, like ``heritage3d synth``'s ``gt/labels``),
``views/<image stem>_preview.jpg`` (label colours over the view image when it has the
photo's size, else the colours alone) and ``annotations.json`` (COCO instances, RLE:
one per model part instance seen in a photo, with ``score`` = the part's mean
confidence and ``attributes`` {part, low_confidence}; plus one ``statue`` instance per
photo), which CVAT imports for correction.
"""
from __future__ import annotations

from pathlib import Path


import cv2
import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from .. import logger
from ..core.colmap_io import View, read_array, read_views
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.geometry import camera_rays
from ..core.io import atomic_dir, write_json
from ..core.labels import BACKGROUND, BODY, LabelSchema, load_schema
from ..core.workspace import Workspace


class PropagateConfig(Config, name="propagate"):
    """Options of the propagation of the model's labels back into every photo (fuse)."""

    tol_voxels: float = setting(2.5, "A depth pixel takes a model point within this many voxels...")
    tol_depth: float = setting(0.01, "... or this share of its depth, whichever is larger.")
    splat: float = setting(1.0, "Z-buffer squares: this x the voxel footprint in pixels (at least 1 px).")
    preview_alpha: float = setting(0.55, "Opacity of the labels over the photo in the previews.")
    labels: str | None = setting(None, "Label schema file (default: the bundled one).")


def render_parts(view: View, depth: np.ndarray | None, xyz: np.ndarray, part: np.ndarray,
                 tree: cKDTree, voxel: float, cfg: PropagateConfig | dict | None = None) -> np.ndarray:
    """Part id map (H, W) int32 of one view (-1 = background) from the model points
    xyz (N, 3) with part ids (N,) (tree: their cKDTree); depth (H, W) z-depth with 0
    invalid, or None. Units: the scene's."""
    cfg = PropagateConfig.from_dict(cfg)
    h, w = view.height, view.width
    out = np.full(h * w, -1, np.int32)
    lo, hi = xyz.min(0), xyz.max(0)
    valid = np.zeros(h * w, bool)
    if depth is not None:
        d = depth.ravel()
        valid = d > 0
        idx = np.flatnonzero(valid)
        rays = camera_rays(view.K, w, h).reshape(-1, 3)[idx]
        world = (rays * d[idx, None] - view.t) @ view.R
        tol = np.maximum(cfg.tol_voxels * voxel, cfg.tol_depth * d[idx])
        near = np.all((world > lo - tol[:, None]) & (world < hi + tol[:, None]), axis=1)
        idx, world, tol = idx[near], world[near], tol[near]
        if len(idx):
            dist, nn = tree.query(world, distance_upper_bound=float(tol.max()))
            ok = dist < tol
            out[idx[ok]] = part[nn[ok]]
    # z-buffer of the model points for the pixels without depth
    cam = xyz @ view.R.T + view.t
    z = cam[:, 2]
    front = z > 1e-6
    u = view.K[0, 0] * cam[front, 0] / z[front] + view.K[0, 2]
    v = view.K[1, 1] * cam[front, 1] / z[front] + view.K[1, 2]
    zf, pf = z[front], part[front]
    r = np.maximum(np.ceil(0.5 * cfg.splat * voxel * view.K[0, 0] / zf - 0.5), 0).astype(int)
    best = np.full(h * w, np.inf)
    owner = np.full(h * w, -1, np.int64)
    for k in range(int(r.max()) + 1 if len(r) else 0):
        sel = np.flatnonzero(r >= k)
        offs = [(dy, dx) for dy in range(-k, k + 1) for dx in range(-k, k + 1) if max(abs(dy), abs(dx)) == k]
        for dy, dx in offs:
            col = np.floor(u[sel]).astype(np.int64) + dx
            row = np.floor(v[sel]).astype(np.int64) + dy
            ins = (col >= 0) & (col < w) & (row >= 0) & (row < h)
            lin = row[ins] * w + col[ins]
            np.minimum.at(best, lin, zf[sel[ins]])
            win = zf[sel[ins]] <= best[lin]
            owner[lin[win]] = sel[ins][win]
    fill = ~valid & (owner >= 0)
    out[fill] = pf[owner[fill]]
    return out.reshape(h, w)


def to_photo(a: np.ndarray, view: View, cam, fill: int) -> np.ndarray:
    """A per-pixel map (H, W) of the undistorted view -> the original photo of pycolmap
    camera `cam` (its size, its distortion), nearest sampling; unchanged without cam."""
    if cam is None:
        return a
    jj, ii = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    xy = np.asarray(cam.cam_from_img(np.stack([jj.ravel(), ii.ravel()], 1)))
    col = np.floor(view.K[0, 0] * xy[:, 0] + view.K[0, 1] * xy[:, 1] + view.K[0, 2]).astype(np.int64)
    row = np.floor(view.K[1, 1] * xy[:, 1] + view.K[1, 2]).astype(np.int64)
    ok = (col >= 0) & (col < view.width) & (row >= 0) & (row < view.height)
    out = np.full(cam.width * cam.height, fill, a.dtype)
    out[ok] = a[row[ok], col[ok]]
    return out.reshape(cam.height, cam.width)


def preview(labels: np.ndarray, image: np.ndarray | None, schema: LabelSchema, alpha: float) -> np.ndarray:
    """BGR preview (H, W, 3) uint8: label colours (background black) over the image."""
    col = schema.palette()[labels][..., ::-1]
    if image is None or image.shape[:2] != labels.shape:
        return col
    fg = labels != BACKGROUND
    out = image.copy()
    out[fg] = (alpha * col[fg] + (1 - alpha) * image[fg]).astype(np.uint8)
    return out


def _instances(parts: np.ndarray, lab: np.ndarray, image_id: int, first_id: int, table, low: dict,
               schema: LabelSchema) -> list[dict]:
    """COCO instances (RLE) of one photo: one per model part instance in the part id map
    ``parts`` (H, W) (score: its mean confidence; attributes: part, low_confidence), and
    the ``statue`` of label map ``lab`` (H, W); ids from ``first_id``."""
    from pycocotools import mask as mask_utils

    from ..core.coco import encode_mask

    masks = [(int(pid), parts == pid) for pid in np.unique(parts[parts > 0])]
    statue = schema.statue_mask(lab)
    out = []
    for pid, m in masks + [(None, statue)]:
        if not m.any():
            continue
        rle = encode_mask(m)
        a = {"id": first_id + len(out), "image_id": image_id, "segmentation": rle, "area": int(m.sum()),
             "bbox": [float(x) for x in mask_utils.toBbox(rle)], "iscrowd": 0}
        if pid is None:
            a.update({"category_id": schema.statue.id, "score": 1.0})
        else:
            row = table.loc[pid]
            a.update({"category_id": int(row["label_id"]), "score": float(row["mean_confidence"]),
                      "attributes": {"part": str(row["name"]), "low_confidence": low.get(pid, False)}})
        out.append(a)
    return out


def main(cfg: PropagateConfig | dict | None, workspace: Path) -> Path:
    """Render ``WS/model``'s labels into every registered photo: ``WS/model/views/`` and
    ``WS/model/annotations.json`` (see the module doc); returns the annotations path."""
    from ..core.coco import coco_dataset
    from ..core.views import photo_cameras
    from ..index import read_model

    cfg = PropagateConfig.from_dict(cfg)
    ws = Workspace(workspace)
    model = read_model(ws.model)
    schema = load_schema(cfg.labels)
    pts = model.points
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    part = pts["scalar_part"].astype(np.int32)
    if not len(xyz):
        raise InputError(f"{ws.model}: the model has no points")
    table = model.parts.set_index("part_id")
    label_of = np.full(int(part.max()) + 1, BODY, np.uint8)
    for pid, row in table.iterrows():
        label_of[int(pid)] = int(row["label_id"])
    voxel = float(model.manifest["voxel_size"])
    views = read_views(ws.sparse)
    if len(views) < 3:
        raise InputError(f"{ws.sparse}: {len(views)} registered views; labels are propagated to at least 3")
    cams = photo_cameras(ws)
    tree = cKDTree(xyz)
    images, anns = [], []
    low = {int(pid): str(row.get("side_low_confidence")) == "True" for pid, row in table.iterrows()}
    with atomic_dir(ws.model / "views", overwrite=True) as tmp:
        for k, (name, view) in enumerate(tqdm(sorted(views.items()), desc="propagate", unit="view", leave=False)):
            dpath = ws.depth_map(name)
            depth = read_array(dpath) if dpath.exists() else None
            cam = cams.get(name)
            if cam is not None and (cam.width, cam.height) == (view.width, view.height) and \
                    "PINHOLE" in str(cam.model):  # the view is the photo
                cam = None
            parts = to_photo(render_parts(view, depth, xyz, part, tree, voxel, cfg), view, cam, -1)
            lab = np.where(parts >= 0, label_of[np.maximum(parts, 0)], BACKGROUND).astype(np.uint8)
            stem = Path(name).stem
            cv2.imwrite(str(tmp / f"{stem}.png"), lab)
            img = cv2.imread(str(ws.images / name), cv2.IMREAD_COLOR)
            cv2.imwrite(str(tmp / f"{stem}_preview.jpg"), preview(lab, img, schema, cfg.preview_alpha))
            image_id = k + 1
            images.append({"id": image_id, "file_name": name, "width": int(lab.shape[1]),
                           "height": int(lab.shape[0])})
            anns += _instances(parts, lab, image_id, len(anns) + 1, table, low, schema)
    out = write_json(ws.model / "annotations.json", coco_dataset(images, anns, schema))
    logger.info("propagate: %d views, %d instances -> %s", len(images), len(anns), out)
    return out
