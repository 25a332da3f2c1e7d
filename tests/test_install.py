"""``pip install .`` into a fresh venv outside the checkout, then ``heritage3d demo``: the
recipes, the label schema and the viewer assets must be package data, and nothing may
read the source tree.

The venv sees this environment's packages through a plain path line (no reinstall of
torch); the package itself is installed from a copy of the tracked files, with
``--no-deps``. The demo reuses the cached default segmenter when there is one (trained
on first use otherwise, about 10 min on 2 cores)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_pip_install_then_demo(tmp_path):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs the git checkout to list its files")
    src = tmp_path / "src"
    # what a checkout holds: tracked files and new ones not ignored (no .venv, caches, outputs)
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.splitlines()
    for f in files:
        if (REPO / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / f, src / f)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # the dependencies of this environment, as a plain path (its .pth files, such as this
    # checkout's editable install, are not processed)
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run([py, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q", str(src)],
                       cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    where = subprocess.run([py, "-c", "import heritage3d; print(heritage3d.__file__)"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).is_relative_to(venv), where
    shutil.rmtree(src)  # the demo must not need the source tree
    exe = str(venv / "bin" / "heritage3d")

    def run(*args, timeout=3600):
        return subprocess.run([exe, "-q", *map(str, args)], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=timeout)

    # the default segmenter's recipe and the label schema come from the installed package
    r = subprocess.run([py, "-c", "from heritage3d.segment.default import RECIPE; from heritage3d.core.labels import "
                        "DEFAULT_SCHEMA, load_schema; import yaml; yaml.safe_load(RECIPE.read_text()); "
                        "load_schema(); print(RECIPE); print(DEFAULT_SCHEMA)"],
                       cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert all(Path(p).is_relative_to(venv) for p in r.stdout.split()), r.stdout
    model = []
    if not _default_segmenter_cached(py, env, tmp_path):  # training it takes ~10 min idle: a tiny one instead
        r = run("synth", tmp_path / "photos", "--mode", "photos", "--statues", 4, "--views", 2, "--size", "128x96",
                "--seed", 3, "--no-dr-camera")
        assert r.returncode == 0, r.stderr[-2000:]
        r = run("train", "--config", _tiny_recipe(tmp_path), "--images", tmp_path / "photos" / "images",
                "--annotations", tmp_path / "photos" / "train.json", "--out", tmp_path / "run")
        assert r.returncode == 0, r.stderr[-2000:]
        model = ["--model", tmp_path / "run" / "model.pth"]
    out = tmp_path / "x"
    r = run("demo", out, *model)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-3000:])
    ws = out / "workspace"
    for p in ("model/manifest.json", "model/parts.csv", "exports/model.glb", "exports/textured.glb",
              "report/evaluate.json", "viewer/index.html", "viewer/three"):
        assert (ws / p).exists(), p
    assert "parts mIoU" in r.stdout


def _default_segmenter_cached(py, env, cwd) -> bool:
    """Whether the installed package finds its default segmenter in the cache (no training)."""
    code = ("import sys; from heritage3d.segment import default as d; "
            "d.synth_once = lambda *a, **k: sys.exit(3); d.segmenter()")
    return subprocess.run([py, "-c", code], cwd=cwd, env=env, capture_output=True).returncode == 0


def _tiny_recipe(tmp_path: Path) -> Path:
    """A model small enough to train in a minute (not meant to be accurate; as tests/segment's)."""
    path = tmp_path / "tiny.yaml"
    path.write_text("backbone: resnet18\nnorm: gn\ntrainable_layers: 5\nfpn_channels: 32\nbox_head_dim: 64\n"
                    "mask_head_channels: [32]\nanchor_sizes: [8, 16, 32, 64, 128]\nimage_size: 96\n"
                    "optimizer: adamw\nlr: 0.001\nwarmup_iters: 2\nbatch_size: 2\nepochs: 1\ndevice: cpu\n"
                    "threads: 1\nkeep_checkpoints: 1\n")
    return path
