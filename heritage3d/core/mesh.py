"""Surface meshes of point sets: screened Poisson, watertight part meshes, their figures.

One module for what the part index (``WS/model/meshes``), export (STL/3MF/GLB) and the
texture surface build, so that they mesh a part the same way.
"""
from __future__ import annotations

import numpy as np

from .. import logger

TRIM_QUANTILE = 0.05  # part meshes: Poisson vertices of the lowest density share are trimmed


def vertex_normals(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) area-weighted unit vertex normals of positions V (N, 3) and triangles T (M, 3);
    vertices of zero-area neighbourhoods get +z."""
    fn = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, T[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 0, n / np.maximum(norm, 1e-30), [0.0, 0.0, 1.0])


def screened_poisson(xyz: np.ndarray, normals: np.ndarray, spacing: float, depth: int | None = None,
                     max_depth: int = 9):
    """Screened Poisson surface (open3d) of points (N, 3) with outward normals (N, 3);
    normals are estimated and oriented when some are missing (zero). ``depth`` None: one
    octree cell per point ``spacing`` (scene units), clipped to 5..``max_depth``. One
    thread: open3d's threaded solve gives another surface on every run, and the same
    cloud must give the same mesh and texture.
    -> (open3d TriangleMesh, per-vertex density (V,) float64, depth used)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    n = np.asarray(normals, np.float64)
    missing = np.linalg.norm(n, axis=1) < 0.5 if len(n) == len(xyz) else np.ones(len(xyz), bool)
    if missing.all():
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
        pcd.orient_normals_consistent_tangent_plane(8)
    else:
        pcd.normals = o3d.utility.Vector3dVector(fill_normals(xyz, n, missing) if missing.any() else n)
    extent = float(np.max(xyz.max(0) - xyz.min(0)))
    depth = depth or int(np.clip(np.ceil(np.log2(max(extent / max(spacing, 1e-12), 2))), 5, max_depth))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth, n_threads=1)
    return mesh, np.asarray(dens), depth


def fill_normals(xyz: np.ndarray, normals: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """Normals (N, 3) with the ``missing`` (N,) bool ones estimated from the points
    (N, 3) (plane of the 16 nearest) and oriented like the given normals of their 8
    nearest neighbours: a global orientation costs seconds per 100 k points."""
    from scipy.spatial import cKDTree

    q = xyz[missing]
    _, nn = cKDTree(xyz).query(q, k=min(16, len(xyz)))
    nb = xyz[nn.reshape(len(q), -1)]
    d = nb - nb.mean(1, keepdims=True)
    est = np.linalg.eigh(np.einsum("mki,mkj->mij", d, d))[1][:, :, 0]  # smallest eigenvalue's vector
    given = normals[~missing]
    _, nn = cKDTree(xyz[~missing]).query(q, k=min(8, len(given)))
    ref = given[nn.reshape(len(q), -1)].sum(1)
    out = np.array(normals, np.float64)
    out[missing] = np.where((np.einsum("ij,ij->i", est, ref) < 0)[:, None], -est, est)
    return out


def mesh_stats(mesh) -> tuple[float, float, bool]:
    """(surface area, volume (NaN unless watertight), watertight) of a trimesh mesh."""
    tight = bool(mesh.is_watertight)
    return float(mesh.area), float(abs(mesh.volume)) if tight else float("nan"), tight


def _largest(mesh):
    parts = mesh.split(only_watertight=False)
    return max(parts, key=lambda m: m.area) if len(parts) > 1 else mesh


def part_mesh(xyz: np.ndarray, normals: np.ndarray, spacing: float, depth: int | None = None,
              trim_quantile: float = TRIM_QUANTILE):
    """Watertight mesh (trimesh.Trimesh) of a part's points (N, 3) with outward
    normals (N, 3) at point spacing ``spacing``: screened Poisson (open3d), the
    lowest-density vertices trimmed, the largest piece kept and its holes closed by
    fans. The trim is relaxed (down to none: untrimmed Poisson surfaces are closed)
    until trimesh says the result is watertight. Where even that is not watertight (a
    few dozen sparse points, such as a small stray instance), the points' convex hull
    is returned instead: a closed approximation that can still be printed. None when
    neither gives a surface."""
    import trimesh

    if len(xyz) < 10:
        return None
    mesh, dens, _ = screened_poisson(xyz, normals, spacing, depth)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    best = None
    for q in (trim_quantile, trim_quantile / 4, 0.0) if len(F) else ():
        keep_v = dens >= np.quantile(dens, q) if q > 0 else np.ones(len(V), bool)
        f = F[keep_v[F].all(1)]
        tm = trimesh.Trimesh(V, f, process=True)
        if len(tm.faces) == 0:
            continue
        tm = _largest(tm)
        if not tm.is_watertight:
            trimesh.repair.fill_holes(tm, use_fan=True)
        trimesh.repair.fix_normals(tm)
        best = tm
        if tm.is_watertight:
            return tm
    try:
        hull = trimesh.convex.convex_hull(np.asarray(xyz, np.float64))
    except Exception:  # noqa: BLE001 - qhull refuses flat or degenerate point sets
        return best
    if hull.is_watertight and hull.volume > 0:
        logger.debug("part mesh: Poisson surface of %d points is not watertight; using their convex hull", len(xyz))
        return hull
    return best
