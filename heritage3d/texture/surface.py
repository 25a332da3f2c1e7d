"""Surface of the fused cloud: screened Poisson, density trim, cleaning, decimation."""
from __future__ import annotations

import numpy as np

from .. import logger
from ..core.mesh import screened_poisson


def poisson_surface(xyz: np.ndarray, normals: np.ndarray, spacing: float, depth: int | None = None,
                    trim_quantile: float = 0.03, min_component: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Screened Poisson surface (open3d) of points (N, 3) with outward normals (N, 3) at
    point spacing ``spacing`` (scene units). Vertices whose Poisson density is in the
    lowest ``trim_quantile`` share and that lie more than 2 spacings from every point
    are dropped (the surface Poisson invents far from the samples), then connected
    pieces under ``min_component`` of the faces,
    degenerate/duplicated faces and non-manifold edges are removed.
    Returns vertices (V, 3) float64 and faces (F, 3) int64."""
    # one octree cell per point spacing, within open3d's practical range on 2 cores
    mesh, dens, depth = screened_poisson(xyz, normals, spacing, depth, max_depth=10)
    if trim_quantile > 0 and len(dens):
        # low density alone also cuts random holes into evenly sampled surfaces: trim
        # only low-density vertices that are also away from every sample (invented surface)
        from scipy.spatial import cKDTree
        far = cKDTree(xyz).query(np.asarray(mesh.vertices))[0] > 2 * spacing
        mesh.remove_vertices_by_mask((dens < np.quantile(dens, trim_quantile)) & far)
    mesh = clean_mesh(mesh, min_component)
    logger.info("surface: Poisson depth %d -> %d vertices, %d faces", depth, len(mesh.vertices),
                len(mesh.triangles))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles).astype(np.int64)


def clean_mesh(mesh, min_component: float = 0.01):
    """open3d TriangleMesh without small pieces (< ``min_component`` of the faces),
    degenerate, duplicated and non-manifold-edge faces, or unreferenced vertices."""
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_duplicated_vertices()
    mesh.remove_non_manifold_edges()
    if len(mesh.triangles):
        cluster, count, _ = mesh.cluster_connected_triangles()
        cluster, count = np.asarray(cluster), np.asarray(count)
        mesh.remove_triangles_by_mask(count[cluster] < min_component * len(cluster))
    mesh.remove_unreferenced_vertices()
    return mesh


def decimate(V: np.ndarray, F: np.ndarray, faces: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation (fast-simplification) of (V (N, 3), F (M, 3)) to about ``faces``
    faces (None or >= M: unchanged), then cleaned again (decimation can pinch edges)."""
    if faces is None or len(F) <= faces:
        return V, F
    import fast_simplification
    import open3d as o3d

    V2, F2 = fast_simplification.simplify(np.asarray(V, np.float32), np.asarray(F, np.int32),
                                          target_reduction=1.0 - faces / len(F))
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V2.astype(np.float64)),
                                     o3d.utility.Vector3iVector(F2.astype(np.int32)))
    mesh = clean_mesh(mesh, 0.0)
    logger.info("surface: decimated %d -> %d faces", len(F), len(mesh.triangles))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles).astype(np.int64)


def face_normals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (M, 3) (right-hand order of F) and areas (M,) of the faces."""
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    a = np.linalg.norm(c, axis=1)
    return c / np.maximum(a, 1e-30)[:, None], a / 2


def face_adjacency(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of faces sharing an edge (E, 2) and that edge's vertices (E, 2). Edges with
    more than two faces (none after cleaning) pair their first two."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(len(F)), 3)
    key = e[:, 0] * (int(F.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    k = key[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    return np.stack([fid[order][same], fid[order][same + 1]], 1), e[order][same]
