"""The indexed model and its exports, read back by independent readers."""
from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from plyfile import PlyData

from heritage3d import export
from heritage3d.cli import main as cli
from heritage3d.core.errors import InputError
from heritage3d.core.io import read_json
from heritage3d.core.labels import load_schema

SCALARS = ["scalar_label", "scalar_confidence", "scalar_views", "scalar_part"]


def test_points_ply_has_every_field(vote_ws):
    v = PlyData.read(str(vote_ws / "model" / "points.ply"))["vertex"]
    names = [p.name for p in v.properties]
    assert names == ["x", "y", "z", "red", "green", "blue", "nx", "ny", "nz", *SCALARS]
    lab, conf, views = v["scalar_label"], v["scalar_confidence"], v["scalar_views"]
    assert set(np.unique(lab)) == {0, *load_schema().part_ids}  # the plinth too, when the schema has one
    assert 0 < conf.min() and conf.max() <= 1 + 1e-6
    assert views.min() >= 1 and views.max() <= 12
    n = np.stack([v["nx"], v["ny"], v["nz"]], 1)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1)[np.abs(n).sum(1) > 0], 1, atol=1e-4)


def test_part_table_matches_points(vote_ws):
    m = vote_ws / "model"
    v = PlyData.read(str(m / "points.ply"))["vertex"]
    csv, pq = pd.read_csv(m / "parts.csv"), pd.read_parquet(m / "parts.parquet")
    assert list(csv.columns) == list(pq.columns)
    assert list(csv["name"]) == list(pq["name"])
    schema = load_schema()
    assert set(csv["name"]) >= set(schema.part_names) | {"body"}
    for row in csv.itertuples():
        sel = v["scalar_part"] == row.part_id
        assert sel.sum() == row.points
        assert set(np.unique(v["scalar_label"][sel])) == {row.label_id}
        xyz = np.stack([v["x"][sel], v["y"][sel], v["z"][sel]], 1)
        np.testing.assert_allclose([row.centroid_x, row.centroid_y, row.centroid_z], xyz.mean(0), atol=1e-4)
        np.testing.assert_allclose([row.aabb_x, row.aabb_y, row.aabb_z], np.ptp(xyz, 0), rtol=1e-4, atol=1e-5)
        assert row.obb_x >= row.obb_y >= row.obb_z > 0
        assert 1 <= row.views <= 12
    named = csv[csv["label_id"] != 0]
    assert named["watertight"].all()
    assert (named["mesh_volume"] > 0).all() and (named["mesh_area"] > 0).all()
    labels = read_json(m / "labels.json")
    assert labels["2"] == {"name": "left_hand", "color": list(schema["left_hand"].color)}
    for lab in ["body", *schema.part_names]:
        c = PlyData.read(str(m / "clouds" / f"{lab}.ply"))["vertex"]
        assert set(np.unique(c["scalar_label"])) == {schema[lab].id}


def test_manifest_records_inputs_and_versions(vote_ws, small_scene):
    man = read_json(vote_ws / "model" / "manifest.json")
    ann = small_scene / "gt" / "annotations.json"
    h = hashlib.sha256(ann.read_bytes()).hexdigest()  # the file's own sha256 (sha256sum)
    assert man["inputs"]["masks"] == {"kind": "annotations", "path": str(ann.resolve()), "sha256": h}
    assert {"heritage3d", "numpy", "open3d"} <= set(man["software"])
    assert man["parameters"]["method"] == "vote" and len(man["views"]) == 12
    assert man["depth_pixels"] == 12 * 320 * 240
    assert set(man["timings_s"]) >= {"backproject", "label", "index", "meshes"}


@pytest.fixture(scope="module")
def exported(vote_ws):
    formats = ["ply", "las", "stl", "glb", "3mf"]  # lxml (3MF) is a dependency
    export.main(None, vote_ws, formats=formats, units="mm")
    return vote_ws / "exports"


def test_las_names_classes(exported, vote_ws):
    import laspy
    from laspy.vlrs.known import ClassificationLookupVlr

    las = laspy.read(str(exported / "points.las"))
    ply = PlyData.read(str(vote_ws / "model" / "points.ply"))["vertex"]
    assert las.header.version.minor == 4 and las.header.point_format.id == 7
    np.testing.assert_array_equal(np.asarray(las.classification), ply["scalar_label"])
    np.testing.assert_allclose(np.asarray(las.x), ply["x"].astype(np.float64) * 1000, atol=6e-3)  # 0.01 mm grid
    np.testing.assert_allclose(np.asarray(las.confidence), ply["scalar_confidence"])
    np.testing.assert_array_equal(np.asarray(las.part), ply["scalar_part"])
    np.testing.assert_array_equal(np.asarray(las.views), ply["scalar_views"])
    lookup = next(v for v in las.header.vlrs if isinstance(v, ClassificationLookupVlr)).lookups
    schema = load_schema()
    assert lookup == {lab.id: lab.name.replace("_", " ") for lab in (schema.body, *schema.parts)}


def test_stl_parts_are_watertight_and_in_mm(exported, vote_ws):
    import trimesh

    parts = pd.read_csv(vote_ws / "model" / "parts.csv").set_index("name")
    stls = sorted((exported / "parts").glob("*.stl"))
    assert {p.stem for p in stls} == set(parts.index[parts["label_id"] != 0])
    for p in stls:
        mesh = trimesh.load(p, force="mesh")
        assert mesh.is_watertight, p.name
        # metres -> millimetres: the mesh covers the part's points (Poisson may bulge a little)
        assert mesh.extents.max() >= 0.9 * 1000 * parts.loc[p.stem, ["aabb_x", "aabb_y", "aabb_z"]].max()
        assert mesh.extents.max() <= 3 * 1000 * parts.loc[p.stem, ["aabb_x", "aabb_y", "aabb_z"]].max()


def test_part_mesh_falls_back_to_the_convex_hull(monkeypatch):
    """Where Poisson gives no closed surface, the part still gets a watertight mesh: the
    convex hull of its points (here a unit cube's corners and interior points)."""
    import open3d as o3d

    from heritage3d.core.mesh import part_mesh

    def no_surface(pcd, **_):
        return o3d.geometry.TriangleMesh(), o3d.utility.DoubleVector()

    monkeypatch.setattr(o3d.geometry.TriangleMesh, "create_from_point_cloud_poisson", no_surface)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    xyz = np.vstack([corners, np.random.default_rng(0).uniform(0.1, 0.9, (40, 3))])
    mesh = part_mesh(xyz, np.tile([0.0, 0.0, 1.0], (len(xyz), 1)), 0.1)
    assert mesh.is_watertight and mesh.volume == pytest.approx(1.0)


def test_3mf_and_glb_load(exported):
    import trimesh

    scene = trimesh.load(exported / "model.glb")
    assert set(scene.geometry) == {"body", *load_schema().part_names}
    face = scene.geometry["face"]
    assert (face.visual.vertex_colors[:, :3] == load_schema()["face"].color).all()
    m = trimesh.load(exported / "parts" / "face.3mf", force="mesh")
    assert m.is_watertight


def test_export_selected_parts(vote_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(vote_ws / "model", ws / "model")
    written = export.main(None, ws, formats=["ply", "stl"], parts=["face", "left_hand"])
    assert {p.name for p in written} == {"points.ply", "face.stl", "left_hand.stl"}
    v = PlyData.read(str(ws / "exports" / "points.ply"))["vertex"]
    assert set(np.unique(v["scalar_label"])) == {1, 2}
    with pytest.raises(InputError, match="unknown part names tail"):
        export.main(None, ws, parts=["tail"])
    with pytest.raises(InputError, match="unknown obj"):
        export.main(None, ws, formats=["obj"])


def test_cli_commands(vote_ws, small_scene, tmp_path):
    r = CliRunner().invoke(cli, ["evaluate", "-w", str(vote_ws), "--gt", str(small_scene),
                                 "--json", str(tmp_path / "e.json")])
    assert r.exit_code == 0, r.output
    assert "parts mIoU" in r.output and (tmp_path / "e.json").exists()
    r = CliRunner().invoke(cli, ["fuse", "-w", str(tmp_path), "--annotations",
                                 str(small_scene / "gt" / "annotations.json")])
    assert r.exit_code == 2
    assert r.output.strip().startswith("error:") and "run reconstruct first" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(cli, ["fuse", "-w", str(vote_ws), "--part-share", "0.8", "--annotations",
                                 str(small_scene / "gt" / "annotations.json")])
    assert r.exit_code == 2 and r.output.strip() == "error: fuse: part_share must be in (0, 0.5], got 0.8"
    ws = tmp_path / "ws"
    shutil.copytree(vote_ws / "model", ws / "model")
    r = CliRunner().invoke(cli, ["export", "-w", str(ws), "--format", "las", "--units", "cm"])
    assert r.exit_code == 0, r.output
    assert (ws / "exports" / "points.las").exists()


def test_run_chains_the_stages_and_resumes(gt_ws, small_scene, tmp_path, fake_reconstruct):
    """`run` with a stand-in reconstruct stage (the GT workspace builder)."""
    from heritage3d import pipeline

    calls = fake_reconstruct
    ws = tmp_path / "ws"
    parts = pipeline.run(small_scene / "images", ws, annotations=small_scene / "gt" / "annotations.json",
                         conf={"fuse": {"meshes": False}}, formats=["ply"])
    assert set(parts["name"]) >= set(load_schema().part_names)
    assert (ws / "exports" / "points.ply").exists()
    stamp = (ws / "model" / "manifest.json").stat().st_mtime_ns
    pipeline.run(small_scene / "images", ws, annotations=small_scene / "gt" / "annotations.json",
                 conf={"fuse": {"meshes": False}}, formats=["ply"])
    assert (ws / "model" / "manifest.json").stat().st_mtime_ns == stamp  # same options: resumed, not redone
    assert len(calls) == 1  # run.json says reconstruct finished with these options: not called again
    assert "left_hand" in pipeline.summary(parts)
    with pytest.raises(InputError, match="not both"):  # without either, run uses the default segmenter
        pipeline.run(small_scene / "images", ws, model=small_scene / "x.pth",
                     annotations=small_scene / "gt" / "annotations.json")
