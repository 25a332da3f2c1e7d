"""Statue and plinth outlines of the Sakharov photos, semi-automatic (see README.md): OpenCV
GrabCut seeded by a hand-set rectangle, a prior (statue: dark pixels; plinth: the middle of
the rectangle) and hand strokes; the outlines found are written as the ``statue`` and
``plinth`` polygons of each photo into polygons.json (the hand-drawn labels are kept).

    .venv/bin/python benchmarks/data/saharov_parts/make_statue.py [SRC_DIR] [STEM ...]

SRC_DIR defaults to /work/shared/data/photogrammetrycourse_saharov32. Coordinates are
full-resolution pixels of the EXIF-upright photo (728x1092).
"""
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps

HERE = Path(__file__).resolve().parent
SRC = Path("/work/shared/data/photogrammetrycourse_saharov32")

# rect (x0, y0, x1, y1): outside is sure background. fg / bg: polylines drawn as sure
# foreground / background strokes {"pts": [[x, y], ...], "w": width} (corrections after looking).
CONFIG = {
    "IMG_3023": dict(rect=(195, 5, 490, 700),
                     fg=[dict(pts=[[305, 45], [318, 40], [332, 41], [343, 48], [348, 58]], w=3)],
                     bg=[dict(pts=[[443, 588], [468, 588]]), dict(pts=[[445, 590], [445, 633]], w=3),
                         dict(pts=[[463, 590], [463, 655]]), dict(pts=[[443, 690], [452, 690], [452, 702]], w=3)]),
    "IMG_3026": dict(rect=(160, 5, 410, 700),
                     bg=[dict(pts=[[199, 663], [219, 663]], w=3), dict(pts=[[202, 667], [202, 686], [208, 686]], w=3),
                         dict(pts=[[210, 668], [214, 676]], w=3)]),
    "IMG_3029": dict(rect=(185, 5, 440, 700)),
    "IMG_3032": dict(rect=(200, 5, 450, 700)),
    "IMG_3035": dict(rect=(250, 5, 490, 700)),
    "IMG_3038": dict(rect=(230, 5, 510, 700),
                     bg=[dict(pts=[[345, 575], [346, 603], [343, 611], [336, 617]], w=3)]),
    "IMG_3041": dict(rect=(260, 5, 490, 700),
                     bg=[dict(pts=[[479, 290], [475, 400], [467, 500], [452, 585]], w=5),
                         dict(pts=[[351, 548], [351, 610]], w=3), dict(pts=[[361, 550], [361, 605]], w=3),
                         dict(pts=[[266, 660], [266, 690]], w=3), dict(pts=[[274, 660], [274, 688]], w=3)]),
    "IMG_3044": dict(rect=(300, 5, 530, 700)),
    "IMG_3047": dict(rect=(270, 5, 510, 700)),
    "IMG_3050": dict(rect=(240, 5, 490, 700)),
}
# plinth: the granite boulder (not the flat paving slab under it); the statue found first
# is sure background for it
PLINTH = {
    "IMG_3023": dict(rect=(120, 680, 610, 1010),  # bronze plaque on the boulder: plinth
                     fg=[dict(pts=[[520, 890], [550, 890], [550, 975], [520, 975], [520, 890]], w=4)]),
    "IMG_3026": dict(rect=(40, 690, 680, 1010)),
    "IMG_3029": dict(rect=(40, 680, 715, 1010)),
    "IMG_3032": dict(rect=(80, 690, 660, 1010)),
    "IMG_3035": dict(rect=(80, 690, 620, 1010)),
    "IMG_3038": dict(rect=(128, 690, 620, 1010)),
    "IMG_3041": dict(rect=(50, 690, 690, 1010)),
    "IMG_3044": dict(rect=(40, 690, 665, 1010),  # strokes: the paving slab under the boulder
                     bg=[dict(pts=[[50, 970], [640, 972]], w=3), dict(pts=[[662, 895], [662, 965]], w=3),
                         dict(pts=[[625, 705], [665, 705], [665, 760]], w=3)]),
    "IMG_3047": dict(rect=(45, 690, 660, 993),
                     bg=[dict(pts=[[55, 910], [55, 990]], w=3), dict(pts=[[640, 905], [640, 975]]),
                         dict(pts=[[610, 978], [690, 978]], w=3), dict(pts=[[45, 730], [150, 730]]),
                         dict(pts=[[45, 755], [85, 755]], w=3), dict(pts=[[320, 981], [480, 977], [565, 969]], w=3)]),
    "IMG_3050": dict(rect=(40, 690, 690, 1010),
                     fg=[dict(pts=[[275, 920], [385, 920], [385, 990], [275, 990], [275, 920]])]),
}
CORE = 0.3  # plinth: the middle CORE fraction of the rectangle (each way) starts as sure boulder
DARK = 100  # HSV value below which a pixel in the rectangle starts as probable statue (dark bronze)
ITER = 8
EPS = 0.6  # px: polygon simplification tolerance (cv2.approxPolyDP)


def load(src: Path, stem: str) -> np.ndarray:
    im = ImageOps.exif_transpose(Image.open(src / f"{stem}.JPG")).convert("RGB")
    return cv2.cvtColor(np.asarray(im), cv2.COLOR_RGB2BGR)


def strokes(mask, items, value):
    for st in items:
        cv2.polylines(mask, [np.asarray(st["pts"], np.int32)], False, value, st.get("w", 5))


def grabcut(img: np.ndarray, cfg: dict, prior: np.ndarray, sure_bg: np.ndarray | None = None) -> np.ndarray:
    """(H, W) uint8 0/1: GrabCut inside ``cfg["rect"]`` from ``prior`` (uint8 GrabCut classes
    for the rectangle's pixels), strokes on top; largest 8-connected component, holes filled."""
    h, w = img.shape[:2]
    x0, y0, x1, y1 = cfg["rect"]
    m = np.full((h, w), cv2.GC_BGD, np.uint8)
    m[y0:y1, x0:x1] = prior[y0:y1, x0:x1]
    if sure_bg is not None:
        m[sure_bg.astype(bool)] = cv2.GC_BGD
    strokes(m, cfg.get("bg", []), cv2.GC_BGD)
    strokes(m, cfg.get("fg", []), cv2.GC_FGD)
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(0)
    cv2.grabCut(img, m, None, bgd, fgd, ITER, cv2.GC_INIT_WITH_MASK)
    r = ((m == cv2.GC_FGD) | (m == cv2.GC_PR_FGD)).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(r, 8)
    r = (lab == 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    cs, _ = cv2.findContours(r, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros_like(r)
    cv2.drawContours(out, cs, -1, 1, -1)
    return out


def statue_mask(img: np.ndarray, cfg: dict) -> np.ndarray:
    """The bronze figure: dark pixels of the rectangle start as probable statue."""
    prior = np.where(cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 2] < DARK, cv2.GC_PR_FGD, cv2.GC_PR_BGD)
    return grabcut(img, cfg, prior.astype(np.uint8))


def plinth_mask(img: np.ndarray, cfg: dict, statue: np.ndarray) -> np.ndarray:
    """The granite boulder: the rectangle's middle is sure plinth, the rest probable plinth."""
    x0, y0, x1, y1 = cfg["rect"]
    prior = np.full(img.shape[:2], cv2.GC_PR_FGD, np.uint8)
    cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * CORE / 2, (y1 - y0) * CORE / 2
    prior[int(cy - hy):int(cy + hy), int(cx - hx):int(cx + hx)] = cv2.GC_FGD
    return grabcut(img, cfg, prior, sure_bg=statue)


def outline(mask: np.ndarray) -> list[list[float]]:
    """The mask's outer contour as a polygon in pixel-edge coordinates (centres at +0.5)."""
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = cv2.approxPolyDP(max(cs, key=cv2.contourArea), EPS, True)[:, 0, :]
    return [[float(x) + 0.5, float(y) + 0.5] for x, y in c]


def main(argv):
    src = SRC
    if argv and Path(argv[0]).is_dir():
        src, argv = Path(argv[0]), argv[1:]
    path = HERE / "polygons.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    for stem in argv or sorted(CONFIG):
        img = load(src, stem)
        statue = statue_mask(img, CONFIG[stem])
        found = {"statue": outline(statue), "plinth": outline(plinth_mask(img, PLINTH[stem], statue))}
        e = data.setdefault(f"{stem}.JPG", {"width": img.shape[1], "height": img.shape[0],
                                            "orientation": "exif-upright", "polygons": []})
        e["polygons"] = ([{"label": k, "points": v} for k, v in found.items()]
                         + [p for p in e["polygons"] if p["label"] not in found])
        print(stem, {k: len(v) for k, v in found.items()}, "vertices", flush=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(dict(sorted(data.items())), indent=1))
    tmp.replace(path)


if __name__ == "__main__":
    main(sys.argv[1:])
