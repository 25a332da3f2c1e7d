"""heritage3d.texture.atlas packing: one xatlas run that fills most of the atlas."""
import numpy as np
import xatlas

from heritage3d.texture.atlas import _pack


def test_charts_are_packed_once_and_fill_the_atlas(monkeypatch):
    rng = np.random.default_rng(0)
    side = rng.uniform(5, 40, 400)  # 400 square charts of 5-40 px, two triangles each
    corner = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    uv = np.concatenate([corner * s + [100.0 * i, 0] for i, s in enumerate(side)])
    faces = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * i for i in range(len(side))])
    runs = []
    real = xatlas.Atlas

    def counting():
        runs.append(1)
        return real()

    monkeypatch.setattr(xatlas, "Atlas", counting)
    vmap, f, uv01, (w, h), charts = _pack(uv, faces, 1024, 4)
    assert charts == 400 and len(runs) == 1
    assert max(w, h) <= 1024 and max(w, h) >= 0.85 * 1024  # no resolution thrown away
    assert uv01.min() >= 0 and uv01.max() <= 1
