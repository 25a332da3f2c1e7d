"""Scanned statues in synth: region files, mesh loading, placement and their GT."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import plyfile
import pytest
from numpy.testing import assert_array_equal

from heritage3d.core.coco import decode_mask
from heritage3d.core.colmap_io import View
from heritage3d.core.errors import InputError
from heritage3d.core.geometry import intrinsics, look_at, project
from heritage3d.core.labels import load_schema
from heritage3d.synth import SynthConfig, gt_labels_path, main
from heritage3d.synth.meshes import (DEFAULT_REGIONS, ScannedMesh, build_scanned, find_region_file,
                                     load_meshes, load_region_file, read_mesh)
from heritage3d.synth.preview import write_preview
from heritage3d.synth.render import Lighting, Scene
from heritage3d.synth.statue import room

REPO = Path(__file__).resolve().parents[2]
SCHEMA = load_schema()

# A made-up figure in a frame of its own: y up, facing -x, so its anatomical right is
# front x up = -z and its left +z. Torso box, head sphere, nose, two hand spheres.
HEAD, NOSE = np.array([0.0, 0.8, 0.0]), np.array([-0.2, 0.8, 0.0])
LEFT_HAND, RIGHT_HAND = np.array([0.0, 0.2, 0.45]), np.array([0.0, 0.2, -0.45])
REGIONS = """\
mesh: {mesh}
up: +y
front: -x
height_m: 1.5
regions:
  - {{label: face, sphere: {{center: [-0.3, 0.8, 0.0], radius: 0.22}}}}
  - {{label: left_hand, sphere: {{center: [0.0, 0.2, 0.45], radius: 0.12}}}}
  - {{label: right_hand, box: {{min: [-0.2, 0.0, -0.7], max: [0.2, 0.4, -0.3]}}}}
  - {{label: {base}, halfspace: {{point: [0, -0.4, 0], normal: [0, -1, 0]}}}}
"""


def _figure() -> tuple[np.ndarray, np.ndarray]:
    # the box's faces are two big triangles each: subdivide so centroids sit near their surface
    m = o3d.geometry.TriangleMesh.create_box(0.4, 1.0, 0.5).translate([-0.2, -0.5, -0.25]).subdivide_midpoint(3)
    for r, c, res in ((0.2, HEAD, 20), (0.05, NOSE, 8), (0.1, LEFT_HAND, 10), (0.1, RIGHT_HAND, 10)):
        m += o3d.geometry.TriangleMesh.create_sphere(r, res).translate(c)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def _write_ply(path: Path, V: np.ndarray, T: np.ndarray, strips: bool = False) -> Path:
    vert = np.array([tuple(v) for v in V], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    if strips:  # one strip per triangle pair where possible: a, b, c, then -1
        s = np.concatenate([np.append(t, -1) for t in T]).astype(np.int32)
        el = plyfile.PlyElement.describe(np.array([(s,)], dtype=[("vertex_indices", "O")]), "tristrips",
                                         len_types={"vertex_indices": "u4"}, val_types={"vertex_indices": "i4"})
    else:
        el = plyfile.PlyElement.describe(np.array([(t,) for t in T.astype(np.int32)],
                                                  dtype=[("vertex_indices", "O")]), "face")
    plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex"), el]).write(str(path))
    return path


@pytest.fixture
def figure_dir(tmp_path) -> Path:
    d = tmp_path / "meshes"
    d.mkdir()
    V, T = _figure()
    _write_ply(d / "figure.ply", V, T)
    (d / "figure.yaml").write_text(REGIONS.format(mesh="figure.ply", base="body"))
    return d


def test_region_file_labels_the_known_pixels(figure_dir):
    """Known answer: a camera 3 m in front of the placed figure sees its nose as face, its
    anatomical left hand on the image right (and as left_hand), its right hand on the image left."""
    scan = load_meshes([figure_dir], SCHEMA)[0]
    mesh, placed = build_scanned(scan, np.random.default_rng(4), SCHEMA)
    assert placed["plinth_height"] > 0, "no plinth region: a procedural plinth"
    yaw = np.radians(placed["yaw_deg"])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])

    # mesh frame -> statue frame: x = front x up = -z, y = front = -x, z = up = y; then
    # centred on the footprint, lowest point on the plinth, scaled to the drawn height
    Rm = np.array([[0, 0, -1.0], [-1.0, 0, 0], [0, 1.0, 0]])
    V, _ = _figure()
    lo, hi = (V @ Rm.T).min(0), (V @ Rm.T).max(0)
    origin = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])

    def world(p):
        q = (Rm @ p - origin) * placed["height"] / (hi[2] - lo[2]) + [0, 0, placed["plinth_height"]]
        return Rz @ q

    front = Rz @ [0, 1.0, 0]
    eye = world(np.array([0, 0.3, 0])) + 3.0 * front
    R, t = look_at(eye, eye - front)
    room_mesh, kind = room(np.random.default_rng(0))
    scene = Scene(mesh, "marble", room_mesh, kind, Lighting(front, front, 0.7, 0.2, 0.2), 1, np.full((3, 3), 0.5))
    view = View("x", intrinsics(300, 300, 160, 120), R, t, 320, 240)
    _, depth, labels = scene.render(view)
    ids = {n: SCHEMA[n].id for n in ("face", "left_hand", "right_hand", "plinth")}
    for point, name in ((NOSE + [-0.05, 0, 0], "face"), (LEFT_HAND + [-0.1, 0, 0], "left_hand"),
                        (RIGHT_HAND + [-0.1, 0, 0], "right_hand")):
        uv, z = project(world(point)[None], view.K, view.R, view.t)
        u, v = np.floor(uv[0]).astype(int)
        assert labels[v, u] == ids[name], (name, labels[v, u])
        # the surface point faces the camera: its depth is the rendered depth (1 mm)
        assert abs(depth[v, u] - z[0]) < 5e-3  # within a pixel of the front-most point
    cols = {n: np.nonzero(labels == ids[n])[1].mean() for n in ("left_hand", "right_hand")}
    assert cols["left_hand"] > 160 > cols["right_hand"], cols  # front view: the statue's left is on the image right
    assert (labels == ids["plinth"]).any(), "the procedural plinth is labelled plinth"


def test_own_plinth_region_replaces_the_procedural_one(figure_dir):
    (figure_dir / "figure.yaml").write_text(REGIONS.format(mesh="figure.ply", base="plinth"))
    scan = load_meshes([figure_dir], SCHEMA)[0]
    mesh, placed = build_scanned(scan, np.random.default_rng(0), SCHEMA)
    assert placed["plinth_height"] == 0 and len(mesh.triangles) == len(scan.triangles)
    assert (scan.labels == SCHEMA["plinth"].id).sum() > 10
    assert abs(mesh.vertices[:, 2].min()) < 1e-9 and abs(mesh.vertices[:, 2].max() - placed["height"]) < 1e-9


def test_tristrips_ply_reads_as_the_same_triangles(tmp_path):
    V, T = _figure()
    Vs, Ts = read_mesh(_write_ply(tmp_path / "s.ply", V, T, strips=True))
    assert_array_equal(Ts, T)
    # a real strip: 0 1 2 3 4 -> (0 1 2) (1 3 2) (2 3 4), every other one flipped so all wind alike
    from heritage3d.synth.meshes import _strips_to_triangles
    assert_array_equal(_strips_to_triangles([[0, 1, 2, 3, 4, -1, 5, 6, 7]]),
                       [[0, 1, 2], [1, 3, 2], [2, 3, 4], [5, 6, 7]])


@pytest.mark.parametrize("region, msg", [
    ("{label: halo, sphere: {center: [0, 0, 0], radius: 1}}", r"figure\.yaml: region 1 names label 'halo'"),
    ("{label: face, sphere: {center: [9, 9, 9], radius: 0.1}}",
     r"figure\.yaml: region 1 \(face sphere\) contains no triangle"),
    ("{label: face, box: {min: [1, 0, 0], max: [0, 1, 1]}}",
     r"figure\.yaml: region 1 \(face box\): min must be below max"),
])
def test_bad_region_is_a_one_line_error_naming_file_and_region(figure_dir, tmp_path, region, msg):
    (figure_dir / "figure.yaml").write_text(
        f"mesh: figure.ply\nup: +y\nfront: -x\nheight_m: 1.5\nregions:\n  - {region}\n")
    with pytest.raises(InputError, match=msg) as err:
        main(SynthConfig(mode="photos", statues=1, views=1, width=32, height=24, meshes=(str(figure_dir),)),
             tmp_path / "out")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()


def test_region_claimed_by_earlier_regions_is_an_error(figure_dir):
    text = REGIONS.format(mesh="figure.ply", base="body") + \
        "  - {label: face, sphere: {center: [-0.3, 0.8, 0.0], radius: 0.1}}\n"
    (figure_dir / "figure.yaml").write_text(text)
    with pytest.raises(InputError, match=r"region 5 \(face sphere\) only contains triangles of earlier regions"):
        load_meshes([figure_dir], SCHEMA)


def test_meshes_folder_without_readable_meshes(tmp_path):
    d = tmp_path / "fbx"
    d.mkdir()
    (d / "statue.fbx").write_bytes(b"Kaydara FBX Binary")
    with pytest.raises(InputError, match=rf"{d}: no readable meshes with region files .*found \.fbx"):
        main(SynthConfig(mode="photos", statues=1, views=1, width=32, height=24, meshes=(str(d),)), tmp_path / "o")
    (d / "statue.ply").write_text("ply\nnot really\n")
    (d / "statue.yaml").write_text(REGIONS.format(mesh="statue.ply", base="body"))
    with pytest.raises(InputError, match=r"statue\.ply: cannot read mesh"):
        load_meshes([d], SCHEMA)
    assert not (tmp_path / "o").exists()


def test_scanned_photos_write_consistent_coco_and_leave_one_out(figure_dir, tmp_path):
    V, T = _figure()
    _write_ply(figure_dir / "other.ply", V, T)  # a second statue, with its own base as plinth
    (figure_dir / "other.yaml").write_text(REGIONS.format(mesh="other.ply", base="plinth"))
    conf = SynthConfig(mode="photos", statues=3, views=2, width=120, height=90, seed=2,
                       meshes=(str(figure_dir),), scanned_fraction=1.0, exclude_meshes=("other",))
    out = main(conf, tmp_path / "p")
    scenes = json.loads((out / "gt" / "scene.json").read_text())["scenes"]
    assert [s["scanned"]["mesh"] for s in scenes] == ["figure"] * 3
    coco = json.loads((out / "gt" / "annotations.json").read_text())
    by_image = {im["id"]: im for im in coco["images"]}
    found = set()
    for ann in coco["annotations"]:
        im = by_image[ann["image_id"]]
        lab = cv2.imread(str(gt_labels_path(out / "gt", im["file_name"])), cv2.IMREAD_UNCHANGED)
        want = SCHEMA.statue_mask(lab) if ann["category_id"] == SCHEMA.statue.id else lab == ann["category_id"]
        assert_array_equal(decode_mask(ann["segmentation"], im["height"], im["width"]), want)
        found.add(ann["category_id"])
    assert {SCHEMA[n].id for n in ("face", "plinth")} <= found and SCHEMA.statue.id in found
    only = main(SynthConfig(mode="scene", views=2, width=64, height=48, surface_points=2000,
                            meshes=(str(figure_dir),), only_meshes=("other",)), tmp_path / "s")
    assert json.loads((only / "gt" / "scene.json").read_text())["scenes"][0]["scanned"]["mesh"] == "other"
    with pytest.raises(InputError, match="--mesh NAME"):
        main(SynthConfig(mode="scene", views=2, meshes=(str(figure_dir),)), tmp_path / "t")
    with pytest.raises(InputError, match="mesh 'nope' is not among"):
        main(SynthConfig(mode="photos", meshes=(str(figure_dir),), exclude_meshes=("nope",)), tmp_path / "u")


def test_config_from_dict_refuses_unknown_keys():
    assert SynthConfig.from_dict({"mode": "photos", "meshes": "training/meshes"}).meshes == ("training/meshes",)
    with pytest.raises(InputError, match=r"synth: unknown option\(s\) scaned_fraction \(known: "):
        SynthConfig.from_dict({"scaned_fraction": 0.5})


def test_committed_region_files_load_and_label():
    """Every region file in annotations/meshes parses; those with a committed mesh label it."""
    files = sorted(DEFAULT_REGIONS.glob("*.yaml"))
    assert {f.stem for f in files} >= {"BustManWreath", "Maria", "lucy", "nefertiti", "igea"}
    for f in files:
        rf = load_region_file(f, SCHEMA)
        assert (f.with_suffix(".png")).is_file(), f"{f.name} needs its preview picture"
        mesh = REPO / "training" / "meshes" / rf.mesh
        if mesh.is_file():
            scan = ScannedMesh.load(mesh, rf, SCHEMA)
            assert (scan.labels == SCHEMA["face"].id).any()
            assert find_region_file(mesh, None) == f


def test_preview_shows_the_region_colours(figure_dir, tmp_path):
    out = write_preview(figure_dir / "figure.yaml", figure_dir, tmp_path / "prev.png", size=96)
    img = cv2.imread(str(out))[..., ::-1].reshape(-1, 3)
    for name in ("face", "left_hand", "right_hand"):
        col = np.array(SCHEMA[name].color)
        # shaded colours are the palette colour times 0.35..1: look for that hue
        ratio = img.astype(float) / np.maximum(col, 1)
        assert ((np.ptp(ratio, axis=1) < 0.08) & (ratio.min(1) > 0.3)).sum() > 20, name


def test_shared_scans_label_every_region(shared_data):
    """The region files of the scans in ../shared/data (not committed: no licence) fit them."""
    folders = [shared_data / "mesh_stanford_lucy_decimated", shared_data / "mesh_nefertiti_igea"]
    scans = {s.name: s for s in load_meshes(folders, SCHEMA)}
    assert set(scans) == {"lucy", "nefertiti", "igea"}
    want = {"lucy": {"face", "left_hand", "right_hand", "left_leg", "right_leg", "plinth"},
            "nefertiti": {"face"}, "igea": {"face"}}
    for name, parts in want.items():
        assert {SCHEMA.by_id[i].name for i in np.unique(scans[name].labels)} == parts | {"body"}, name
