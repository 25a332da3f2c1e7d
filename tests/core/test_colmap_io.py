import numpy as np
import pycolmap
from numpy.testing import assert_allclose, assert_array_equal

from heritage3d.core.colmap_io import pinhole_view, read_array, read_views, write_array, write_model
from heritage3d.core.geometry import depth_to_points, look_at, project, relative_rotation_errors


def test_dense_array_matches_pycolmap_reader(tmp_path):
    depth = np.random.default_rng(0).random((7, 9)).astype(np.float32)
    write_array(depth, tmp_path / "d.bin")
    dm = pycolmap.DepthMap()
    dm.read(str(tmp_path / "d.bin"))
    assert (dm.width, dm.height) == (9, 7)
    assert_array_equal(dm.to_array(), depth)
    assert_array_equal(read_array(tmp_path / "d.bin"), depth)
    normals = np.random.default_rng(1).normal(size=(5, 4, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    write_array(normals, tmp_path / "n.bin")
    pycolmap.NormalMap.from_array(normals).write(str(tmp_path / "ref.bin"))
    assert (tmp_path / "ref.bin").read_bytes() == (tmp_path / "n.bin").read_bytes()
    nm = pycolmap.NormalMap()
    nm.read(str(tmp_path / "n.bin"))
    assert_array_equal(nm.to_array(), normals)
    assert_array_equal(read_array(tmp_path / "n.bin"), normals)


def test_model_round_trip_and_projection(tmp_path):
    views = [pinhole_view(f"v{i}.jpg", 300, 310, 160, 120, *look_at([4 * np.cos(a), 4 * np.sin(a), 1], [0, 0, 1]),
                          320, 240) for i, a in enumerate(np.linspace(0, 2, 4))]
    write_model(tmp_path / "m", views)
    back = read_views(tmp_path / "m")
    for v in views:
        assert_allclose(back[v.name].R, v.R, atol=1e-12)
        assert_allclose(back[v.name].t, v.t, atol=1e-12)
        assert_allclose(back[v.name].K, v.K)
    # a pixel centre back-projected at depth d reprojects onto itself
    v = views[0]
    depth = np.full((240, 320), 2.5)
    X = depth_to_points(depth, v.K, v.R, v.t)
    uv, z = project(X.reshape(-1, 3), v.K, v.R, v.t)
    assert_allclose(z, 2.5)
    assert_allclose(uv[0], [0.5, 0.5], atol=1e-9)
    assert_allclose(uv[-1], [319.5, 239.5], atol=1e-9)
    assert relative_rotation_errors({n: b.R for n, b in back.items()}, {v.name: v.R for v in views}).max() < 1e-6
