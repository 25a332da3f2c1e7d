"""Bad photo sets, one row each (issue 30): two statues in every photo, and photos with no
statue at all (an empty room). Rendered by synth with its statue replaced (two statues side
by side; the statue shrunk to a speck under the floor), made fusion-ready from the exact
cameras and depth (``workspace_from_gt``), and run through the commands as a user would.
docs/reliability.md lists what each gives."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from heritage3d.testing.sfm import FAST_CLI

HALF_GAP = 0.9  # m: each statue this far from the scene centre, plinths well apart
ONE_STATUE_SPAN = 2.0  # m: wider than any procedural statue with its plinth and arms; two span over 2.5


def _render(out: Path, kind: str, views: int) -> Path:
    """The shared small scene's setting (320x240, seed 3) with ``kind``: "two" statues side
    by side, or "none" (photos of the empty room)."""
    from heritage3d import synth
    from heritage3d.synth.render import Scene
    from heritage3d.synth.statue import Mesh, build_statue, random_statue

    real = synth.make_scene

    def scene(rng, schema, *a, **k):
        one, record = real(rng, schema, *a, **k)
        s = one.statue
        if kind == "two":
            other = build_statue(random_statue(np.random.default_rng(99)), schema)
            s.vertices, other.vertices = s.vertices - [HALF_GAP, 0, 0], other.vertices + [HALF_GAP, 0, 0]
            statue = Mesh.concat([s, other])
            record["top"] = max(record["top"], float(other.vertices[:, 2].max()))
        else:
            statue = Mesh(s.vertices * 1e-3 - [0, 0, 1.0], s.normals, s.triangles, s.labels)
        return Scene(statue, one.material, one.room, one.room_kind, one.lighting, 7, one.room_palette,
                     plinth_id=one.plinth_id), record

    with pytest.MonkeyPatch.context() as m:
        m.setattr(synth, "make_scene", scene)
        return synth.main(synth.SynthConfig(views=views, width=320, height=240, seed=3, surface_points=5_000), out)


@pytest.fixture(scope="module")
def two_statues(tmp_path_factory) -> tuple[Path, Path]:
    """(the rendered set, its GT workspace)."""
    from heritage3d.testing.workspace import workspace_from_gt

    root = tmp_path_factory.mktemp("two_statues")
    scene = _render(root / "scene", "two", 12)
    return scene, workspace_from_gt(scene, root / "ws")


@pytest.fixture(scope="module")
def empty_room(tmp_path_factory) -> tuple[Path, Path]:
    from heritage3d.testing.workspace import workspace_from_gt

    root = tmp_path_factory.mktemp("empty_room")
    scene = _render(root / "scene", "none", 12)
    return scene, workspace_from_gt(scene, root / "ws")


def _errors(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("error: ")]


def test_the_two_statue_set_shows_both_statues(two_statues):
    """The fixture is what the row says: the views see two statues, one each side of x = 0."""
    from heritage3d.core.io import read_ply

    x = read_ply(two_statues[0] / "gt" / "points.ply")["x"]
    assert (x < -0.3).mean() > 0.3 and (x > 0.3).mean() > 0.3 and x.max() - x.min() > 2.5


def test_fuse_of_two_statues_indexes_one_and_reports_the_other(two_statues, tmp_path, killer):
    """The largest statue indexed alone with a warning that another was seen, and both in
    the model manifest's ``statues`` (the first kept)."""
    import shutil

    from heritage3d.core.io import read_json

    scene, gt_ws = two_statues
    ws = tmp_path / "ws"
    shutil.copytree(gt_ws, ws)
    r = killer.run(["fuse", "-w", ws, "--annotations", scene / "gt" / "annotations.json", "--no-views",
                    "--no-meshes"])
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    warnings = [line for line in r.stderr.splitlines() if "WARNING" in line and "statue" in line]
    assert warnings, "two statues indexed without a word"
    parts = pd.read_csv(ws / "model" / "parts.csv")
    body = parts[parts["name"] == "body"].iloc[0]
    assert body["aabb_x"] < ONE_STATUE_SPAN, f"the body spans both statues ({body['aabb_x']:.2f} m)"
    statues = read_json(ws / "model" / "manifest.json")["statues"]
    assert [s["kept"] for s in statues] == [True, False], statues


def test_photos_of_an_empty_room_give_no_figure_and_fuse_refuses_them(empty_room, tmp_path, killer):
    """A set with no statue: the prior finds no figure (a warning, no probabilities) and
    fusing its folder is one line; no model is written."""
    scene, ws = empty_room
    prior = tmp_path / "prior"
    r = killer.run(["prior", scene / "images", "--out", prior, "--threads", "1"])
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "no human figure or face in any of the 12 photos" in r.stderr
    assert json.loads((prior / "segments.json").read_text())["found"] == 0
    r = killer.run(["fuse", "-w", ws, "--segments", prior])
    errors = _errors(r.stderr)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(errors) == 1 and "no .npz probability files" in errors[0], errors
    assert not (ws / "model").exists()


# ---- photos of two statues in one folder (slow: a reconstruct of 48 photos) ------------------

RECONSTRUCT = ["--features", "sift", *FAST_CLI]


@pytest.fixture(scope="module")
def mixed_folder(tmp_path_factory, killer):
    """24 photos of each of two statues (the ring scene SfM needs, seeds 1 and 2) in one
    folder, ``a_*`` and ``b_*``, reconstructed: (the folder, the workspace, the command's result)."""
    import shutil

    from heritage3d.synth import SynthConfig, main

    root = tmp_path_factory.mktemp("mixed")
    photos = root / "photos"
    photos.mkdir()
    for prefix, seed in (("a", 1), ("b", 2)):
        scene = main(SynthConfig(views=24, width=560, height=420, seed=seed, surface_points=2_000), root / prefix)
        for p in sorted((scene / "images").iterdir()):
            shutil.copy(p, photos / f"{prefix}_{p.name}")
    ws = root / "ws"
    return photos, ws, killer.run(["reconstruct", photos, "-w", ws, *RECONSTRUCT], timeout=1800)


def _registered(ws: Path) -> list[str]:
    from heritage3d.core.colmap_io import read_views
    from heritage3d.core.workspace import Workspace

    return sorted(read_views(Workspace(ws).sparse))


@pytest.mark.slow
def test_a_folder_of_two_statues_reconstructs_one_and_reports_the_other(mixed_folder):
    """One statue's photos are reconstructed; each photo of the other is reported
    unregistered as "a separate group"."""
    photos, ws, r = mixed_folder
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    names = _registered(ws)
    kept = {n[0] for n in names}
    assert len(kept) == 1, f"photos of both statues in one model: {names}"
    other = sorted(p.name for p in photos.iterdir() if p.name[0] not in kept)
    unreported = [n for n in other if f"{n} did not register" not in r.stderr]
    assert not unreported and "(a separate group)" in r.stderr, unreported


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "issue 30: the other statue's photos cost the kept one many of its own: 18 and 13 of its 24 photos "
    "registered in two runs (alone: 23-24), the rest 'pose ... rejected: no pair with 30+ inliers to a "
    "registered view'"))
def test_a_folder_of_two_statues_registers_the_kept_statue_as_its_own_folder_does(mixed_folder):
    """The other statue's photos cost the kept one none of its own: alone, SfM registers
    at least 23 of its 24 photos (tests/reconstruct)."""
    _, ws, r = mixed_folder
    assert r.returncode == 0, r.stderr[-2000:]
    names = _registered(ws)
    assert len(names) >= 23, f"{len(names)} of the kept statue's 24 photos registered"
