"""Real-photo conditions on known scenes: a statue in front of a coloured wall (no wall
colour may texture it) and two photos of different exposure (levelled to one)."""
import cv2
import numpy as np
import pytest

from heritage3d.index import read_model
from heritage3d.texture import TextureConfig, Context, build_surface, main, photos_of, texture_surface
from heritage3d.testing import texture as S
from heritage3d.texture.atlas import render
from heritage3d.texture.masks import attach_masks, silhouette_background
from heritage3d.texture.select import cast_view, raycaster, read_rgb

from .conftest import sphere

CONF = {"budget": 3000, "texture_size": 512}
WALL = np.array([0.0, 255.0, 0.0])


def grey(p):
    """Stone-grey bands (r = g = b, 60..200): no statue colour is greenish."""
    v = 130 + 70 * np.sin(2 * np.pi * p[:, 2] / 0.4) * np.cos(3 * np.arctan2(p[:, 1], p[:, 0]))
    return np.repeat(v[:, None], 3, 1)


def wall():
    """An open cylinder of radius 4 m, 12 m tall, around the scene (the photos' background)."""
    import trimesh
    m = trimesh.creation.cylinder(radius=4.0, height=12.0, sections=64)
    return np.asarray(m.vertices), np.asarray(m.faces)


def greenish(img: np.ndarray) -> np.ndarray:
    """(H, W) bool: green at least 40 levels above red and blue (>= ~16 % wall colour)."""
    img = img.astype(np.int32)
    return img[..., 1] - np.maximum(img[..., 0], img[..., 2]) >= 40


@pytest.fixture(scope="module")
def wall_ws(tmp_path_factory):
    """The sphere (r 0.5 m) rendered in front of a green wall by 8 ring views; the model
    is sampled from the sphere scaled by 1.06, so its surface stands ~3 cm proud of the
    statue, and every view's outline of it covers wall pixels. Statue masks (exact) in
    WS/segments."""
    Vs, Fs = sphere()
    Vw, Fw = wall()
    V = np.concatenate([Vs, Vw])
    F = np.concatenate([Fs, Fw + len(Vs)])

    def colour(p):
        on_wall = np.linalg.norm(p[:, :2], axis=1) > 1.0
        return np.where(on_wall[:, None], WALL, grey(p))
    views = S.ring_views([0, 0, 0], 2.0, 8, 240, 180, elevations=(-20, 25))
    return S.build_workspace(tmp_path_factory.mktemp("wall") / "ws", V, F, colour, views,
                             lambda p: np.zeros(len(p), int), {0: "body"}, points=15000,
                             model=(Vs * 1.06, Fs), statue=(Vs, Fs))


def test_no_wall_colour_textures_the_statue(wall_ws):
    """Without masks the proud surface's outline takes the wall's green in some texels
    (measured, the atlas has > 50); with the statue masks at the outline, none of the
    atlas's texels is greenish."""
    off = main({**CONF, "masks": "off"}, wall_ws.root, overwrite=True)
    atlas_off = read_rgb(off.with_suffix(".png").with_name("textured.png"))
    assert greenish(atlas_off).sum() > 50
    on = main(CONF, wall_ws.root, overwrite=True)
    atlas = read_rgb(on.with_suffix(".png").with_name("textured.png"))
    assert greenish(atlas).sum() == 0
    from heritage3d.core.io import read_json
    assert read_json(wall_ws.report / "texture.json")["masked_views"] == 8


def test_silhouette_band_only():
    """The mask counts only near the outline: a mask hole in the middle of the
    surface's coverage is ignored, background just outside the outline is kept."""
    hit = np.zeros((40, 40), bool)
    hit[10:30, 10:30] = True
    mask = hit.copy()
    mask[18:22, 18:22] = False  # a segmenter hole inside the statue
    mask[10:30, 10:12] = False  # the statue is 2 px narrower on the left
    bg = silhouette_background(hit, mask, band=3)
    assert not bg[18:22, 18:22].any()
    assert bg[10:30, 10:12].all() and not bg[15:25, 14:26].any()


def test_masks_fit_the_photos(wall_ws):
    """attach_masks gives every photo a mask of its size, statue where the sphere is."""
    photos, _ = photos_of(wall_ws, None)
    assert attach_masks(wall_ws, photos, "auto") == 8
    for ph in photos:
        assert ph.mask.shape == (ph.view.height, ph.view.width)
        fid, _, _ = cast_view(raycaster(*sphere()), ph.view)
        assert (ph.mask == (fid >= 0)).mean() > 0.99


def test_a_mask_without_the_statue_is_no_mask(wall_ws, tmp_path):
    """A photo whose segmenter found no statue (background 1 everywhere) gets no mask from
    that folder (the depth test alone there), not an outline band cut out of it; the
    others keep theirs. With ``auto`` it takes the model's label map instead."""
    import shutil

    from heritage3d.core.labels import BACKGROUND, load_probs
    from heritage3d.core.workspace import Workspace

    ws = Workspace(tmp_path / "ws")
    shutil.copytree(wall_ws.root, ws.root)
    seg = ws.segments
    first = sorted((seg / "probs").glob("*.npz"))[0]
    probs, ids = load_probs(first)
    probs = np.zeros(probs.shape, np.uint8)
    probs[list(ids).index(BACKGROUND)] = 255
    np.savez_compressed(first, probs=probs, label_ids=ids.astype(np.int32))
    photos, _ = photos_of(ws, None)
    assert attach_masks(ws, photos, str(seg)) == 7
    assert [ph.mask is None for ph in photos].count(True) == 1
    missed = next(ph for ph in photos if ph.mask is None)
    assert missed.name.rsplit(".", 1)[0] == first.stem
    fid, _, _ = cast_view(raycaster(*sphere()), missed.view)  # the model's labels: the statue, body
    (ws.model / "views").mkdir(exist_ok=True)
    cv2.imwrite(str(ws.model / "views" / f"{first.stem}.png"), np.where(fid >= 0, 0, BACKGROUND).astype(np.uint8))
    assert attach_masks(ws, photos, "auto") == 8
    assert (missed.mask == (fid >= 0)).mean() > 0.99


GAIN = np.array([1.25, 0.9, 1.1])


@pytest.fixture(scope="module")
def two_photo_ws(tmp_path_factory):
    """The sphere in two photos 50 degrees apart, the second with the gain GAIN per
    channel (its exposure and white balance)."""
    V, F = sphere()
    ring = S.ring_views([0, 0, 0], 2.0, 36, 240, 180, elevations=(10,))
    views = [ring[0], ring[5]]
    views[1].name = "view_001.png"
    return S.build_workspace(tmp_path_factory.mktemp("two") / "ws", V, F, S.stripes(1.0), views,
                             lambda p: np.zeros(len(p), int), {0: "body"},
                             gains=[(1.0, 1.0, 1.0), tuple(GAIN)], points=15000)


def _patch_ratio(ws, levelling: bool) -> tuple[np.ndarray, list | None]:
    """Mean colour ratio (3,) of the view-1 patch to the view-0 patch, each measured as
    texture / true colour (photo 0 is at gain 1) on the pixels of view 0 they cover,
    and the per-photo gains the levelling applied."""
    conf = TextureConfig.from_dict(CONF)
    photos, _ = photos_of(ws, None)
    V, F = build_surface(read_model(ws.model), conf)
    ctx = Context(V, F, photos, conf)
    tex, _ = texture_surface(ctx, conf, np.full((len(V), 3), 128.0), "mrf", levelling=levelling, blending=False)
    scene = raycaster(V, F)
    view = photos[0].view
    img, hit = render(tex, scene, view)
    fid, _, _ = cast_view(scene, view)
    photo = read_rgb(photos[0].path).astype(np.float64)
    hit = cv2.erode(hit.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & (photo.min(2) > 20)
    lab = np.where(fid >= 0, tex.labels[np.maximum(fid, 0)], -1)
    ratio = []
    for j in (0, 1):
        m = hit & (lab == j)
        assert m.sum() > 300, (j, m.sum())
        ratio.append((img[m].astype(np.float64) / photo[m]).mean(0))
    return ratio[1] / ratio[0], tex.info["view_gains"]


def test_levelling_two_photos_with_a_known_gain(two_photo_ws):
    """The levelling's gains undo the second photo's gain (1.25, 0.9, 1.1): gain 1 /
    gain 0 = 1 / GAIN within 4 % (measured 1.3 %; the surface, and so the seam, is the
    same on every run). On the rendered texture, unlevelled, the view-1 patch is off by GAIN
    within 4 % (misregistration of the oblique patch; measured 2.4 %); levelled, the
    patches agree within 7 % (measured 0-5 %) in every channel, where unlevelled the red
    channel is 20 % off or more."""
    raw, gains = _patch_ratio(two_photo_ws, levelling=False)
    assert gains is None
    np.testing.assert_allclose(raw, GAIN, rtol=0.04)
    levelled, gains = _patch_ratio(two_photo_ws, levelling=True)
    gains = np.asarray(gains)
    np.testing.assert_allclose(gains[1] / gains[0], 1 / GAIN, rtol=0.04)
    np.testing.assert_allclose(levelled, 1.0, atol=0.07)
    assert raw[0] >= 1.2
