"""Procedural humanoid statues on a plinth, with a part label per triangle.

Frame: z up, the statue faces +y, so its anatomical right is +x and its left
is -x (a person facing north has their right hand to the east). Units: metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from ..core.labels import BODY, LabelSchema

MATERIALS = ("stone", "marble", "bronze", "terracotta")
# bumped when the procedural statue changes, so cached renders and the default segmenter
# trained on them are made anew (segment/default.py); recorded in gt/scene.json
STATUE_VERSION = 2


@dataclass
class Mesh:
    """Triangle soup pieces: vertices (N,3), vertex normals (N,3), triangles (M,3), labels (M,)."""
    vertices: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    labels: np.ndarray

    @staticmethod
    def concat(meshes: list["Mesh"]) -> "Mesh":
        offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(np.concatenate([m.vertices for m in meshes]),
                    np.concatenate([m.normals for m in meshes]),
                    np.concatenate([m.triangles + o for m, o in zip(meshes, offs)]),
                    np.concatenate([m.labels for m in meshes]))


@dataclass
class StatueParams:
    """Everything random about one statue (recorded in gt/scene.json)."""
    height: float
    plinth: tuple[float, float, float]          # width (x), depth (y), height (z)
    hip_width: float
    leg_spread_deg: float                       # abduction of each leg
    stride_deg: float                           # one leg forward, the other back
    arm_raise_deg: tuple[float, float]          # (left, right): 0 hanging, 90 horizontal, 170 up
    arm_forward_deg: tuple[float, float]
    elbow_deg: tuple[float, float]
    head_yaw_deg: float
    head_pitch_deg: float
    girth: float                                # body thickness factor
    material: str
    texture_seed: int
    yaw_deg: float                              # statue facing on its plinth
    extra: dict = field(default_factory=dict)


def random_statue(rng: np.random.Generator) -> StatueParams:
    def pose(lo, hi):
        return float(rng.uniform(lo, hi))
    raised = rng.random(2) < 0.4
    return StatueParams(
        height=pose(1.5, 1.9),
        plinth=(pose(0.7, 1.0), pose(0.6, 0.9), pose(0.3, 0.6)),
        hip_width=pose(0.09, 0.12),
        leg_spread_deg=pose(2, 18),
        stride_deg=pose(-15, 15),
        arm_raise_deg=tuple(float(rng.uniform(100, 165) if r else rng.uniform(8, 40)) for r in raised),
        arm_forward_deg=(pose(-20, 50), pose(-20, 50)),
        elbow_deg=(pose(0, 80), pose(0, 80)),
        head_yaw_deg=pose(-40, 40),
        head_pitch_deg=pose(-15, 15),
        girth=pose(0.85, 1.2),
        material=str(rng.choice(MATERIALS)),
        texture_seed=int(rng.integers(2**31)),
        yaw_deg=pose(-180, 180),
    )


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _from_o3d(m: o3d.geometry.TriangleMesh, label: int) -> Mesh:
    m.compute_vertex_normals()
    tri = np.asarray(m.triangles)
    return Mesh(np.asarray(m.vertices).copy(), np.asarray(m.vertex_normals).copy(), tri.copy(),
                np.full(len(tri), label, np.uint8))


def ellipsoid(center, radii, R=np.eye(3), label=BODY, res=28) -> Mesh:
    m = _from_o3d(o3d.geometry.TriangleMesh.create_sphere(1.0, res), label)
    radii = np.asarray(radii, float)
    m.vertices = (m.vertices * radii) @ R.T + center
    n = (m.normals / radii) @ R.T  # normals of a scaled sphere transform by the inverse scale
    m.normals = n / np.linalg.norm(n, axis=1, keepdims=True)
    return m


def capsule(p0, p1, r0, r1=None, label=BODY, res=24) -> Mesh:
    """A tapered limb from p0 to p1: a cylinder capped with two spheres."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    r1 = r0 if r1 is None else r1
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    cyl = o3d.geometry.TriangleMesh.create_cylinder(1.0, 1.0, res, 4)
    v = np.asarray(cyl.vertices)
    s = v[:, 2] + 0.5  # 0 at p0, 1 at p1
    v[:, :2] *= (r0 + (r1 - r0) * s)[:, None]
    v[:, 2] = s * length
    z = axis / length
    x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], 1)
    cyl.vertices = o3d.utility.Vector3dVector(v @ R.T + p0)
    return Mesh.concat([_from_o3d(cyl, label), ellipsoid(p0, [r0] * 3, label=label, res=res),
                        ellipsoid(p1, [r1] * 3, label=label, res=res)])


def box(center, size, label=BODY) -> Mesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(center, float) - np.asarray(size, float) / 2)
    # per-face vertices so the normals are flat
    tri = np.asarray(m.triangles)
    verts = np.asarray(m.vertices)[tri.reshape(-1)]
    fn = np.cross(verts[1::3] - verts[0::3], verts[2::3] - verts[0::3])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    return Mesh(verts, np.repeat(fn, 3, 0), np.arange(len(verts)).reshape(-1, 3),
                np.full(len(tri), label, np.uint8))


def head(center, R, scale: float, face: int, rng: np.random.Generator) -> list[Mesh]:
    """A head whose front and back differ as on a carved statue: brow, eyes, nose, lips and
    chin on the face; ears; a cap of curls over the back and top (body). Without these the
    head is an ellipsoid that looks the same from behind, and a segmenter trained on it calls
    the back of the head "face", which leaves the 3D stage no way to tell the statue's front.
    Head frame: +y is where the face looks, +z up; ``scale`` 1 is a 1.7 m statue."""
    def piece(offset, radii, label=BODY, res=12):
        return ellipsoid(center + R @ (np.asarray(offset) * scale), np.asarray(radii) * scale, R, label, res)

    hair_c, hair_r = np.array([0, -0.018, 0.014]), np.array([0.076, 0.08, 0.094])
    skull = ellipsoid(center, np.array([0.072, 0.084, 0.098]) * scale, R, res=40)
    local = (skull.vertices - center) @ R
    front = local[skull.triangles].mean(1)
    front_n = front / np.linalg.norm(front, axis=1, keepdims=True)
    skull.labels[(front_n[:, 1] > 0.45) & (front_n[:, 2] < 0.75)] = face
    parts = [skull,
             piece([0, 0.086, -0.008], [0.012, 0.022, 0.028], face, 16),        # nose
             piece([0, 0.068, 0.026], [0.048, 0.014, 0.011], face),             # brow
             piece([-0.026, 0.071, 0.012], [0.011, 0.008, 0.008], face),        # eyes
             piece([0.026, 0.071, 0.012], [0.011, 0.008, 0.008], face),
             piece([0, 0.077, -0.046], [0.021, 0.009, 0.008], face),            # lips
             piece([0, 0.066, -0.076], [0.028, 0.022, 0.02], face),             # chin
             piece([-0.072, -0.004, 0.0], [0.011, 0.02, 0.03]),                 # ears
             piece([0.072, -0.004, 0.0], [0.011, 0.02, 0.03]),
             piece(hair_c, hair_r, res=32)]                                    # hair
    # curls: small bumps on the hair cap, behind the ears and above the brow
    a = rng.uniform(0, 2 * np.pi, 48)
    el = rng.uniform(-0.35, 1.25, 48)
    d = np.stack([np.cos(el) * np.sin(a), np.cos(el) * np.cos(a), np.sin(el)], 1)
    d = d[(d[:, 1] < 0.25) | (d[:, 2] > 0.55)]
    parts += [piece(hair_c + u * hair_r, [0.013] * 3, res=6) for u in d]
    return parts


def build_statue(p: StatueParams, schema: LabelSchema) -> Mesh:
    """Mesh of the statue and its plinth in world coordinates; plinth base at z = 0."""
    ids = {n: schema[n].id for n in ("face", "left_hand", "right_hand", "left_leg", "right_leg")}
    H, g = p.height, p.girth
    pw, pd, ph = p.plinth
    # the plinth has its own label when the schema has one (outside the statue mask)
    plinth = schema.by_name["plinth"].id if "plinth" in schema.by_name else BODY
    parts = [box([0, 0, ph / 2], [pw, pd, ph], plinth)]
    leg_len, hip_z = 0.47 * H, ph + 0.49 * H
    # legs: thigh + shin from hip to ankle, plus a foot, all labelled as the leg
    for side, sx in (("left", -1.0), ("right", 1.0)):
        hip = np.array([sx * p.hip_width, 0.0, hip_z])
        fwd = p.stride_deg * (1 if side == "left" else -1)
        d = _rot("y", -sx * p.leg_spread_deg) @ _rot("x", fwd) @ np.array([0, 0, -1.0])
        ankle = hip + d * leg_len
        ankle[2] = max(ankle[2], ph + 0.04)
        knee = (hip + ankle) / 2 + np.array([0, 0.02, 0])
        lab = ids[f"{side}_leg"]
        parts += [capsule(hip, knee, 0.085 * g * H / 1.7, 0.062 * g * H / 1.7, lab),
                  capsule(knee, ankle, 0.062 * g * H / 1.7, 0.045 * H / 1.7, lab),
                  ellipsoid(ankle + [0, 0.06, -0.02], [0.045, 0.11, 0.035], label=lab)]
    # torso, neck, head
    torso_c = np.array([0, 0, hip_z + 0.16 * H])
    parts.append(ellipsoid(torso_c, [0.2 * g * H / 1.7, 0.13 * g * H / 1.7, 0.2 * H]))
    parts.append(ellipsoid([0, 0, hip_z + 0.02], [0.18 * g * H / 1.7, 0.12 * g * H / 1.7, 0.09 * H]))
    shoulder_z = hip_z + 0.3 * H
    neck_top = np.array([0, 0, shoulder_z + 0.08 * H])
    parts.append(capsule([0, 0, shoulder_z - 0.02], neck_top, 0.04 * H / 1.7 * g))
    Rh = _rot("z", p.head_yaw_deg) @ _rot("x", p.head_pitch_deg)
    head_c = neck_top + Rh @ np.array([0, 0.01, 0.06 * H])
    parts += head(head_c, Rh, H / 1.7, ids["face"], np.random.default_rng(p.texture_seed))
    # arms: upper arm and forearm are body, the hand at the wrist is labelled
    for k, (side, sx) in enumerate((("left", -1.0), ("right", 1.0))):
        shoulder = np.array([sx * 0.23 * g * H / 1.7, 0, shoulder_z])
        Ra = _rot("x", p.arm_forward_deg[k]) @ _rot("y", -sx * p.arm_raise_deg[k])
        upper = Ra @ np.array([0, 0, -0.3 * H / 1.7])
        elbow = shoulder + upper
        Rf = Ra @ _rot("x", p.elbow_deg[k])
        wrist = elbow + Rf @ np.array([0, 0, -0.27 * H / 1.7])
        hand_dir = (wrist - elbow) / np.linalg.norm(wrist - elbow)
        parts += [capsule(shoulder, elbow, 0.052 * g * H / 1.7, 0.044 * g * H / 1.7),
                  capsule(elbow, wrist, 0.042 * g * H / 1.7, 0.032 * H / 1.7),
                  ellipsoid(wrist + hand_dir * 0.06 * H / 1.7, np.array([0.038, 0.055, 0.085]) * H / 1.7,
                            Rf, ids[f"{side}_hand"])]
    mesh = Mesh.concat(parts)
    Rz = _rot("z", p.yaw_deg)
    mesh.vertices = mesh.vertices @ Rz.T
    mesh.normals = mesh.normals @ Rz.T
    return mesh


def room(rng: np.random.Generator, half: float = 8.0, height: float = 5.0) -> tuple[Mesh, np.ndarray]:
    """An inward-facing room: floor at z = 0 and four walls. Returns the mesh and a
    per-triangle surface kind (0 floor, 1 wall, 2 ceiling)."""
    half = half * float(rng.uniform(0.8, 1.2))
    b = box([0, 0, height / 2], [2 * half, 2 * half, height])
    b.normals = -b.normals  # seen from inside
    b.triangles = b.triangles[:, ::-1].copy()
    n = b.normals[b.triangles[:, 0]]
    kind = np.where(n[:, 2] > 0.5, 0, np.where(n[:, 2] < -0.5, 2, 1)).astype(np.uint8)
    return b, kind
