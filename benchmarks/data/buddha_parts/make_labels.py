"""Rebuild labels/, ignore/ and preview/ of this folder from polygons.json (README.md);
the statue region comes from ../buddha_statue_masks/<stem>.png.

    PYTHONPATH=. .venv/bin/python benchmarks/data/buddha_parts/make_labels.py [SRC_DIR]

SRC_DIR defaults to /work/shared/data/alicevision_buddha_subset/buddha.
"""
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from parts_labels import build  # noqa: E402

SRC = "/work/shared/data/alicevision_buddha_subset/buddha"

if __name__ == "__main__":
    src = Path(sys.argv[1] if len(sys.argv) > 1 else SRC)
    for name in build(HERE, src, statue_masks=HERE.parent / "buddha_statue_masks", scale=0.25):
        print(name)
