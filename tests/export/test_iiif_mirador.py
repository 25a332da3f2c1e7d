"""The IIIF export opened by Mirador 4 (npm ``mirador@4.0.0``, its UMD build) in headless
Chromium, everything served from a loopback port: the photo is drawn, and with
"highlight all annotations" on, each part's pixels are tinted towards its label colour
(the SVG path is filled at 35 % opacity in that colour) while the rest of the photo is
unchanged.

The Mirador build comes from the npm registry through the npm client (``npm pack``) once,
cached in ``~/.cache/heritage3d-test/mirador-4.0.0/``; the test skips when npm or Chromium
is missing."""
from __future__ import annotations

import functools
import http.server
import json
import shutil
import subprocess
import tarfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from heritage3d import export

MIRADOR = "4.0.0"
CACHE = Path.home() / ".cache" / "heritage3d-test" / f"mirador-{MIRADOR}"
PAGE = """<!doctype html><html><head><meta charset="utf-8">
<style>html, body, #m {{ margin: 0; width: 100%; height: 100%; }}</style></head>
<body><div id="m"></div><script src="mirador.min.js"></script><script>
Mirador.viewer({{id: "m", windows: [{{manifestId: "{manifest}", canvasIndex: {index},
  thumbnailNavigationPosition: "off"}}],
  window: {{allowClose: false, allowMaximize: false, allowFullscreen: false, hideWindowTitle: true,
            sideBarOpen: false, forceDrawAnnotations: true, highlightAllAnnotations: {highlight}}},
  workspace: {{showZoomControls: false}}, workspaceControlPanel: {{enabled: false}}}});
</script></body></html>"""


def mirador_js() -> Path:
    """``mirador.min.js`` of mirador@MIRADOR (``npm pack``, cached); skips without npm."""
    js = CACHE / "mirador.min.js"
    if js.exists():
        return js
    if shutil.which("npm") is None:
        pytest.skip("npm is not installed (needed once to fetch mirador@%s)" % MIRADOR)
    tmp = CACHE.with_name(CACHE.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        subprocess.run(["npm", "pack", f"mirador@{MIRADOR}", "--pack-destination", str(tmp), "--silent"],
                       check=True, capture_output=True, timeout=300)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"npm pack mirador@{MIRADOR} failed: {exc}")
    (tgz,) = tmp.glob("mirador-*.tgz")
    with tarfile.open(tgz) as tar:
        for name in ("package/dist/mirador.min.js", "package/LICENSE"):
            (tmp / Path(name).name).write_bytes(tar.extractfile(name).read())
    tgz.unlink()
    tmp.rename(CACHE)
    return js


@pytest.fixture
def served(tmp_path):
    """A loopback HTTP server of ``tmp_path/www``: (root, base URL)."""
    root = tmp_path / "www"
    root.mkdir()
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass
    handler = functools.partial(Quiet, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield root, f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()


def screenshot(driver, url: str) -> np.ndarray:
    """RGB screenshot once Mirador has drawn the canvas and stopped changing."""
    from selenium.webdriver.support.ui import WebDriverWait

    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    driver.get(url)
    WebDriverWait(driver, 90).until(lambda d: d.execute_script(
        "return document.querySelector('.openseadragon-canvas canvas') !== null"))
    pointer = ActionBuilder(driver)
    pointer.pointer_action.move_to_location(3, 3)  # off the photo: no annotation is hovered
    pointer.perform()
    last = None
    for _ in range(60):  # tiles and annotation overlays arrive asynchronously
        time.sleep(1.0)
        img = cv2.imdecode(np.frombuffer(driver.get_screenshot_as_png(), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
        if last is not None and np.array_equal(img, last) and img.std() > 5:
            return img
        last = img
    return last


def locate(shot: np.ndarray, photo: np.ndarray) -> tuple[float, int, int, float]:
    """(scale, x, y, score): where the photo appears in the screenshot (best normalised
    cross-correlation over scales, of the photo's top 70 %: Mirador's canvas navigation bar
    covers its bottom)."""
    best = (0.0, 0, 0, -1.0)
    gray = cv2.cvtColor(shot, cv2.COLOR_RGB2GRAY)
    for s in np.linspace(0.5, 3.0, 126):
        w, h = round(photo.shape[1] * s), round(photo.shape[0] * s)
        if w >= gray.shape[1] or h >= gray.shape[0]:
            break
        tpl = cv2.cvtColor(cv2.resize(photo, (w, h), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
        res = cv2.matchTemplate(gray, tpl[:int(0.7 * h)], cv2.TM_CCOEFF_NORMED)
        _, score, _, (x, y) = cv2.minMaxLoc(res)
        if score > best[3]:
            best = (float(s), int(x), int(y), float(score))
    return best


@pytest.mark.slow  # a browser, two page loads that settle, a scale search: ~1-3 min on a loaded machine
def test_mirador_draws_the_photo_and_the_part_annotations(ws, served, tmp_path):
    from heritage3d.viewer.browser import open_browser

    if not Path("/usr/bin/chromium").exists() or not Path("/usr/bin/chromedriver").exists():
        pytest.skip("/usr/bin/chromium or /usr/bin/chromedriver is not installed")
    pytest.importorskip("selenium", reason="selenium is a dev dependency")
    root, url = served
    shutil.copy(mirador_js(), root / "mirador.min.js")
    export.main({"iiif_base_url": url + "iiif/"}, ws, formats=["iiif"])
    shutil.copytree(ws / "exports" / "iiif", root / "iiif")
    manifest = json.loads((root / "iiif" / "manifest.json").read_text())
    labels = {int(k): v for k, v in json.loads((ws / "model" / "labels.json").read_text()).items()}
    # the photo whose annotations cover the most pixels
    stems = [c["label"]["none"][0].rsplit(".", 1)[0] for c in manifest["items"]]
    maps = [cv2.imread(str(ws / "model" / "views" / f"{s}.png"), cv2.IMREAD_UNCHANGED) for s in stems]
    index = int(np.argmax([((m > 0) & (m < 255)).sum() for m in maps]))
    label_map = maps[index]
    photo = cv2.imread(str(root / "iiif" / "images" / manifest["items"][index]["label"]["none"][0]))[:, :, ::-1]
    for highlight in ("false", "true"):
        (root / f"{highlight}.html").write_text(PAGE.format(manifest=url + "iiif/manifest.json", index=index,
                                                            highlight=highlight))
    driver = open_browser(tmp_path / "chromium", 1200, 800)
    try:
        off = screenshot(driver, url + "false.html")
        on = screenshot(driver, url + "true.html")
        cv2.imwrite(str(tmp_path / "mirador_off.png"), off[:, :, ::-1])
        errors = [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
    finally:
        driver.quit()
    cv2.imwrite(str(tmp_path / "mirador_on.png"), on[:, :, ::-1])
    # Mirador 4 itself logs React deprecation warnings as errors: only failed loads count
    assert not [e for e in errors if "Failed to load" in e and "favicon" not in e], errors
    s, x, y, score = locate(off, photo)
    assert score >= 0.8, f"the photo is not in Mirador's screenshot (best match {score:.2f} at scale {s:.2f})"
    h, w = round(photo.shape[0] * s), round(photo.shape[1] * s)
    screen_labels = cv2.resize(label_map, (w, h), interpolation=cv2.INTER_NEAREST)
    a, b = off[y:y + h, x:x + w].astype(float), on[y:y + h, x:x + w].astype(float)
    visible = np.zeros((h, w), bool)
    visible[:int(0.7 * h)] = True  # above the navigation bar
    screen_labels = np.where(visible, screen_labels, 254)  # 254: not compared
    inner = cv2.erode((screen_labels == 255).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert np.abs(b - a)[inner].mean() < 3, "annotations drawn outside every part"
    tinted = 0
    for lab in np.unique(label_map):
        if lab in (0, 254, 255):
            continue
        m = cv2.erode((screen_labels == lab).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        if m.sum() < 30:
            continue
        colour = np.asarray(labels[int(lab)]["color"], float)
        d_off = np.linalg.norm(a[m] - colour, axis=1).mean()
        d_on = np.linalg.norm(b[m] - colour, axis=1).mean()
        assert d_on < 0.8 * d_off, (labels[int(lab)]["name"], d_off, d_on)  # 35 % fill: 0.65 x in theory
        tinted += 1
    assert tinted >= 2
