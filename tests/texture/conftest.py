"""A textured sphere (radius 0.5 m, smooth colour bands) seen by 12 known cameras on
three rings; parts: the cap above z = 0.3 m is ``face`` (part 1), the rest ``body``."""
import numpy as np
import pytest

from heritage3d.testing import texture as S

RADIUS, CAP_Z = 0.5, 0.3
# exposure / white balance of each photo, for the seam tests (the known-answer test uses 1)
GAINS = [tuple(g) for g in np.random.default_rng(0).uniform(0.75, 1.25, (12, 3))]


def sphere():
    import open3d as o3d
    m = o3d.geometry.TriangleMesh.create_sphere(RADIUS, 50)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def _ws(path, gains):
    V, F = sphere()
    views = S.ring_views([0, 0, 0], 2.0, 12, 240, 180, elevations=(-30, 10, 45))
    return S.build_workspace(path, V, F, S.stripes(1.0), views, lambda p: (p[:, 2] > CAP_Z).astype(int),
                             {0: "body", 1: "face"}, gains=gains, points=15000)


@pytest.fixture(scope="session")
def sphere_ws(tmp_path_factory):
    """Workspace with photos at their true colours (shared: each test module writes the
    outputs it checks itself)."""
    return _ws(tmp_path_factory.mktemp("tex") / "ws", None)


@pytest.fixture(scope="session")
def gained_ws(tmp_path_factory):
    """The same scene, each photo with its own gain per channel (seams to level)."""
    return _ws(tmp_path_factory.mktemp("texg") / "ws", GAINS)
