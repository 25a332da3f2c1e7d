"""Per-view class probabilities for fusion: the segment stage's ``probs/*.npz`` or COCO
annotations / results, fitted to the workspace's undistorted views.

Channels follow :func:`classes_of`: background, body, then the schema's parts.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from ..core.coco import decode_mask
from ..core.colmap_io import View
from ..core.errors import InputError
from ..core.io import read_json
from ..core.labels import BACKGROUND, BODY, LabelSchema, load_probs
from ..core.views import fit_to_view


def classes_of(schema: LabelSchema) -> np.ndarray:
    """Label values of the fusion classes, in channel order: background, body, parts."""
    return np.array([BACKGROUND, BODY, *schema.part_ids], np.int64)


# ---------------------------------------------------------------------------
# class-probability sources
# ---------------------------------------------------------------------------
class MaskSource:
    """Per-view class probabilities (C, H, W) float32 over :func:`classes_of`.

    ``raw(view)`` gives them at the masks' own resolution; ``probs(view, photo)`` fits
    them to the workspace view (see :meth:`fit`); ``photo`` is the pycolmap camera of
    the original photo (:func:`heritage3d.core.views.photo_cameras`), None when the
    view is the photo."""

    kind = "?"
    has_statue = True  # the masks tell statue from surroundings (a statue mask or background)
    nearest = True  # resampling: nearest for hard masks, linear for soft probabilities
    path: Path

    def raw(self, view: View) -> np.ndarray | None:
        raise NotImplementedError

    def files(self) -> list[Path]:
        return [self.path]

    def probs(self, view: View, photo=None) -> np.ndarray | None:
        a = self.raw(view)
        return None if a is None else self.fit(a, view, photo)

    def fit(self, a: np.ndarray, view: View, photo=None) -> np.ndarray:
        """Masks of the original photo (C, h, w) of camera ``photo`` -> the workspace
        view (C, H, W), see :func:`fit_to_view`."""
        return fit_to_view(a, view, photo, self.nearest, str(self.path))


class AnnotationSource(MaskSource):
    """COCO annotations or results (RLE / polygons) -> probabilities.

    A pixel inside a part mask gets that part (the highest-scoring mask where masks
    overlap) with the mask's ``score`` (1 for annotations); the rest of the
    probability goes to ``body`` inside the image's ``statue`` mask and to
    background outside it. Files without any statue mask make every non-part pixel
    body (``has_statue`` False: fusion then finds the statue, anatomy.statue,
    unless ``keep_surroundings``)."""

    kind = "annotations"

    def __init__(self, path: Path, schema: LabelSchema):
        self.path, self.schema = Path(path), schema
        data = read_json(self.path)
        if isinstance(data, list):  # bare COCO results need image names
            data = {"annotations": data}
        if not isinstance(data, dict) or "annotations" not in data:
            raise InputError(f"{self.path}: not a COCO file (no 'annotations')")
        images = {im["id"]: im for im in data.get("images", [])}
        cats = {c["id"]: c["name"] for c in data.get("categories", [])} or {
            lab.id: lab.name for lab in (*schema.parts, schema.statue)}
        unknown = sorted({n for n in cats.values() if n not in schema.by_name or n == schema.body.name})
        if unknown:
            raise InputError(f"{self.path}: unknown label names {', '.join(unknown)} "
                             f"(schema {schema.source} has {', '.join(schema.part_names)}, statue)")
        self.cat_to_label = {cid: schema[n].id for cid, n in cats.items()}
        self.by_name: dict[str, list[dict]] = defaultdict(list)
        self.size: dict[str, tuple[int, int]] = {}
        for im in images.values():
            self.by_name[im["file_name"]]  # images without annotations are still covered
            self.size[im["file_name"]] = (int(im["width"]), int(im["height"]))
        for a in data["annotations"]:
            name = a.get("file_name") or images.get(a.get("image_id"), {}).get("file_name")
            if name is None:
                raise InputError(f"{self.path}: annotation {a.get('id')} names no known image")
            if a.get("category_id") not in self.cat_to_label:
                raise InputError(f"{self.path}: annotation {a.get('id')} has unknown "
                                 f"category {a.get('category_id')}")
            self.by_name[name].append(a)
        if not data["annotations"]:  # e.g. a wall: nothing to fuse, not a model of everything
            raise InputError(f"{self.path}: no statue or part mask in any view (no annotations)")
        self.has_statue = any(self.cat_to_label[a["category_id"]] == schema.statue.id
                              for anns in self.by_name.values() for a in anns)

    def raw(self, view: View) -> np.ndarray | None:

        name = view.name if view.name in self.by_name else None
        if name is None:
            return None
        classes = classes_of(self.schema)
        w, h = self.size.get(name, (view.width, view.height))
        seg0 = next((a["segmentation"] for a in self.by_name[name]
                     if isinstance(a["segmentation"], dict) and "size" in a["segmentation"]), None)
        if seg0 is not None:
            h, w = (int(s) for s in seg0["size"])
        part = np.full((h, w), -1, np.int16)
        score = np.zeros((h, w), np.float32)
        statue = np.zeros((h, w), bool) if self.has_statue else np.ones((h, w), bool)
        for a in sorted(self.by_name[name], key=lambda a: a.get("score", 1.0)):
            m = decode_mask(a["segmentation"], h, w)
            if m.shape != (h, w):
                raise InputError(f"{self.path}: mask of annotation {a.get('id')} is "
                                 f"{m.shape[1]}x{m.shape[0]}, image {name} is {w}x{h}")
            lab = self.cat_to_label[a["category_id"]]
            if lab == self.schema.statue.id:
                statue |= m
                continue
            part[m] = int(np.flatnonzero(classes == lab)[0])
            score[m] = float(a.get("score", 1.0))
        # the rest of each pixel's probability: body inside the statue, else background
        rest = (statue | (part >= 0)).astype(np.int64).ravel()
        flat = np.arange(h * w)
        score, part = score.ravel(), part.ravel().astype(np.int64)
        out = np.zeros((len(classes), h * w), np.float32)
        out[rest, flat] = 1.0 - score
        has = part >= 0
        out[part[has], flat[has]] += score[has]
        out = out.reshape(len(classes), h, w)
        return out


class SegmentSource(MaskSource):
    """The segment stage's ``SEG/probs/<image stem>.npz``: ``probs`` (K, H, W) and
    ``label_ids`` (K,) (255 background, 0 body, part ids)."""

    kind = "segments"
    nearest = False

    def __init__(self, path: Path, schema: LabelSchema, allow_empty: bool = False):
        self.path, self.schema = Path(path), schema
        if not (self.path / "probs").is_dir():
            raise InputError(f"{self.path}: no probs/ folder (run segment first)")
        self.stems = {p.stem: p for p in (self.path / "probs").glob("*.npz")}
        if not self.stems and not allow_empty:
            raise InputError(f"{self.path / 'probs'}: no .npz probability files")

    def raw(self, view: View) -> np.ndarray | None:
        path = self.stems.get(Path(view.name).stem)
        if path is None:
            return None
        p, ids = load_probs(path)
        classes = classes_of(self.schema)
        index = {int(c): i for i, c in enumerate(classes)}
        unknown = sorted(int(i) for i in ids if int(i) not in index)
        if unknown:
            raise InputError(f"{path}: unknown label ids {unknown} (schema {self.schema.source})")
        if p.ndim != 3 or len(p) != len(ids):
            raise InputError(f"{path}: probs must be (K, H, W) with K = len(label_ids)")
        out = np.zeros((len(classes),) + p.shape[1:], np.float32)
        for k, i in enumerate(ids):
            out[index[int(i)]] += p[k]
        return out

    def files(self) -> list[Path]:
        return sorted(self.stems.values())


class PriorSource(MaskSource):
    """The pose prior (``SEG/prior``, :mod:`heritage3d.prior`) combined with another source.

    Where the prior found a figure in a view, a pixel's probabilities are the weighted
    mean ``(w W p_prior + (1 - w) p_other) / (w W + 1 - w)``: ``w`` the prior's weight,
    ``W`` its own per-pixel weight (1 over a found figure, 0 outside a face found alone).
    The prior knows figures, not plinths: its background share is split between
    background and the parts outside the statue (a plinth) as the other source splits
    them. Views where the prior found nothing take the other source alone; without
    another source, the prior alone (and those views give no votes); a prior that found
    nothing in any view (a statue that is no human figure) leaves the other source alone."""

    kind = "segments+prior"
    nearest = False

    def __init__(self, prior: Path, other: MaskSource | None, schema: LabelSchema, weight: float):
        self.prior = SegmentSource(prior, schema, allow_empty=other is not None)
        self.other, self.weight = other, float(weight)
        self.path = other.path if other is not None else self.prior.path
        self.kind = f"{other.kind}+prior" if other is not None else "prior"
        classes = classes_of(schema)
        self.outside = np.flatnonzero(np.isin(classes, schema.outside_ids))

    def files(self) -> list[Path]:
        return (self.other.files() if self.other is not None else []) + self.prior.files()

    def probs(self, view: View, photo=None) -> np.ndarray | None:
        other = self.other.probs(view, photo) if self.other is not None else None
        raw = self.prior.raw(view)
        if raw is None:
            return other
        p = self.prior.fit(raw, view, photo)
        if other is None:
            return p
        w = self.weight * self.prior.fit(load_weight(self.prior.stems[Path(view.name).stem], raw.shape[1:])[None],
                                         view, photo)[0]
        if len(self.outside):  # the prior's background, split as the other source splits it
            split = other[[0, *self.outside]]
            split = split / np.maximum(split.sum(0, keepdims=True), 1e-6)
            p = p.copy()
            p[[0, *self.outside]] = p[0] * split
        return (w * p + (1 - self.weight) * other) / (w + 1 - self.weight)


def load_weight(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """The prior's per-pixel weight (H, W) float32 in [0, 1] from its npz (1 where absent)."""
    with np.load(path) as z:
        if "weight" not in z:
            return np.ones(shape, np.float32)
        return z["weight"].astype(np.float32) / 255.0


def mask_source(segments: Path | None, annotations: Path | None, schema: LabelSchema,
                prior: Path | None = None, prior_weight: float = 0.5) -> MaskSource:
    """The fusion's class probabilities: ``segments`` or ``annotations`` (one of them, or
    neither with a ``prior``), combined with the ``prior`` folder when given."""
    if segments is not None and annotations is not None:
        raise InputError("give exactly one of --segments or --annotations")
    if segments is None and annotations is None and prior is None:
        raise InputError("give exactly one of --segments or --annotations (or a pose prior)")
    other = (SegmentSource(segments, schema) if segments is not None
             else AnnotationSource(annotations, schema) if annotations is not None else None)
    if prior is None:
        return other
    return PriorSource(prior, other, schema, prior_weight)
