"""COCO instance datasets (CVAT / Labelme / ``heritage3d synth`` exports) for the segmenter.

Categories are matched to the label schema by name; model labels are contiguous
(see ``model.class_names``). Segmentations may be polygons, RLE or uncompressed RLE.
"""
from __future__ import annotations

import contextlib
import io
import math
import random
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image, UnidentifiedImageError
from torch.utils.data import Dataset, Sampler

from .. import logger
from ..core.coco import decode_mask
from ..core.errors import InputError
from ..core.io import IMAGE_EXTS, image_names, read_json
from ..core.labels import LabelSchema
from .model import class_names
from .transforms import boxes_from_masks



def read_coco(path: Path) -> dict:
    """Read and sanity-check a COCO instances file (one-line InputError when malformed)."""
    data = read_json(path)
    if not isinstance(data, dict) or not all(isinstance(data.get(k), list)
                                             for k in ("images", "annotations", "categories")):
        raise InputError(f"{path}: not a COCO instances file (needs 'images', 'annotations' and "
                         "'categories' lists)")
    try:
        ids = [int(im["id"]) for im in data["images"]]
        for im in data["images"]:
            str(im["file_name"]), int(im["width"]), int(im["height"])
        for a in data["annotations"]:
            int(a["image_id"]), int(a["category_id"]), a["segmentation"]
        for c in data["categories"]:
            int(c["id"]), str(c["name"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: malformed COCO entry (missing or bad {exc})") from None
    if len(set(ids)) != len(ids):
        raise InputError(f"{path}: duplicate image ids")
    known = set(ids)
    bad = {int(a["image_id"]) for a in data["annotations"]} - known
    if bad:
        raise InputError(f"{path}: annotations refer to unknown image id(s) {sorted(bad)[:5]}")
    return data


def category_map(data: dict, schema: LabelSchema, path: Path) -> dict[int, int]:
    """COCO category id -> contiguous model label, by name; unknown names are an error."""
    names = class_names(schema)
    label_of = {n: i for i, n in enumerate(names) if i > 0}
    unknown = sorted({str(c["name"]) for c in data["categories"]} - set(label_of))
    if unknown:
        raise InputError(f"{path}: categories not in the label schema ({schema.source}): "
                         f"{', '.join(unknown)} (known: {', '.join(names[1:])})")
    return {int(c["id"]): label_of[str(c["name"])] for c in data["categories"]}


def coco_api(data: dict):
    """A quiet ``pycocotools.coco.COCO`` built from an in-memory dict."""
    from pycocotools.coco import COCO

    gt = COCO()
    gt.dataset = {**data, "annotations": [_with_area(a, i) for i, a in enumerate(data["annotations"], 1)]}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
    return gt


def _with_area(a: dict, i: int) -> dict:
    # COCOeval needs id, area and iscrowd on every ground-truth annotation
    out = {"iscrowd": 0, "id": i, **a}
    if "area" not in out:
        out["area"] = float(out["bbox"][2] * out["bbox"][3]) if "bbox" in out else 0.0
    return out


def read_image(path: Path) -> np.ndarray:
    """Photo -> (H, W, 3) uint8 RGB; one-line InputError when it cannot be read or decoded."""
    if not Path(path).is_file():
        raise InputError(f"{path}: image file not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot decode image")
    return np.ascontiguousarray(img[..., ::-1])


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the file header; InputError when it is not an image."""
    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"{path}: cannot decode image ({exc.__class__.__name__})") from None


def _clip_polygons(seg: list, w: int, h: int) -> tuple[list, bool]:
    out, clipped = [], False
    for poly in seg:
        xy = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
        c = np.clip(xy, 0, [w, h])
        clipped |= bool((c != xy).any())
        if len(c) >= 3:
            out.append(c.flatten().tolist())
    return out, clipped


class CocoSegmentation(Dataset):
    """Images of a COCO file as ``(image, target)`` pairs for torchvision's Mask R-CNN.

    image: float32 (3, H, W) in [0, 1]. target: boxes (N, 4) float32 x1 y1 x2 y2 pixel
    edges, labels (N,) int64 model labels, masks (N, H, W) uint8, area (N,), iscrowd (N,),
    image_id (int). Crowd annotations (``iscrowd`` 1) stay in the target with their label
    negated: Mask R-CNN then leaves the proposals that match them out of the box, class and
    mask losses, as neither objects nor background, so an uncertain
    region teaches nothing. (Left out, as torchvision's references do, it would be taught
    as background.)
    """

    def __init__(self, images: Path, annotations: Path | dict, schema: LabelSchema, transforms=None,
                 image_ids: list[int] | None = None, source: str | None = None):
        self.root = Path(images)
        self.source = source or str(annotations)
        self.data = annotations if isinstance(annotations, dict) else read_coco(annotations)
        self.cat_to_label = category_map(self.data, schema, self.source)
        self.schema = schema
        self.transforms = transforms
        imgs = {int(im["id"]): im for im in self.data["images"]}
        self.ids = [i for i in (image_ids if image_ids is not None else imgs) if i in imgs]
        self.images = [imgs[i] for i in self.ids]
        self.anns = defaultdict(list)
        for a in self.data["annotations"]:
            self.anns[int(a["image_id"])].append(a)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: images folder not found")
        missing = [im["file_name"] for im in self.images if not (self.root / im["file_name"]).is_file()]
        if missing:
            raise InputError(f"{self.source}: {len(missing)} image file(s) missing in {self.root}: "
                             + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else ""))
        for im in self.images:
            size = image_size(self.root / im["file_name"])
            if size != (int(im["width"]), int(im["height"])):
                raise InputError(f"{self.root / im['file_name']}: image is {size[0]}x{size[1]} but "
                                 f"{self.source} says {im['width']}x{im['height']}")
        self._warned = False

    def __len__(self) -> int:
        return len(self.images)

    def aspect_ratios(self) -> list[float]:
        return [int(im["width"]) / int(im["height"]) for im in self.images]

    def target(self, index: int) -> dict:
        im = self.images[index]
        w, h = int(im["width"]), int(im["height"])
        masks, labels = [], []
        clipped = 0
        for a in self.anns[int(im["id"])]:
            seg = a["segmentation"]
            if isinstance(seg, list):
                seg, was = _clip_polygons(seg, w, h)
                clipped += was
                if not seg:
                    continue
            try:
                m = decode_mask(seg, h, w)
            except Exception as exc:  # pycocotools raises bare TypeErrors on bad RLE
                raise InputError(f"{self.source}: bad segmentation in annotation {a.get('id')} "
                                 f"of {im['file_name']} ({exc})") from None
            if m.shape != (h, w) or not m.any():
                continue
            masks.append(m)
            label = self.cat_to_label[int(a["category_id"])]
            labels.append(-label if a.get("iscrowd", 0) else label)
        if clipped and not self._warned:
            logger.warning("%s: polygons outside the image were clipped (first in %s)",
                           self.source, im["file_name"])
            self._warned = True
        mt = torch.from_numpy(np.stack(masks).astype(np.uint8)) if masks else \
            torch.zeros((0, h, w), dtype=torch.uint8)
        labels = torch.tensor(labels, dtype=torch.int64)
        return {"boxes": boxes_from_masks(mt), "labels": labels,
                "masks": mt, "area": mt.flatten(1).sum(1).float(),
                "iscrowd": (labels < 0).to(torch.int64), "image_id": int(im["id"])}

    def __getitem__(self, index: int):
        im = self.images[index]
        path = self.root / im["file_name"]
        rgb = read_image(path)
        if rgb.shape[:2] != (int(im["height"]), int(im["width"])):
            raise InputError(f"{path}: decoded size {rgb.shape[1]}x{rgb.shape[0]} differs from the annotations")
        image = torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255)
        target = self.target(index)
        if self.transforms is not None:
            image, target = self.transforms(image, target)
        return image, target


def collate(batch):
    return tuple(zip(*batch))


class AspectRatioBatchSampler(Sampler):
    """Batches of images with similar aspect ratio (landscape vs portrait, and finer bins),
    so padded batches waste little; shuffled each epoch from ``seed + epoch``."""

    def __init__(self, aspect_ratios: list[float], batch_size: int, shuffle: bool = True, seed: int = 0):
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0
        edges = np.array([0.5, 0.75, 1.0, 1.33, 1.5, 2.0])
        self.groups = np.digitize(np.asarray(aspect_ratios), edges)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _batches(self) -> list[list[int]]:
        rng = random.Random(self.seed * 1000 + self.epoch)
        batches = []
        for g in np.unique(self.groups):
            idx = np.flatnonzero(self.groups == g).tolist()
            if self.shuffle:
                rng.shuffle(idx)
            batches += [idx[i:i + self.batch_size] for i in range(0, len(idx), self.batch_size)]
        if self.shuffle:
            rng.shuffle(batches)
        return batches

    def __iter__(self):
        return iter(self._batches())

    def __len__(self) -> int:
        return sum(math.ceil(int((self.groups == g).sum()) / self.batch_size) for g in np.unique(self.groups))


def split_ids(data: dict, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Random image split -> (train ids, val ids); at least one of each when possible."""
    ids = sorted(int(im["id"]) for im in data["images"])
    rng = random.Random(seed)
    rng.shuffle(ids)
    n_val = min(len(ids) - 1, max(1, round(len(ids) * fraction))) if len(ids) > 1 else 0
    return sorted(ids[n_val:]), sorted(ids[:n_val])


def list_images(folder: Path, names: list[str] | None = None) -> list[str]:
    """Image file names in ``folder`` (sorted), or check that ``names`` all exist there."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: images folder not found")
    if names is None:
        names = image_names(folder)
        if not names:
            raise InputError(f"{folder}: no images ({', '.join(IMAGE_EXTS)})")
        return names
    missing = [n for n in names if not (folder / n).is_file()]
    if missing:
        raise InputError(f"{folder}: {len(missing)} image file(s) missing: " + ", ".join(missing[:5]))
    return list(names)
