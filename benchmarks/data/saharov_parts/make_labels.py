"""Rebuild labels/, ignore/ and preview/ of this folder from polygons.json (README.md).

    PYTHONPATH=. .venv/bin/python benchmarks/data/saharov_parts/make_labels.py [SRC_DIR]

SRC_DIR defaults to /work/shared/data/photogrammetrycourse_saharov32.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from parts_labels import build  # noqa: E402

SRC = "/work/shared/data/photogrammetrycourse_saharov32"

if __name__ == "__main__":
    for name in build(Path(__file__).resolve().parent, Path(sys.argv[1] if len(sys.argv) > 1 else SRC), scale=1.0):
        print(name)
