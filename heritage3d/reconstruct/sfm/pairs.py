"""Image pairs worth matching with a learned matcher (seconds per pair on a CPU).

All pairs while they are few (``exhaustive_max_pairs``); otherwise each image's
``num_retrieval`` most similar images by a global descriptor -- GeM-pooled last-stage
features of the ImageNet EfficientNet-Lite0 of :mod:`..backbone` (weights from its wheel)
-- plus, for ordered captures (videos), its ``sequential_overlap``
successors.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ... import logger

RETRIEVAL_SIZE = 320  # px, longest side fed to the backbone


def global_descriptors(folder: Path, names: list[str]) -> np.ndarray:
    """(N, C) L2-normalised GeM (p = 3) pooled EfficientNet-Lite0 stride-32 features."""
    import torch

    from ...core.efficientnet import IMAGE_MEAN, IMAGE_STD, imagenet_features
    from ..images import load_upright
    net = imagenet_features("efficientnet_lite0")
    mean, std = torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), torch.tensor(IMAGE_STD).view(1, 3, 1, 1)
    out = []
    with torch.inference_mode():
        for n in names:
            rgb = np.asarray(load_upright(Path(folder) / n, RETRIEVAL_SIZE))
            x = (torch.from_numpy(rgb.copy()).permute(2, 0, 1)[None].float() / 255 - mean) / std
            f = net(x).clamp(min=1e-6)
            out.append(f.pow(3).mean(dim=(2, 3)).pow(1 / 3)[0].numpy())
    d = np.array(out, np.float64)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def select(folder: Path, names: list[str], num_retrieval: int = 8, sequential_overlap: int = 0,
           exhaustive_max_pairs: int = 120) -> tuple[list[tuple[str, str]], dict]:
    """Pairs (name_a < name_b) and a record {mode, pairs, seconds}."""
    t = time.perf_counter()
    n = len(names)
    every = [(names[i], names[j]) for i in range(n) for j in range(i + 1, n)]
    if len(every) <= exhaustive_max_pairs:
        return every, {"mode": "exhaustive", "pairs": len(every), "seconds": 0.0}
    d = global_descriptors(folder, names)
    sim = d @ d.T
    np.fill_diagonal(sim, -np.inf)
    chosen = set()
    for i in range(n):
        for j in np.argsort(-sim[i])[:num_retrieval]:
            chosen.add((min(i, int(j)), max(i, int(j))))
        for k in range(1, sequential_overlap + 1):
            if i + k < n:
                chosen.add((i, i + k))
    pairs = [(names[i], names[j]) for i, j in sorted(chosen)]
    rec = {"mode": "retrieval" + ("+sequential" if sequential_overlap else ""), "pairs": len(pairs),
           "seconds": round(time.perf_counter() - t, 2)}
    logger.info("pairs: %d of %d by retrieval (%d per image%s) in %.1f s", len(pairs), len(every), num_retrieval,
                f", {sequential_overlap} sequential" if sequential_overlap else "", rec["seconds"])
    return pairs, rec
