"""Maintainer tool: vendor three.js from the npm registry into ``assets/vendor/three/``.

    python -m heritage3d.viewer.vendor_three 0.147.0

Runs ``npm pack three@VERSION`` (the npm client, no other download), unpacks the
tarball and copies the classic-script builds the viewer loads with ``<script>``
tags (``file://`` pages cannot import ES modules from disk): ``build/three.min.js``,
``examples/js/controls/OrbitControls.js``, ``examples/js/loaders/GLTFLoader.js``,
plus ``LICENSE`` and a ``VERSION`` file. ``examples/js`` was removed from the package
in r148, so a newer version needs the viewer to be bundled differently (see
docs/viewer.md). Never run at run time: the package ships the copied files.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

FILES = {"build/three.min.js": "three.min.js",
         "examples/js/controls/OrbitControls.js": "OrbitControls.js",
         "examples/js/loaders/GLTFLoader.js": "GLTFLoader.js",
         "LICENSE": "LICENSE"}
DEST = Path(__file__).resolve().parent / "assets" / "vendor" / "three"


def vendor(version: str, dest: Path = DEST) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        info = json.loads(subprocess.run(["npm", "pack", f"three@{version}", "--pack-destination", tmp,
                                          "--json", "--silent"], check=True, capture_output=True,
                                         text=True).stdout)[0]
        (tgz,) = Path(tmp).glob("three-*.tgz")
        with tarfile.open(tgz) as tar:
            tar.extractall(tmp, filter="data")
        pkg = Path(tmp) / "package"
        missing = [f for f in FILES if not (pkg / f).exists()]
        if missing:
            sys.exit(f"three@{version} lacks {', '.join(missing)} (examples/js left the package in r148)")
        dest.mkdir(parents=True, exist_ok=True)
        for src, name in FILES.items():
            shutil.copyfile(pkg / src, dest / name)
        (dest / "VERSION").write_text(f"three@{info['version']} from the npm registry "
                                      f"(`npm pack three@{version}`), integrity {info['integrity']}\n")
    return dest


if __name__ == "__main__":
    print(vendor(sys.argv[1] if len(sys.argv) > 1 else "0.147.0"))
