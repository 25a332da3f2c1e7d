"""Phone photos as they come: EXIF orientation, EXIF focal length, HEIC/HEIF, big photos.

COLMAP reads pixels as stored and ignores the EXIF orientation tag, cannot decode
HEIC, and its EXIF focal prior assumes a 36 mm wide sensor. :func:`prepare` therefore
writes upright copies (JPEG, quality 95) of the photos that need one -- rotated by their
EXIF orientation, decoded from HEIC, or larger than ``max_photo_size`` -- into the
workspace, and links the others unchanged; every later stage reads that folder.

:func:`camera_groups` gives one camera per (EXIF make, model, 35 mm focal length, upright
size), with the EXIF focal length as the focal prior in pixels.
"""
from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps

from .. import logger
from ..core.errors import InputError

HEIC_EXTS = {".heic", ".heif"}
EXIF_ORIENTATION, EXIF_MAKE, EXIF_MODEL = 0x0112, 0x010F, 0x0110
EXIF_IFD, EXIF_FOCAL, EXIF_FOCAL35 = 0x8769, 0x920A, 0xA405
EXIF_PIXEL_X, EXIF_PIXEL_Y = 0xA002, 0xA003
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)  # CIPA DC-004: 35 mm equivalents are by diagonal
ROTATED = {5, 6, 7, 8}  # orientations that swap width and height
MIN_SIDE = 32  # px: a smaller photo holds no SIFT feature to register it by


@dataclass(frozen=True)
class PhotoInfo:
    """What the EXIF says about one photo. ``size`` is the upright (width, height) in px,
    after the orientation is applied."""
    size: tuple[int, int]
    orientation: int = 1
    make: str | None = None
    model: str | None = None
    focal35_mm: float | None = None

    @property
    def focal_px(self) -> float | None:
        """EXIF 35 mm-equivalent focal length in px of the upright image (by the diagonal:
        a 4:3 phone photo's 26 mm is 0.75 x its longer side)."""
        if not self.focal35_mm:
            return None
        return self.focal35_mm * math.hypot(*self.size) / FULL_FRAME_DIAGONAL_MM


def _heic_support() -> None:
    try:
        import pillow_heif
    except ImportError:
        raise InputError("HEIC/HEIF photos need the registry package pillow-heif "
                         "(pip install pillow-heif)") from None
    pillow_heif.register_heif_opener()


def open_image(path: Path) -> Image.Image:
    """PIL image of ``path`` (HEIC/HEIF through pillow-heif, InputError when it is missing)."""
    if Path(path).suffix.lower() in HEIC_EXTS:
        _heic_support()
    return Image.open(path)


def photo_info(path: Path) -> PhotoInfo:
    """EXIF orientation, make, model and 35 mm focal length of ``path`` (header only).
    Raises InputError when the orientation tag rotates by 90 degrees but the stored pixels
    already are the EXIF pixel size transposed (rotated once by an editor that kept the tag:
    applying the tag would turn the photo sideways)."""
    with open_image(path) as im:
        w, h = im.size
        exif = im.getexif()
    orientation = int(exif.get(EXIF_ORIENTATION, 1) or 1)
    if orientation not in range(1, 9):
        orientation = 1
    sub = exif.get_ifd(EXIF_IFD)
    ex, ey = sub.get(EXIF_PIXEL_X), sub.get(EXIF_PIXEL_Y)
    if orientation in ROTATED and ex and ey and ex != ey and (int(ex), int(ey)) == (h, w):
        raise InputError(f"{path}: EXIF orientation {orientation} rotates by 90 degrees, but the pixels "
                         f"({w}x{h}) are already the EXIF size {ex}x{ey} turned; re-save the photo "
                         "with its orientation reset to 1")
    focal35 = sub.get(EXIF_FOCAL35)
    # some phones only write the true focal length; without a sensor size it cannot be used
    size = (h, w) if orientation in ROTATED else (w, h)

    def text(tag):
        v = exif.get(tag)
        return str(v).strip("\x00 ").strip() or None if v is not None else None

    return PhotoInfo(size=size, orientation=orientation, make=text(EXIF_MAKE), model=text(EXIF_MODEL),
                     focal35_mm=float(focal35) if focal35 else None)


def needs_copy(path: Path, info: PhotoInfo, max_photo_size: int) -> bool:
    return (path.suffix.lower() in HEIC_EXTS or info.orientation != 1
            or (max_photo_size > 0 and max(info.size) > max_photo_size))


def prepared_name(name: str) -> str:
    """Name of a photo in the prepared folder: HEIC becomes ``<name>.jpg``."""
    return f"{name}.jpg" if Path(name).suffix.lower() in HEIC_EXTS else name


def load_upright(path: Path, max_size: int = 0) -> Image.Image:
    """RGB pixels of ``path`` with the EXIF orientation applied, longest side at most
    ``max_size`` (0 = as stored). JPEGs are decoded at a reduced scale where that suffices
    (``draft``), so a 48 MP photo never sits in memory at full size."""
    with open_image(path) as im:
        if max_size > 0 and im.format == "JPEG":
            w, h = im.size
            im.draft("RGB", (max(1, w * max_size // max(w, h)), max(1, h * max_size // max(w, h))))
        im = ImageOps.exif_transpose(im).convert("RGB")
    if max_size > 0 and max(im.size) > max_size:
        s = max_size / max(im.size)
        im = im.resize((max(1, round(im.width * s)), max(1, round(im.height * s))), Image.LANCZOS)
    return im


def upright_exif(im: Image.Image) -> Image.Exif:
    """The EXIF of an upright copy made by :func:`load_upright`: the photo's own (camera,
    date, exposure: what an archive's record of the photo needs), without the orientation
    (already applied) and with the pixel size of the copy."""
    exif = im.getexif()
    exif.pop(EXIF_ORIENTATION, None)
    sub = exif.get_ifd(EXIF_IFD)
    if EXIF_PIXEL_X in sub or EXIF_PIXEL_Y in sub:
        sub[EXIF_PIXEL_X], sub[EXIF_PIXEL_Y] = im.size
    return exif


def prepare(images: Path, names: list[str], infos: dict[str, PhotoInfo], out: Path,
            max_photo_size: int) -> tuple[Path, list[str], dict[str, PhotoInfo]]:
    """Folder, names and infos COLMAP should read. When no photo needs a copy this is
    ``images`` itself; otherwise ``out`` (written under a temporary name, then renamed),
    holding upright JPEG copies of those that do and hard links (or copies) of the rest.
    Infos of resized copies have their sizes scaled."""
    todo = [n for n in names if needs_copy(images / n, infos[n], max_photo_size)]
    if not todo:
        return images, names, infos
    from tqdm import tqdm
    logger.info("%d photo(s) need an upright/decoded/smaller copy (orientation, HEIC or > %d px): writing %s",
                len(todo), max_photo_size, out)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    new_names, new_infos = [], {}
    for n in tqdm(names, desc="prepare photos", unit="photo", disable=len(todo) < 4):
        dst = tmp / prepared_name(n)
        dst.parent.mkdir(parents=True, exist_ok=True)
        info = infos[n]
        if n in todo:
            im = load_upright(images / n, max_photo_size)
            im.save(dst, "JPEG", quality=95, exif=upright_exif(im))
            info = PhotoInfo(im.size, 1, info.make, info.model, info.focal35_mm)
        else:
            try:
                os.link(images / n, dst)
            except OSError:
                shutil.copy2(images / n, dst)
        new_names.append(prepared_name(n))
        new_infos[prepared_name(n)] = info
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return out, new_names, new_infos


def check_copies(images: Path, names: list[str], need: int) -> None:
    """Warn about photos that are byte-identical copies of an earlier one (a copy adds no
    baseline); InputError when fewer than ``need`` different photos are left."""
    from ..core.reruns import file_sha256

    first: dict[str, str] = {}
    copies = []
    for n in names:
        key = file_sha256(Path(images) / n)
        if key in first:
            copies.append(f"{n} = {first[key]}")
        else:
            first[key] = n
    if len(first) < need:
        raise InputError(f"{images}: only {len(first)} different photo(s) among {len(names)} (the others are "
                         f"identical copies, e.g. {copies[0]}); identical photos have no baseline, "
                         f"need at least {need} taken from different places")
    if copies:
        logger.warning("%d photo(s) are identical copies of others and add no baseline: %s", len(copies),
                       ", ".join(copies[:5]) + (", ..." if len(copies) > 5 else ""))


def camera_groups(infos: dict[str, PhotoInfo], per_image: bool = False) -> list[tuple[list[str], float | None]]:
    """One camera per (make, model, 35 mm focal, upright size): [(names, focal prior px or
    None)], in name order. ``per_image``: one camera per photo."""
    groups: dict[tuple, list[str]] = {}
    for n in sorted(infos):
        i = infos[n]
        key = (n,) if per_image else (i.make, i.model, i.focal35_mm, i.size)
        groups.setdefault(key, []).append(n)
    return [(ns, infos[ns[0]].focal_px) for ns in groups.values()]


def as_array(im: Image.Image, gray: bool = False) -> np.ndarray:
    """(H, W, 3) uint8 RGB or (H, W) uint8 gray pixels of a PIL image."""
    return np.asarray(im.convert("L" if gray else "RGB"))


COLMAP_IMAGE_EXTS = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".ppm", ".pgm"}


def list_images(images: Path, mask_dir: Path | None = None) -> tuple[list[str], dict[str, PhotoInfo]]:
    """Readable image files under ``images`` (relative names, sorted) and their EXIF
    (:class:`.images.PhotoInfo`, upright sizes). Unreadable files are skipped with one
    warning naming them; fewer than 3 usable images, a HEIC file without pillow-heif or a
    photo whose EXIF orientation disagrees with its size is an InputError."""
    images = Path(images)
    if not images.is_dir():
        raise InputError(f"{images}: not a folder of images")
    exts = COLMAP_IMAGE_EXTS | HEIC_EXTS
    files = sorted(p for p in images.rglob("*") if p.is_file() and p.suffix.lower() in exts
                   and not any(part.startswith(".") for part in p.relative_to(images).parts))
    if not files:
        raise InputError(f"{images}: no image files ({', '.join(sorted(exts))})")
    names, infos, bad = [], {}, []
    for p in files:
        heic = p.suffix.lower() in HEIC_EXTS
        if heic:
            _heic_support()  # one-line error naming the package when missing
        try:
            info = photo_info(p)
            ok = heic or cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_8) is not None
        except InputError:
            raise
        except Exception:  # noqa: BLE001 - any decoder failure means "unreadable"
            ok = False
        if not ok or min(info.size) < MIN_SIDE:  # no features in a thumbnail: it cannot register
            bad.append(p.name)
            continue
        name = p.relative_to(images).as_posix()
        names.append(name)
        infos[name] = info
    if bad:
        logger.warning("skipping %d unreadable image(s) or smaller than %d px in %s: %s", len(bad), MIN_SIDE,
                       images, ", ".join(bad))
    if len(names) < 3:
        raise InputError(f"{images}: {len(names)} readable image(s), need at least 3")
    check_copies(images, names, 2)
    if mask_dir is not None:
        mask_dir = Path(mask_dir)
        if not mask_dir.is_dir():
            raise InputError(f"{mask_dir}: mask folder does not exist")
        missing = [n for n in names if not (mask_dir / f"{n}.png").exists()]
        if missing:
            logger.warning("no keypoint mask for %d image(s) (e.g. %s): all their keypoints are kept",
                           len(missing), missing[0])
    return names, infos
