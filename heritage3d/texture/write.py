"""Writers of the textured mesh: binary glTF 2.0 (GLB, one node + mesh + primitive per
part, one shared material and texture) and Wavefront OBJ + MTL + PNG."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np

from ..core.io import atomic_file
from ..core.mesh import vertex_normals

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
FLOAT, UINT32 = 5126, 5125


def png_bytes(image: np.ndarray) -> bytes:
    """PNG of an (H, W, 3) uint8 RGB image (sRGB)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def split_parts(faces: np.ndarray, face_part: np.ndarray, names: dict[int, str]):
    """[(part id, name, corner ids (K,), faces (m, 3) into them)] per part with faces."""
    out = []
    for pid in sorted(set(face_part.tolist())):
        f = faces[face_part == pid]
        used, inv = np.unique(f, return_inverse=True)
        out.append((pid, names.get(pid, f"part_{pid}"), used, inv.reshape(-1, 3)))
    return out


def write_glb(path: Path, positions: np.ndarray, uv: np.ndarray, parts: list, image: np.ndarray,
              png: bytes | None = None) -> Path:
    """GLB with one node/mesh/primitive per part (``parts`` from :func:`split_parts`),
    positions (U, 3) metres, uv (U, 2) in [0, 1] (v down), normals from the faces and
    the atlas image embedded as PNG. Written atomically."""
    P = positions.astype(np.float32)
    bin_ = bytearray()
    views, accessors, meshes, nodes = [], [], [], []

    def add_view(data: bytes, target: int | None) -> int:
        while len(bin_) % 4:
            bin_.append(0)
        v = {"buffer": 0, "byteOffset": len(bin_), "byteLength": len(data)}
        if target:
            v["target"] = target
        bin_.extend(data)
        views.append(v)
        return len(views) - 1

    def add_accessor(a: np.ndarray, kind: str, ctype: int, target: int, minmax: bool = False) -> int:
        acc = {"bufferView": add_view(np.ascontiguousarray(a).tobytes(), target), "componentType": ctype,
               "count": int(len(a)), "type": kind}
        if minmax:
            acc["min"], acc["max"] = a.min(0).tolist(), a.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    for pid, name, used, f in parts:
        p = P[used]
        n = vertex_normals(positions[used].astype(np.float64), f).astype(np.float32)
        mesh = {"name": name, "primitives": [{
            "attributes": {"POSITION": add_accessor(p, "VEC3", FLOAT, ARRAY_BUFFER, True),
                           "NORMAL": add_accessor(n, "VEC3", FLOAT, ARRAY_BUFFER),
                           "TEXCOORD_0": add_accessor(uv[used].astype(np.float32), "VEC2", FLOAT, ARRAY_BUFFER)},
            "indices": add_accessor(f.astype(np.uint32).ravel(), "SCALAR", UINT32, ELEMENT_ARRAY_BUFFER),
            "material": 0, "mode": 4}]}
        meshes.append(mesh)
        nodes.append({"name": name, "mesh": len(meshes) - 1, "extras": {"part_id": int(pid)}})
    img_view = add_view(png or png_bytes(image), None)
    while len(bin_) % 4:
        bin_.append(0)
    doc = {"asset": {"version": "2.0", "generator": "heritage3d texture"},
           "scene": 0, "scenes": [{"name": "statue", "nodes": list(range(len(nodes)))}],
           "nodes": nodes, "meshes": meshes,
           "materials": [{"name": "atlas", "pbrMetallicRoughness": {
               "baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0}}],
           "textures": [{"sampler": 0, "source": 0}],
           "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
           "images": [{"bufferView": img_view, "mimeType": "image/png", "name": "atlas"}],
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(bin_)}]}
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(bin_)
    with atomic_file(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, total))
        fh.write(struct.pack("<I4s", len(js), b"JSON") + js)
        fh.write(struct.pack("<I4s", len(bin_), b"BIN\0") + bytes(bin_))
    return Path(path)


def write_obj(path: Path, positions: np.ndarray, uv: np.ndarray, parts: list, image: np.ndarray,
              png_data: bytes | None = None) -> list[Path]:
    """``path`` (.obj, one ``o``/``g`` group per part) + ``.mtl`` + ``.png`` atlas beside it,
    each written atomically. OBJ texture coordinates have v up (1 - glTF's v)."""
    path = Path(path)
    mtl, png = path.with_suffix(".mtl"), path.with_suffix(".png")
    with atomic_file(png) as tmp:
        tmp.write_bytes(png_data or png_bytes(image))
    with atomic_file(mtl) as tmp:
        tmp.write_text(f"newmtl atlas\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {png.name}\n")
    lines = [f"# heritage3d texture: {sum(len(p[3]) for p in parts)} faces", f"mtllib {mtl.name}"]
    base = 1
    for pid, name, used, f in parts:
        n = vertex_normals(positions[used].astype(np.float64), f).astype(np.float32)
        lines.append(f"o {name}\ng {name}\nusemtl atlas")
        t = np.c_[uv[used][:, 0], 1.0 - uv[used][:, 1]]
        g = np.repeat(f + base, 3, axis=1)  # v/vt/vn share the index
        # one C-level format per block: a Python loop per line is slow on large meshes
        for fmt, arr in (("v %.6f %.6f %.6f", positions[used]), ("vt %.6f %.6f", t),
                         ("vn %.5f %.5f %.5f", n), ("f %d/%d/%d %d/%d/%d %d/%d/%d", g)):
            if len(arr):
                lines.append("\n".join([fmt] * len(arr)) % tuple(arr.ravel().tolist()))
        base += len(used)
    with atomic_file(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return [path, mtl, png]
