"""Viewer data (no browser): decimation, quantisation, frustums, statue frame, data.js, errors."""
from __future__ import annotations

import base64
import json
import shutil

import numpy as np
import pytest

from heritage3d.core.colmap_io import pinhole_view
from heritage3d.core.errors import InputError
from heritage3d.viewer import data


def read_data_js(path):
    """(meta, {name: bytes}) of a viewer's data.js."""
    text = path.read_text()
    assert text.startswith("window.H3D = ") and text.rstrip().endswith(";")
    obj = json.loads(text[len("window.H3D = "):].rstrip().rstrip(";"))
    return obj["meta"], {k: base64.b64decode(v) for k, v in obj["buffers"].items()}


def test_decimate_budget_and_small_parts():
    part = np.r_[np.zeros(100_000, int), np.ones(50, int), np.full(5_000, 2)]
    keep = data.decimate(part, 10_000, min_per_part=200)
    assert np.all(np.diff(keep) > 0)
    counts = np.bincount(part[keep], minlength=3)
    assert counts[1] == 50                      # a part smaller than the minimum keeps all its points
    assert counts[2] >= 200
    assert 10_000 <= len(keep) <= 10_000 + 250
    assert len(data.decimate(part, 10**6)) == len(part)  # under budget: everything


def test_quantize_error_within_half_step():
    xyz = np.random.default_rng(1).uniform([-1, 2, 0], [1, 2.5, 1.8], (20_000, 3))
    q, lo, step = data.quantize(xyz)
    assert q.dtype == np.uint16
    err = np.abs(lo + q * step - xyz)
    assert np.all(err <= step / 2 + 1e-12)
    assert np.all(step <= (xyz.max(0) - xyz.min(0)) / 65535 * 1.0001)  # the full 16 bits are used


def _look_at(center, target, up=(0, 0, 1), f=300.0, w=320, h=240, name="c"):
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)                     # image y points down
    R = np.stack([x, y, z])
    return pinhole_view(name, f, f, w / 2, h / 2, R, -R @ center, w, h)


def test_frustums_corners_project_to_image_corners():
    c = np.array([3.0, 0.5, 1.2])
    v = _look_at(c, [0, 0, 1])
    fr = data.frustums({"a": v}, np.array([0.0, 0.0, 1.0]), 0.1)
    assert fr.shape == (1, 5, 3)
    np.testing.assert_allclose(fr[0, 0], c, atol=1e-6)
    dist = np.linalg.norm(c - [0, 0, 1])
    for k, (u, w) in enumerate([(0, 0), (320, 0), (320, 240), (0, 240)], 1):
        pc = v.R @ fr[0, k] + v.t
        assert pc[2] == pytest.approx(0.1 * dist, rel=1e-5)  # at 10 % of the distance to the statue
        uv = (v.K @ pc)[:2] / pc[2]
        np.testing.assert_allclose(uv, [u, w], atol=1e-3)


def test_statue_frame_from_cameras_and_file(tmp_path):
    views = {f"v{i}": _look_at(np.array([3 * np.cos(a), 3 * np.sin(a), 1.5]), [0, 0, 1], name=f"v{i}")
             for i, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))}
    fr = data.statue_frame(tmp_path / "frame.json", views, np.array([0.0, 0.0, 1.0]))
    assert fr["source"] == "cameras"
    np.testing.assert_allclose(fr["up"], [0, 0, 1], atol=0.1)     # cameras look slightly down
    assert abs(np.dot(fr["up"], fr["front"])) < 1e-9
    np.testing.assert_allclose(fr["front"], np.array([1.0, 0, 0]), atol=0.1)  # towards the first camera
    np.testing.assert_allclose(np.cross(fr["up"], fr["front"]), fr["right"], atol=1e-9)

    (tmp_path / "frame.json").write_text(json.dumps({"up": [0, 2, 0], "front": [0, 0.1, -1],
                                                     "right": [1, 0, 0], "origin": [1, 2, 3]}))
    fr = data.statue_frame(tmp_path / "frame.json", views, np.zeros(3))
    np.testing.assert_allclose(fr["up"], [0, 1, 0])
    np.testing.assert_allclose(fr["front"], [0, 0, -1])           # made orthogonal to up
    assert fr["origin"] == [1, 2, 3]
    # the anatomy stage writes front null when no face was found: up and origin still count
    (tmp_path / "frame.json").write_text(json.dumps({"up": [0, 0, 1], "front": None, "right": None,
                                                     "origin": [0, 0, 1]}))
    fr = data.statue_frame(tmp_path / "frame.json", views, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(fr["front"], [1.0, 0, 0], atol=0.1)  # towards the first camera
    assert fr["source"] == str(tmp_path / "frame.json")
    (tmp_path / "frame.json").write_text('{"up": [0, 1]}')
    with pytest.raises(InputError, match="frame.json"):
        data.statue_frame(tmp_path / "frame.json", views, np.zeros(3))


def test_viewer_data_matches_model(model_ws, tmp_path):
    from heritage3d.index import read_model
    from heritage3d.viewer import main

    index = main({"points": 3000}, model_ws, out=tmp_path / "v", report=False)
    assert index == tmp_path / "v" / "index.html" and index.exists()
    for f in ("viewer.js", "viewer.css", "three/three.min.js", "three/OrbitControls.js",
              "three/GLTFLoader.js", "three/LICENSE"):
        assert (tmp_path / "v" / f).exists(), f
    meta, buf = read_data_js(tmp_path / "v" / "data.js")
    model = read_model(model_ws / "model")
    n_total = len(model.points["x"])
    P = meta["points"]
    assert P["total"] == n_total and 3000 <= P["count"] <= 3000 + 200 * len(model.parts)
    q = np.frombuffer(buf["pos"], np.uint16).reshape(-1, 3)
    xyz = np.asarray(P["lo"]) + q * np.asarray(P["step"])
    assert len(q) == P["count"] and len(buf["rgb"]) == 3 * P["count"] and len(buf["conf"]) == P["count"]
    # every decoded point is a model point (to the quantisation step) of the part its range says
    from scipy.spatial import cKDTree
    pts = model.points
    mxyz = np.stack([pts["x"], pts["y"], pts["z"]], 1)
    d, i = cKDTree(mxyz).query(xyz)
    assert d.max() <= np.linalg.norm(P["step"])
    covered = 0
    for pid, (start, count) in P["ranges"].items():
        assert np.all(pts["scalar_part"][i[start:start + count]] == int(pid))
        covered += count
        if count > 100:  # random order within a part: its first half spans (nearly) its whole box
            seg = xyz[start:start + count]
            half = seg[: count // 2]
            assert np.all(half.max(0) - half.min(0) >= 0.8 * (seg.max(0) - seg.min(0)))
    assert covered == P["count"]
    conf = np.frombuffer(buf["conf"], np.uint8) / 255
    assert np.abs(conf - pts["scalar_confidence"][i]).max() <= 0.5 / 255 + 1e-6
    assert {r["name"] for r in meta["parts"]} == set(model.parts["name"])
    # meshes: one per mesh file, decoded sizes as announced
    assert len(meta["meshes"]) == len(list((model_ws / "model" / "meshes").glob("*.ply"))) > 0
    import trimesh
    names = {r["part_id"]: r["name"] for r in meta["parts"]}
    for k, m in enumerate(meta["meshes"]):
        ref = trimesh.load(model_ws / "model" / "meshes" / f"{names[m['part_id']]}.ply", process=False)
        v = np.asarray(m["lo"]) + np.frombuffer(buf[f"mesh_{k}_v"], np.uint16).reshape(-1, 3) * np.asarray(m["step"])
        f = np.frombuffer(buf[f"mesh_{k}_f"], np.uint32 if m["index"] == "uint32" else np.uint16).reshape(-1, 3)
        assert v.shape == (m["vertices"], 3) == ref.vertices.shape and f.shape == (m["faces"], 3)
        assert np.abs(v - ref.vertices).max() <= np.max(m["step"]) / 2 + 1e-6
        np.testing.assert_array_equal(f, ref.faces)
    assert len(meta["cameras"]) == 12 and len(buf["cameras"]) == 12 * 5 * 3 * 4
    assert all((tmp_path / "v" / c["photo"]).exists() for c in meta["cameras"])
    has_frame = (model_ws / "model" / "frame.json").exists()  # the anatomy stage writes it
    assert meta["frame"]["source"] == (str(model_ws / "model" / "frame.json") if has_frame else "cameras")
    assert meta["textured"] is False


def test_errors(model_ws, tmp_path):
    from heritage3d.viewer import main

    with pytest.raises(InputError, match="no indexed model"):
        main(None, tmp_path)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="exists and is not empty"):
        main(None, model_ws, out=tmp_path / "busy")
    with pytest.raises(InputError, match="not a heritage3d viewer"):
        main(None, model_ws, out=tmp_path / "busy", overwrite=True)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "keep me"
    for bad in (model_ws, model_ws / "model", model_ws.parent):
        with pytest.raises(InputError, match="choose another --out"):
            main(None, model_ws, out=bad, overwrite=True)
    with pytest.raises(InputError, match=r"unknown option\(s\) colour"):
        main({"colour": "red"}, model_ws, out=tmp_path / "x")
    with pytest.raises(InputError, match="view: points must be >= 1, got 0"):
        main({"points": 0}, model_ws, out=tmp_path / "x")
    assert (model_ws / "model" / "manifest.json").exists()


def test_cli_one_line_errors(model_ws, tmp_path):
    from click.testing import CliRunner

    from heritage3d.cli import main as cli

    r = CliRunner().invoke(cli, ["view", "-w", str(tmp_path)])
    assert r.exit_code == 2 and r.output.strip().count("\n") == 0
    assert r.output.startswith("error: ") and "no indexed model" in r.output
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "f").write_text("x")
    r = CliRunner().invoke(cli, ["view", "-w", str(model_ws), "--out", str(tmp_path / "busy")])
    assert r.exit_code == 2 and r.output.strip().count("\n") == 0 and "--overwrite" in r.output
    r = CliRunner().invoke(cli, ["view", "-w", str(model_ws), "--out", str(tmp_path / "v"), "--host", "0.0.0.0"])
    assert r.exit_code == 2 and r.output == "error: --port/--host: only with --serve\n"
    r = CliRunner().invoke(cli, ["view", "-w", str(model_ws), "--out", str(tmp_path / "v"), "--points", "500"])
    assert r.exit_code == 0, r.output
    assert f"wrote {tmp_path / 'v' / 'index.html'}" in r.output
    r = CliRunner().invoke(cli, ["view", "-w", str(model_ws), "--out", str(tmp_path / "v"), "--overwrite"])
    assert r.exit_code == 0, r.output


def test_textured_glb_and_frame_are_used(model_ws, tmp_path):
    import trimesh

    from heritage3d.viewer import main

    ws = tmp_path / "ws"
    shutil.copytree(model_ws / "model", ws / "model")
    shutil.copytree(model_ws / "dense" / "sparse", ws / "dense" / "sparse")
    (ws / "exports").mkdir()
    trimesh.creation.box().export(ws / "exports" / "textured.glb")
    (ws / "model" / "frame.json").write_text(json.dumps({"up": [0, 0, 1], "front": [0, 1, 0], "origin": [0, 0, 0]}))
    main(None, ws, report=False)
    meta, buf = read_data_js(ws / "viewer" / "data.js")
    assert meta["textured"] is True and buf["glb"] == (ws / "exports" / "textured.glb").read_bytes()
    assert meta["frame"]["source"].endswith("frame.json") and meta["frame"]["up"] == [0, 0, 1]
    assert all(c["photo"] is None for c in meta["cameras"])   # no dense/images in this workspace


def test_rerun_keeps_refuses_or_rebuilds(model_ws, tmp_path):
    """view.json in the viewer folder records the options and the model: the same
    rerun keeps the viewer, another option is refused naming it, --overwrite rebuilds."""
    from heritage3d.core.errors import ChangedOptions
    from heritage3d.viewer import main

    out = tmp_path / "v"
    main({"points": 2000}, model_ws, out=out, report=False)
    stamp, count = (out / "data.js").stat().st_mtime_ns, read_data_js(out / "data.js")[0]["points"]["count"]
    assert json.loads((out / "view.json").read_text())["config"]["points"] == 2000
    main({"points": 2000, "photo_size": 480}, model_ws, out=out, report=False)  # the default given: the same
    assert (out / "data.js").stat().st_mtime_ns == stamp
    with pytest.raises(ChangedOptions, match=r"points \(2000 -> 3000\).*--overwrite"):
        main({"points": 3000}, model_ws, out=out, report=False)
    assert (out / "data.js").stat().st_mtime_ns == stamp
    main({"points": 3000}, model_ws, out=out, overwrite=True, report=False)
    assert read_data_js(out / "data.js")[0]["points"]["count"] > count  # rebuilt with the new budget
    assert json.loads((out / "view.json").read_text())["config"]["points"] == 3000
