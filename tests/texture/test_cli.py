"""``heritage3d texture``: the Khronos validator on the GLB, and one-line errors."""
import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from heritage3d.cli import main as cli

VALIDATOR_VERSION = "2.0.0-dev.3.10"
CACHE = Path.home() / ".cache" / "heritage3d" / "gltf-validator"
_JS = """const v = require(process.argv[2]);
const data = new Uint8Array(require('fs').readFileSync(process.argv[3]));
v.validateBytes(data, {maxIssues: 1000}).then(r => console.log(JSON.stringify(r.issues)))
 .catch(e => { console.error(String(e)); process.exit(1); });"""


def validator() -> Path:
    """The npm gltf-validator package, installed into the cache on first use."""
    if not shutil.which("npm") or not shutil.which("node"):
        pytest.skip("npm/node not installed: cannot run the Khronos glTF validator")
    pkg = CACHE / "node_modules" / "gltf-validator"
    if not (pkg / "package.json").exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(["npm", "install", "--silent", "--prefix", str(CACHE),
                            f"gltf-validator@{VALIDATOR_VERSION}"], capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            pytest.fail(f"npm install gltf-validator failed: {r.stderr[-500:]}")
    return pkg


def run(*args):
    return CliRunner().invoke(cli, list(map(str, args)))


@pytest.fixture(scope="module")
def glb(sphere_ws):
    r = run("texture", "-w", sphere_ws.root, "--budget", "2000", "--texture-size", "256", "--views-per-face", "4",
            "--overwrite")
    assert r.exit_code == 0, r.output
    return sphere_ws.exports / "textured.glb"


def test_glb_passes_the_khronos_validator(glb, tmp_path):
    js = tmp_path / "validate.js"
    js.write_text(_JS)
    r = subprocess.run(["node", str(js), str(validator()), str(glb)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    issues = json.loads(r.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


def test_report(glb, sphere_ws):
    rep = json.loads((sphere_ws.report / "texture.json").read_text())
    assert 1500 <= rep["faces"] <= 2000 and rep["patches"] >= 1 and rep["parameters"]["views_per_face"] == 4
    assert set(rep["parts"]) == {"body", "face"} and rep["files"]["textured.glb"] > 0


def _one_line(r, *words):
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and line.startswith("error: ") and all(w in line for w in words), line


def test_errors(sphere_ws, tmp_path):
    # a workspace without a fused model
    (tmp_path / "empty").mkdir()
    _one_line(run("texture", "-w", tmp_path / "empty"), "no indexed model", "run fuse first")
    # a budget below 1000 faces, or not a budget
    _one_line(run("texture", "-w", sphere_ws.root, "--budget", "999"), "--budget 999", "1000")
    _one_line(run("texture", "-w", sphere_ws.root, "--budget", "phone"), "--budget")
    # photos missing, or of another size than the cameras (named)
    ws = tmp_path / "ws"
    shutil.copytree(sphere_ws.root, ws)
    (ws / "dense" / "images" / "view_003.png").unlink()
    _one_line(run("texture", "-w", ws, "--overwrite"), "view_003.png", "photo missing")
    img = np.zeros((100, 120, 3), np.uint8)
    cv2.imwrite(str(ws / "dense" / "images" / "view_003.png"), img)
    _one_line(run("texture", "-w", ws, "--overwrite"), "view_003.png", "120x100", "240x180")
    # original photos given but one is missing there
    photos = tmp_path / "photos"
    photos.mkdir()
    _one_line(run("texture", "-w", sphere_ws.root, "--images", photos, "--overwrite"), "photo missing")
