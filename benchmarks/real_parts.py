"""Part labels on real photos against hand-drawn labels (benchmarks/data/*_parts).

Scores, per photo and per part, each method whose output is given:

- ``--prior DIR``: the pose prior alone (``heritage3d prior PHOTOS --out DIR``);
- ``--segments DIR``: the segmenter alone (``heritage3d segment PHOTOS --out DIR --no-prior``);
- ``--workspace WS`` (repeatable, ``NAME=WS``): the fused model's labels propagated back
  into the photos (``WS/model/views/<stem>.png``), e.g. after ``run`` and after ``adapt``.

IoU per part over all labelled photos (intersections and unions summed), with sides and
with the sides merged (face, hand, leg); statue IoU (parts + body, the plinth outside);
pixels marked ignore count for nothing. Examples::

    python benchmarks/real_parts.py --labels benchmarks/data/saharov_parts \\
        --prior /tmp/sak_prior --workspace run=/tmp/sak --markdown docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from _markdown import add_markdown_arg, md_table, write_section

sys.path.insert(0, str(Path(__file__).parent / "data"))
from parts_labels import load_labels  # noqa: E402

from heritage3d.core.labels import BACKGROUND, load_probs, load_schema  # noqa: E402
from heritage3d.segment.predict import label_map  # noqa: E402

SCHEMA = load_schema(None)
PARTS = ["face", "left_hand", "right_hand", "left_leg", "right_leg"]
MERGED = {"face": ["face"], "hand": ["left_hand", "right_hand"], "leg": ["left_leg", "right_leg"]}


def from_probs(folder: Path, name: str) -> np.ndarray | None:
    """The argmax label map of a segments-format folder's photo (None: no probs there)."""
    path = Path(folder) / "probs" / f"{Path(name).stem}.npz"
    if not path.exists():
        return None
    return label_map(*load_probs(path))


def from_views(ws: Path, name: str) -> np.ndarray | None:
    """The propagated labels of a workspace's photo (WS/model/views/<stem>.png)."""
    path = Path(ws) / "model" / "views" / f"{Path(name).stem}.png"
    if not path.exists():
        return None
    import cv2
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def statue(labels: np.ndarray) -> np.ndarray:
    outside = [p.id for p in SCHEMA.parts if not p.in_statue]
    return (labels != BACKGROUND) & ~np.isin(labels, outside)


def counts(pred: np.ndarray | None, gt: np.ndarray, ignore: np.ndarray) -> dict[str, tuple[int, int]]:
    """(intersection, union) per part, per merged part and of the statue, ignore excluded."""
    if pred is None:
        pred = np.full_like(gt, BACKGROUND)
    if pred.shape != gt.shape:
        raise SystemExit(f"prediction {pred.shape} and labels {gt.shape} differ in size")
    keep = ~ignore
    out = {}
    for name in PARTS:
        a, b = (pred == SCHEMA[name].id) & keep, (gt == SCHEMA[name].id) & keep
        out[name] = (int((a & b).sum()), int((a | b).sum()))
    for name, members in MERGED.items():
        ids = [SCHEMA[m].id for m in members]
        a, b = np.isin(pred, ids) & keep, np.isin(gt, ids) & keep
        out[name] = (int((a & b).sum()), int((a | b).sum()))
    a, b = statue(pred) & keep, statue(gt) & keep
    out["statue"] = (int((a & b).sum()), int((a | b).sum()))
    return out


def iou(c: tuple[int, int]) -> float:
    return c[0] / c[1] if c[1] else float("nan")


def score(method, labels: dict) -> tuple[dict, dict]:
    """Totals and per-photo counts of one method (a function name -> label map)."""
    total, per = {}, {}
    for name, (gt, ignore, _) in labels.items():
        c = counts(method(name), gt, ignore)
        per[name] = c
        for k, v in c.items():
            total[k] = tuple(np.add(total.get(k, (0, 0)), v))
    return total, per


def summary(total: dict) -> dict[str, float]:
    sides = [iou(total[p]) for p in PARTS if total[p][1]]
    merged = [iou(total[p]) for p in MERGED if total[p][1]]
    return {"miou_sides": float(np.mean(sides)), "miou_merged": float(np.mean(merged)),
            "statue": iou(total["statue"]), **{p: iou(total[p]) for p in [*PARTS, *MERGED]}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--labels", type=Path, required=True, help="A hand-label folder (benchmarks/data/*_parts).")
    ap.add_argument("--prior", type=Path, help="Output of `heritage3d prior` on the photos.")
    ap.add_argument("--segments", type=Path, help="Output of `heritage3d segment --no-prior` on the photos.")
    ap.add_argument("--workspace", action="append", default=[], help="NAME=WS: a fused workspace (repeatable).")
    ap.add_argument("--per-photo", action="store_true", help="Also print each photo's mIoU.")
    add_markdown_arg(ap)
    args = ap.parse_args()
    labels = load_labels(args.labels)
    methods = {}
    if args.prior:
        methods["prior alone (per view)"] = lambda n: from_probs(args.prior, n)
    if args.segments:
        methods["segmenter alone (per view)"] = lambda n: from_probs(args.segments, n)
    for item in args.workspace:
        name, _, ws = item.rpartition("=")
        methods[f"fused, propagated ({name or ws})"] = lambda n, ws=Path(ws): from_views(ws, n)
    rows, photo_rows = [], []
    for title, fn in methods.items():
        total, per = score(fn, labels)
        s = summary(total)
        rows.append([title, f"{s['miou_sides']:.3f}", f"{s['miou_merged']:.3f}", f"{s['statue']:.3f}",
                     *(f"{s[p]:.2f}" for p in [*PARTS, "hand", "leg"])])
        for name, c in per.items():
            ps = summary(c)
            photo_rows.append([title, name, f"{ps['miou_sides']:.3f}", f"{ps['statue']:.3f}",
                               *(f"{iou(c[p]):.2f}" for p in PARTS)])
    head = ["method", "part mIoU (sides)", "part mIoU (merged)", "statue IoU", *PARTS, "hand", "leg"]
    table = md_table(head, rows)
    print(f"{args.labels.name}: {len(labels)} photos with hand-drawn labels\n{table}")
    per_table = md_table(["method", "photo", "mIoU (sides)", "statue IoU", *PARTS], photo_rows)
    if args.per_photo:
        print(per_table)
    if args.markdown:
        write_section("real_parts", [
            f"Parts against the hand-drawn labels of `benchmarks/data/{args.labels.name}` ({len(labels)} photos; "
            "IoU over all photos, ignore regions excluded; a part absent from a photo and its prediction counts "
            "nothing):", table, "Per photo:", per_table],
            title=f"Parts on real photos: {args.labels.name}", path=args.markdown, notes=args.markdown_note)


if __name__ == "__main__":
    main()
