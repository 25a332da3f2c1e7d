"""One rendered scene on disk: a random statue in its surroundings, its views written as
photo, GT depth and GT label map (``images/``, ``gt/depth``, ``gt/labels``) with their
COCO entries, and the statue surface the views see (``gt/points.ply``)."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..core.coco import image_annotations
from ..core.colmap_io import View
from ..core.labels import LabelSchema
from . import randomise as dr
from .meshes import ScannedMesh, build_scanned
from .render import Scene, random_lighting
from .statue import MATERIALS, build_statue, random_statue, room
from .texture import FLOOR, GROUND


def gt_depth_path(gt: Path, image_name: str) -> Path:
    return Path(gt) / "depth" / (Path(image_name).stem + ".npy")


def gt_labels_path(gt: Path, image_name: str) -> Path:
    return Path(gt) / "labels" / (Path(image_name).stem + ".png")


def _room_palette(rng) -> np.ndarray:
    base = rng.uniform(0.25, 0.75, size=3)
    return np.stack([base * rng.uniform(0.5, 0.8), np.clip(base * rng.uniform(1.0, 1.3), 0, 1),
                     rng.uniform(0.45, 0.85, size=3)])


def make_scene(rng: np.random.Generator, schema: LabelSchema, scan: ScannedMesh | None = None,
               factors: dict | None = None, key: tuple[int, int] = (0, 0),
               backdrops: dr.Backdrops | None = None) -> tuple[Scene, dict]:
    """A random statue (procedural, or the given scan placed at random) in a random room.
    ``factors``: the randomisation factors that are on (synth/randomise.py), drawn from the
    streams of ``key`` = (seed, statue index). The record has ``top`` (statue top, m),
    ``bottom`` (lowest height photos frame, m), ``env``, ``max_dist`` (m, how far from
    the statue a camera may stand) and, where the statue has a face, ``head`` (the face's
    centroid, m; what bust photos aim at)."""
    on = factors or {}
    shape_rng = dr.factor_rng(*key, "backgrounds") if on.get("backgrounds") else None
    if scan is None:
        params = random_statue(rng)
        statue = build_statue(params, schema)
        material, texture_seed = params.material, params.texture_seed
        record = {"statue": asdict(params)}
        bottom = 0.0
    else:
        statue, placed = build_scanned(scan, rng, schema, shape_rng)
        material, texture_seed = str(rng.choice(MATERIALS)), int(rng.integers(2**31))
        record = {"scanned": {**placed, "material": material, "texture_seed": texture_seed}}
        # frame the figure and the top of its plinth (a bust's column is no subject)
        bottom = max(0.0, placed["plinth_height"] - 0.3 * placed["height"])
    # the plain scene's draws always happen, so the statue's stream is the same with or without factors
    room_mesh, kind = room(rng)
    lighting = random_lighting(rng)
    palette = _room_palette(rng)
    top = float(statue.vertices[:, 2].max())
    env, sky, plinth_material, randomised = "room", None, None, {}
    max_dist = 0.85 * float(room_mesh.vertices[:, 0].max())
    if on.get("materials"):
        material, plinth_material = dr.random_materials(dr.factor_rng(*key, "materials"))
        randomised["materials"] = {"statue": material, "plinth": plinth_material}
    if on.get("backgrounds"):
        rb = dr.factor_rng(*key, "backgrounds", 10_000)
        kinds = ["room", "street"] + (["photo"] if backdrops else [])
        env = str(rb.choice(kinds, p=[0.35, 0.3, 0.35] if backdrops else [0.55, 0.45]))
        if env == "room":
            room_mesh, kind = room(rb, half=float(rb.uniform(7, 13)), height=float(rb.uniform(3.5, 8)))
            palette = _room_palette(rb)
            max_dist = 0.85 * float(room_mesh.vertices[:, 0].max())
        elif env == "street":
            room_mesh, kind, free = dr.street(rb)
            palette, sky = dr.street_palette(rb), dr.random_sky(rb)
            max_dist = free - 1.0
        else:  # a photo behind a floor
            room_mesh, kind = dr.ground_quad(40.0, int(rb.choice([FLOOR, GROUND])))
            palette = _room_palette(rb) if rb.random() < 0.5 else dr.street_palette(rb)
            max_dist = 15.0
        randomised["backgrounds"] = {"env": env}
    if on.get("lighting"):
        rig = dr.random_rig(dr.factor_rng(*key, "lighting"), env, top)
        randomised["lighting"] = rig.to_dict()
    else:
        rig = lighting
    plinth_id = schema.by_name["plinth"].id if "plinth" in schema.by_name else None
    scene = Scene(statue, material, room_mesh, kind, rig, texture_seed, palette,
                  plinth_material=plinth_material, plinth_id=plinth_id, sky=sky)
    record.update({"lighting": {k: np.asarray(v).tolist() for k, v in asdict(lighting).items()},
                   "top": top, "bottom": bottom, "env": env, "max_dist": max_dist})
    face = schema.by_name.get("face")
    face_tris = statue.triangles[statue.labels == face.id] if face is not None else ()
    if len(face_tris):
        record["head"] = statue.vertices[face_tris].reshape(-1, 3).mean(0).tolist()
    if randomised:
        record["randomisation"] = randomised
    return scene, record


def _surface_samples(scene: Scene, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted random points on the statue's triangles -> points (n, 3), triangle ids (n,)."""
    V, T = scene.statue.vertices, scene.statue.triangles
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(T), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    swap = u + v > 1
    u[swap], v[swap] = 1 - u[swap], 1 - v[swap]
    pts = a[tri] + u[:, None] * (b[tri] - a[tri]) + v[:, None] * (c[tri] - a[tri])
    return pts, tri


def write_view(out: Path, v: View, image: np.ndarray, depth: np.ndarray, labels: np.ndarray,
                schema: LabelSchema, coco_images: list, coco_anns: list, quality: int = 95) -> None:
    """Write one rendered view (RGB image, depth, label map) and append its COCO entries."""
    cv2.imwrite(str(out / "images" / v.name), image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    np.save(gt_depth_path(out / "gt", v.name), depth)
    cv2.imwrite(str(gt_labels_path(out / "gt", v.name)), labels)
    image_id = len(coco_images) + 1
    coco_images.append({"id": image_id, "file_name": v.name, "width": v.width, "height": v.height})
    coco_anns += image_annotations(labels, image_id, schema, first_id=len(coco_anns) + 1)


def render_view(scene: Scene, v: View, i: int, factors: dict, key: tuple[int, int], record: dict,
                backdrops: dr.Backdrops | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Render view ``i`` with the per-view factors (occluders, backdrop photo, camera effects)
    -> image (H, W, 3) uint8, depth, labels, and the view's record."""
    occ = post = backdrop = None
    rec = {"name": v.name}
    if factors.get("occluders"):
        clear = float(np.linalg.norm(scene.statue.vertices[:, :2], axis=1).max())
        occ = dr.random_occluders(dr.factor_rng(*key, "occluders", i), v, clear, record["top"])
        rec["occluders"] = occ.kinds if occ else []
    walls = False
    if backdrops and factors.get("backgrounds"):
        rb = dr.factor_rng(*key, "backgrounds", i)
        # photo env: behind the floor; streets: instead of the sky; rooms: on the walls
        if record["env"] == "photo" or rb.random() < 0.4:
            backdrop, rec["backdrop"] = backdrops.sample(rb, v.width, v.height)
            walls = record["env"] == "room"
            rec["backdrop"]["on"] = {"room": "walls", "street": "sky", "photo": "background"}[record["env"]]
    if factors.get("camera"):
        post = dr.random_post(dr.factor_rng(*key, "camera", 10_000 + i), v.width)
        rec["camera"] = post
    color, depth, labels = scene.render_linear(v, occ, backdrop, walls)
    return dr.apply_camera(color, depth, labels, post), depth, labels, rec


def render_views(scene: Scene, views: list[View], out: Path, schema: LabelSchema,
                 coco_images: list, coco_anns: list, desc: str, factors: dict | None = None,
                 key: tuple[int, int] = (0, 0), record: dict | None = None,
                 backdrops: dr.Backdrops | None = None) -> list[dict]:
    """Render and write the views (see :func:`render_view`, :func:`write_view`); returns
    each view's record."""
    recs = []
    for i, v in enumerate(tqdm(views, desc=desc, unit="view", leave=False)):
        image, depth, labels, rec = render_view(scene, v, i, factors or {}, key, record or {"env": "room"},
                                                backdrops)
        quality = rec.get("camera", {}).get("jpeg_quality", 95)
        write_view(out, v, image, depth, labels, schema, coco_images, coco_anns, quality)
        recs.append(rec)
    return recs


def visible_surface(scene: Scene, views: list[View], n: int, rng) -> dict:
    """PLY fields of ``n`` random statue surface points, those that some view sees:
    x y z, colour (the albedo) and scalar_label."""
    pts, tri = _surface_samples(scene, n, rng)
    seen = np.zeros(len(pts), bool)
    for v in views:
        seen |= scene.statue_visible(pts, v.center)
    pts, tri = pts[seen], tri[seen]
    geom = np.zeros(len(pts), np.int64)  # all statue
    rgb = (np.clip(scene.albedo(pts, geom, tri), 0, 1) * 255 + 0.5).astype(np.uint8)
    return {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "red": rgb[:, 0], "green": rgb[:, 1],
            "blue": rgb[:, 2], "scalar_label": scene.statue.labels[tri].astype(np.uint8)}
