"""Statue masks of a real photo set without a segmenter, for the real-photo checks of the
texture, viewer and quickstart pictures while no trained segmenter is at hand.

Input: a workspace fused with its surroundings (``heritage3d fuse -w SURROUND
--annotations ALL_BODY.json``: a COCO file listing the images with no annotations, so
every pixel is body and fusion keeps everything), and the reconstructed workspace.
The statue: seeded at the point nearest every camera's optical axis (the cameras look at
it), cut as fusion cuts a statue from part-only masks (anatomy.statue: region around
the vertical axis, ground plane and below removed, the components holding the seeds),
rendered back into every photo (anatomy.propagate.render_parts with the MVS depth) and
written as a segments folder of background / body probabilities, which
``heritage3d fuse -w WS --segments OUT`` and ``heritage3d texture --masks OUT`` read.

    python benchmarks/data/geometry_masks.py SURROUND_WS WS OUT
"""
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from heritage3d.anatomy.propagate import PropagateConfig, render_parts, to_photo
from heritage3d.anatomy.statue import find_statue
from heritage3d.core.colmap_io import read_array, read_views
from heritage3d.index import read_model
from heritage3d.core.views import photo_cameras
from heritage3d.core.workspace import Workspace

surround, ws, out = Workspace(sys.argv[1]), Workspace(sys.argv[2]), Path(sys.argv[3])
m = read_model(surround.model)
p = m.points
xyz = np.stack([p["x"], p["y"], p["z"]], 1).astype(np.float64)
nrm = np.stack([p["nx"], p["ny"], p["nz"]], 1).astype(np.float64)
voxel = float(m.manifest["voxel_size"])
views = list(read_views(ws.sparse).values())
# the point nearest all optical axes: sum over cameras of (I - d d^T)(x - c) = 0
A, b = np.zeros((3, 3)), np.zeros(3)
for v in views:
    d = v.R[2]
    P = np.eye(3) - np.outer(d, d)
    A += P
    b += P @ v.center
focus = np.linalg.solve(A, b)
dist = np.linalg.norm(xyz - focus, axis=1)
seed = dist <= np.quantile(dist, 0.02)
label = np.where(seed, 1, 0).astype(np.uint8)
keep, info = find_statue(xyz, nrm, label, views, [1], voxel)
print("focus", focus, "seed", seed.sum(), info)
st = xyz[keep]
tree = cKDTree(st)
conf = PropagateConfig()
cams = photo_cameras(ws)
(out / "probs").mkdir(parents=True, exist_ok=True)
for v in views:
    depth = read_array(ws.depth_map(v.name))
    lab = render_parts(v, depth, st, np.zeros(len(st), np.int32), tree, voxel, conf)
    mask = to_photo((lab >= 0).astype(np.uint8), v, cams.get(v.name), 0).astype(bool)
    np.savez_compressed(out / "probs" / f"{Path(v.name).stem}.npz",
                        probs=np.stack([~mask, mask]).astype(np.uint8) * 255, label_ids=np.array([255, 0]))
    print(v.name, round(mask.mean(), 3))
