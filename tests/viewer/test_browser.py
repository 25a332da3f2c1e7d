"""The viewer in a real headless Chromium (software WebGL), opened from file://.

Points are drawn unlit in their label colour, so a part's pixels have exactly its
schema colour; the background is (30, 30, 36)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from heritage3d.viewer.browser import canvas_rgb, console_errors, wait_ready

BACKGROUND = (30, 30, 36)


def labels_of(ws) -> dict[str, tuple]:
    return {v["name"]: tuple(v["color"]) for v in json.loads((ws / "model" / "labels.json").read_text()).values()}


def colour_mask(img: np.ndarray, colour) -> np.ndarray:
    return np.all(img == np.asarray(colour, np.uint8), axis=2)


def solid_pixel(mask: np.ndarray, r: int = 3):
    """(x, y) of a pixel whose (2r+1)^2 neighbourhood is all in ``mask`` (the most interior one)."""
    from scipy.ndimage import distance_transform_cdt
    dist = distance_transform_cdt(np.pad(mask, 1), metric="chessboard")[1:-1, 1:-1]
    y, x = np.unravel_index(np.argmax(dist), dist.shape)
    return (int(x), int(y)) if dist[y, x] > r else None  # dist: steps to the nearest pixel outside


@pytest.fixture
def page(browser, viewer_index):
    browser.get(viewer_index.as_uri())
    wait_ready(browser)
    browser.execute_script("document.getElementById('show-cameras').click()")  # frustums off: pure colours
    console_errors(browser)  # start from an empty log
    yield browser
    assert console_errors(browser) == []


def click_canvas(driver, x: int, y: int) -> None:
    """A real mouse click at canvas pixel (x, y) (CSS px from its top-left corner)."""
    from selenium.webdriver.common.action_chains import ActionChains
    canvas = driver.find_element("css selector", "#view canvas")
    w, h = canvas.size["width"], canvas.size["height"]
    ActionChains(driver).move_to_element_with_offset(canvas, x - w // 2, y - h // 2).click().perform()


def test_canvas_shows_model_in_part_colours(page, model_ws):
    img = canvas_rgb(page)
    drawn = ~colour_mask(img, BACKGROUND)
    assert drawn.mean() >= 0.05, f"only {drawn.mean():.1%} of the canvas differs from the background"
    present = {n: int(colour_mask(img, c).sum()) for n, c in labels_of(model_ws).items()}
    assert sum(v >= 20 for v in present.values()) >= 3, present
    # upright: the head (face) is drawn above the legs
    ys = {n: np.nonzero(colour_mask(img, c))[0].mean() for n, c in labels_of(model_ws).items() if present[n] >= 20}
    legs = [ys[n] for n in ("left_leg", "right_leg") if n in ys]
    assert "face" in ys and legs and ys["face"] < min(legs), ys


def test_hiding_a_part_removes_its_colour(page, model_ws):
    colours = labels_of(model_ws)
    meta_parts = page.execute_script("return window.H3D.meta.parts")
    before = canvas_rgb(page)
    # the label with most pixels besides the body, hidden through its part-list check boxes
    name = max((n for n in colours if n != "body"), key=lambda n: colour_mask(before, colours[n]).sum())
    assert colour_mask(before, colours[name]).sum() >= 50
    ids = [r["part_id"] for r in meta_parts if r["label"] == name]
    for pid in ids:
        page.find_element("css selector", f'#parts input[data-pid="{pid}"]').click()
    after = canvas_rgb(page)
    assert colour_mask(after, colours[name]).sum() == 0
    assert colour_mask(after, colours["body"]).sum() > 0.5 * colour_mask(before, colours["body"]).sum()
    for pid in ids:
        page.find_element("css selector", f'#parts input[data-pid="{pid}"]').click()
    assert colour_mask(canvas_rgb(page), colours[name]).sum() == colour_mask(before, colours[name]).sum()


def test_click_reports_the_part_under_the_pixel(page, model_ws):
    img = canvas_rgb(page)
    colours = labels_of(model_ws)
    rows = {r["part_id"]: r for r in page.execute_script("return window.H3D.meta.parts")}
    checked = 0
    for name in ("body", "left_leg", "right_leg", "plinth", "face"):
        if name not in colours:
            continue
        xy = solid_pixel(colour_mask(img, colours[name]))
        if xy is None:
            continue
        click_canvas(page, *xy)
        pick = page.execute_script("return window.h3d.lastPick")
        assert pick and pick["kind"] == "part", (name, pick)
        assert rows[pick["part_id"]]["label"] == name
        shown = page.find_element("id", "picked-name").text
        assert shown == rows[pick["part_id"]]["name"]
        assert page.find_element("id", "info").is_displayed()
        keys = {td.text for td in page.find_elements("css selector", "#info td:first-child")}
        assert set(rows[pick["part_id"]]) <= keys   # the whole part row (side_margin too, when indexed)
        checked += 1
    assert checked >= 3


def test_colour_modes(page, model_ws):
    colours = labels_of(model_ws)
    part = canvas_rgb(page)
    n_part = sum(colour_mask(part, c).sum() for c in colours.values())
    for mode in ("confidence", "photo"):
        page.find_element("css selector", f'input[name=colour][value="{mode}"]').click()
        img = canvas_rgb(page)
        assert (~colour_mask(img, BACKGROUND)).mean() >= 0.05
        assert sum(colour_mask(img, c).sum() for c in colours.values()) < 0.05 * n_part, mode
    page.find_element("css selector", 'input[name=colour][value="part"]').click()
    assert sum(colour_mask(canvas_rgb(page), c).sum() for c in colours.values()) == n_part


def test_measure_distance_between_two_parts(page, model_ws):
    import pandas as pd
    img = canvas_rgb(page)
    colours = labels_of(model_ws)
    parts = pd.read_csv(model_ws / "model" / "parts.csv")
    a, b = "face", "plinth" if "plinth" in colours else "left_leg"
    pa, pb = solid_pixel(colour_mask(img, colours[a]), 1), solid_pixel(colour_mask(img, colours[b]))
    page.find_element("id", "measure").click()
    click_canvas(page, *pa)
    click_canvas(page, *pb)
    pts = page.execute_script("return window.h3d.measure.map(p => [p.x, p.y, p.z])")
    d = page.execute_script("return window.h3d.distance")
    assert len(pts) == 2 and d == pytest.approx(np.linalg.norm(np.subtract(*pts)), rel=1e-6)
    assert "distance" in page.find_element("id", "distance").text
    # the picked points lie in the two parts' boxes, so the distance is the centroids' within the boxes' size
    ra, rb = (parts[parts.label == n].iloc[0] for n in (a, b))
    ca = np.array([ra.centroid_x, ra.centroid_y, ra.centroid_z])
    cb = np.array([rb.centroid_x, rb.centroid_y, rb.centroid_z])
    slack = np.linalg.norm([ra.aabb_x, ra.aabb_y, ra.aabb_z]) / 2 + np.linalg.norm([rb.aabb_x, rb.aabb_y, rb.aabb_z]) / 2
    assert abs(d - np.linalg.norm(ca - cb)) <= slack
    page.find_element("id", "measure").click()


def test_click_a_camera_shows_its_photo(page):
    page.find_element("id", "show-cameras").click()
    # the image-plane centre of the camera frustum nearest to the viewer, in canvas pixels
    xy = page.execute_script("""
        const c = new Float32Array(Uint8Array.from(atob(H3D.buffers.cameras), ch => ch.charCodeAt(0)).buffer);
        let best = null;
        for (let i = 0; i < H3D.meta.cameras.length; i++) {
          const m = [0, 1, 2].map(k => (c[15*i+3+k] + c[15*i+6+k] + c[15*i+9+k] + c[15*i+12+k]) / 4);
          const p = h3d.project(...m);
          const rect = document.querySelector('#view canvas').getBoundingClientRect();
          if (p[2] < 1 && p[0] > 0 && p[1] > 0 && p[0] < rect.width && p[1] < rect.height && (!best || p[2] < best[2]))
            best = [p[0], p[1], p[2], i];
        }
        return best;""")
    assert xy is not None
    click_canvas(page, round(xy[0]), round(xy[1]))
    pick = page.execute_script("return window.h3d.lastPick")
    assert pick["kind"] == "camera" and pick["index"] == xy[3]
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait

    try:  # the image loads asynchronously: on a loaded machine it took longer than the click
        WebDriverWait(page, 20).until(lambda d: d.execute_script(
            "const im = document.getElementById('photo'); return im && im.complete && im.naturalWidth > 0"))
    except TimeoutException:
        raise AssertionError("the photo thumbnail did not load from file://") from None


def test_textured_glb_is_drawn(browser, model_ws, tmp_path):
    """A textured.glb in WS/exports is loaded (GLTFLoader, texture from the GLB) and drawn."""
    import shutil

    import trimesh
    from PIL import Image

    from heritage3d.viewer import main

    ws = tmp_path / "ws"
    shutil.copytree(model_ws / "model", ws / "model")
    shutil.copytree(model_ws / "dense" / "sparse", ws / "dense" / "sparse")
    (ws / "exports").mkdir()
    from heritage3d.core.io import read_ply
    p = read_ply(model_ws / "model" / "points.ply")
    xyz = np.stack([p["x"], p["y"], p["z"]], 1)
    box = trimesh.creation.box(bounds=[xyz.min(0), xyz.max(0)])
    uv = np.random.default_rng(0).uniform(0.2, 0.8, (len(box.vertices), 2))
    tex = Image.new("RGB", (8, 8), (200, 0, 200))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=tex)
    # named like a part row, as heritage3d texture names its nodes
    import pandas as pd
    parts = pd.read_csv(model_ws / "model" / "parts.csv")
    part = parts[parts.part_id != 0].sort_values("points").iloc[-1]["name"]
    trimesh.Scene({part: box}).export(ws / "exports" / "textured.glb")
    main(None, ws, report=False)
    browser.get((ws / "viewer" / "index.html").as_uri())
    wait_ready(browser)
    browser.execute_script("document.getElementById('show-cameras').click()")
    from selenium.webdriver.support.ui import WebDriverWait
    WebDriverWait(browser, 30).until(lambda d: d.execute_script(
        "return !document.getElementById('show-textured').disabled"))
    for box_id in ("show-points", "show-textured"):
        browser.find_element("id", box_id).click()
    # unlit, texels as stored: the texture's exact colour
    magenta = colour_mask(canvas_rgb(browser), (200, 0, 200))
    assert magenta.mean() > 0.05, f"the texture's colour covers {magenta.mean():.1%} of the canvas"
    # its node is named after a part: a click reports that part, its toggle hides it
    click_canvas(browser, *solid_pixel(magenta))
    pick = browser.execute_script("return window.h3d.lastPick")
    assert pick["kind"] == "part" and pick["name"] == part
    browser.find_element("css selector", f'#parts input[data-pid="{pick["part_id"]}"]').click()
    assert colour_mask(canvas_rgb(browser), (200, 0, 200)).sum() == 0
    assert console_errors(browser) == []


def test_served_over_http_without_console_errors(browser, viewer_index):
    import threading

    from heritage3d.viewer.serve import make_server, url

    server = make_server(viewer_index.parent, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        console_errors(browser)
        browser.get(url(server))
        wait_ready(browser)
        assert (~colour_mask(canvas_rgb(browser), BACKGROUND)).mean() >= 0.05
        assert console_errors(browser) == []
    finally:
        server.shutdown()
        server.server_close()


def test_drag_orbits_and_moving_sample(browser, model_ws, tmp_path):
    """While the camera moves a uniform sample is drawn (here 1000 points), all points once it
    stops; a real mouse drag orbits the view."""
    from selenium.webdriver.common.action_chains import ActionChains

    from heritage3d.viewer import main

    index = main({"moving_points": 1000}, model_ws, out=tmp_path / "v", report=False)
    browser.get(index.as_uri())
    wait_ready(browser)
    browser.execute_script("document.getElementById('show-cameras').click()")
    full = canvas_rgb(browser)
    browser.execute_script("h3d.setMoving(true)")
    sample = canvas_rgb(browser)
    drawn = lambda img: int((~colour_mask(img, BACKGROUND)).sum())  # noqa: E731
    assert 0 < drawn(sample) < 0.7 * drawn(full)
    browser.execute_script("h3d.setMoving(false)")
    assert np.array_equal(canvas_rgb(browser), full)
    canvas = browser.find_element("css selector", "#view canvas")
    ActionChains(browser).move_to_element(canvas).click_and_hold().move_by_offset(120, 0) \
        .move_by_offset(60, 10).release().perform()
    turned = canvas_rgb(browser)
    assert not np.array_equal(turned, full)
    assert drawn(turned) > 2 * drawn(sample)   # the drag ended: every point is drawn again
    assert console_errors(browser) == []


def test_part_meshes_drawn_picked_and_hidden(page):
    """Part meshes alone (points off): they cover the statue's parts, a click on one reports
    its part, and that part's check box hides its mesh."""
    page.find_element("id", "show-points").click()
    assert (~colour_mask(canvas_rgb(page), BACKGROUND)).mean() < 0.001  # nothing drawn without points
    page.find_element("id", "show-meshes").click()
    img = canvas_rgb(page)
    drawn = ~colour_mask(img, BACKGROUND)
    assert drawn.mean() > 0.01
    meshes = page.execute_script("return H3D.meta.meshes.map(m => m.part_id)")
    xy = solid_pixel(drawn, 4)
    click_canvas(page, *xy)
    pick = page.execute_script("return window.h3d.lastPick")
    assert pick["kind"] == "part" and pick["part_id"] in meshes
    page.find_element("css selector", f'#parts input[data-pid="{pick["part_id"]}"]').click()
    after = canvas_rgb(page)
    assert not np.array_equal(after[xy[1], xy[0]], img[xy[1], xy[0]])  # that mesh is gone from the pixel
    page.find_element("css selector", f'#parts input[data-pid="{pick["part_id"]}"]').click()
