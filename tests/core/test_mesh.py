import numpy as np

from heritage3d.core.mesh import fill_normals, screened_poisson


def sphere(n=6000, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p, p.copy()  # unit sphere: the outward normal is the point


def test_fill_normals_estimates_and_orients_missing_ones():
    xyz, nrm = sphere()
    missing = np.zeros(len(xyz), bool)
    missing[::50] = True
    given = nrm.copy()
    given[missing] = 0
    out = fill_normals(xyz, given, missing)
    cos = np.einsum("ij,ij->i", out[missing], nrm[missing])
    assert cos.min() > np.cos(np.radians(10))  # outward and within 10 degrees
    np.testing.assert_array_equal(out[~missing], nrm[~missing])  # given ones kept


def test_screened_poisson_with_some_normals_missing_is_the_sphere():
    xyz, nrm = sphere()
    nrm[::40] = 0
    mesh, dens, depth = screened_poisson(xyz, nrm, spacing=0.03, depth=6)
    r = np.linalg.norm(np.asarray(mesh.vertices), axis=1)
    assert len(dens) == len(r) and depth == 6
    assert abs(np.median(r) - 1) < 0.02
