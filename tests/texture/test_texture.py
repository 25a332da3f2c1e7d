"""The texture stage on a sphere with known cameras and colours."""
import numpy as np
import pytest
import trimesh

from heritage3d.index import read_model
from heritage3d.texture import TextureConfig, Context, main, photos_of, build_surface, texture_surface
from heritage3d.texture.atlas import render, seam_cost
from heritage3d.texture.metrics import psnr
from heritage3d.texture.select import raycaster, read_rgb

from .conftest import CAP_Z, RADIUS

CONF = {"budget": 3000, "texture_size": 512}


@pytest.fixture(scope="module")
def textured(sphere_ws):
    return main(CONF, sphere_ws.root, overwrite=True)  # the session's workspace: other modules texture it too


def test_known_colours_come_back(sphere_ws, textured):
    """Rendered into its cameras, the textured surface gives back the photos (the
    sphere's colour bands): PSNR >= 30 dB on the sphere's pixels of every view."""
    conf = TextureConfig.from_dict(CONF)
    model = read_model(sphere_ws.model)
    photos, source = photos_of(sphere_ws, None)
    assert source == "dense"
    V, F = build_surface(model, conf)
    ctx = Context(V, F, photos, conf)
    tex, _ = texture_surface(ctx, conf, np.full((len(V), 3), 128.0))
    scene = raycaster(V, F)
    values = []
    for ph in photos:
        img, hit = render(tex, scene, ph.view)
        import cv2
        hit = cv2.erode(hit.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        values.append(psnr(img, read_rgb(ph.path), hit))
    assert min(values) >= 30.0, values


def test_outputs_and_parts(sphere_ws, textured):
    """GLB and OBJ load in trimesh with UVs and an image; every part is a named node and
    primitive with its faces; the part table gains the surface area (the cap above
    z = 0.3 has area 2 pi r h = 0.628 m^2) and the primitive link."""
    scene = trimesh.load(textured)
    assert set(scene.geometry) == {"body", "face"}
    assert {scene.graph[n][1] for n in scene.graph.nodes_geometry} == {"body", "face"}
    for g in scene.geometry.values():
        assert g.visual.uv.shape == (len(g.vertices), 2)
        assert g.visual.material.baseColorTexture.size == (512, 512)
    face = scene.geometry["face"]
    # the cap's faces, and only them (within a face's size, ~3 cm, at the boundary)
    assert face.triangles_center[:, 2].min() > CAP_Z - 0.03
    assert scene.geometry["body"].triangles_center[:, 2].max() < CAP_Z + 0.03
    assert abs(face.area - 2 * np.pi * RADIUS * (RADIUS - CAP_Z)) < 0.05 * face.area
    obj = trimesh.load(sphere_ws.exports / "textured.obj")
    obj = obj if isinstance(obj, trimesh.Trimesh) else trimesh.util.concatenate(list(obj.geometry.values()))
    assert obj.visual.uv is not None and obj.visual.material.image.size == (512, 512)
    assert len(obj.faces) == sum(len(g.faces) for g in scene.geometry.values())
    parts = read_model(sphere_ws.model).parts.set_index("name")
    assert abs(parts.loc["face", "texture_area"] - face.area) < 1e-3 * face.area
    assert parts.loc["face", "texture_primitive"].startswith("exports/textured.glb#/meshes/")
    assert (sphere_ws.report / "texture.json").exists()


def test_mrf_and_levelling_beat_best_view_on_seams(gained_ws):
    """Photos with different exposures: best view per face makes many seams with colour
    steps; the MRF + levelling at least halves the summed seam colour jump."""
    conf = TextureConfig.from_dict(CONF)
    model = read_model(gained_ws.model)
    photos, _ = photos_of(gained_ws, None)
    V, F = build_surface(model, conf)
    ctx = Context(V, F, photos, conf)
    grey = np.full((len(V), 3), 128.0)
    best, _ = texture_surface(ctx, conf, grey, "best", levelling=False, blending=False)
    raw, _ = texture_surface(ctx, conf, grey, "mrf", levelling=False, blending=False)
    lev, _ = texture_surface(ctx, conf, grey, "mrf", levelling=True, blending=False)
    blend, _ = texture_surface(ctx, conf, grey, "mrf", levelling=False, blending=True)
    mrf, _ = texture_surface(ctx, conf, grey, "mrf")
    s_best, s_raw, s_lev, s_blend, s_mrf = (seam_cost(t, V, F, ctx.adj, ctx.edges)
                                            for t in (best, raw, lev, blend, mrf))
    assert s_mrf["seam_cost"] <= 0.5 * s_best["seam_cost"], (s_mrf, s_best)
    # on the same patches, levelling and blending each lower the colour step per seam
    # edge (measured: best 38, MRF 30, levelled 11, levelled + blended 11 levels)
    assert (raw.labels == mrf.labels).all()
    assert s_lev["seam_mean"] <= 0.7 * s_raw["seam_mean"], (s_lev, s_raw)
    assert s_blend["seam_mean"] <= 0.7 * s_raw["seam_mean"], (s_blend, s_raw)
    assert s_mrf["seam_mean"] <= 0.7 * s_raw["seam_mean"], (s_mrf, s_raw)


def test_original_photos(sphere_ws, tmp_path):
    """With --images, the photos come from that folder (here a copy of the views, the
    workspace having no distorted original model), sized like their cameras."""
    import shutil
    shutil.copytree(sphere_ws.images, tmp_path / "photos")
    photos, source = photos_of(sphere_ws, tmp_path / "photos")
    assert source == "original" and len(photos) == 12
    assert all(p.path.parent == tmp_path / "photos" for p in photos)
