"""Benchmark of ``heritage3d reconstruct`` against ground truth, beside pycolmap's defaults.

For each dataset: registered views, median relative rotation error over all view
pairs against the ground-truth cameras (no alignment needed), per-stage times and
peak memory of our pipeline (run in a child process), and the same SfM figures for
a plain pycolmap default run (extract_features, match_exhaustive,
incremental_mapping with default options) on the same images in this process.
On the synthetic scene also the depth accuracy of the filtered depth maps: the
reconstruction is aligned to the ground truth with a Sim3 from camera centres,
each kept depth is mapped into the ground-truth camera and compared with the GT
z-depth; "statue pixels" are those whose ray hits the statue (GT label != 255).

Datasets: ``synth`` (procedural statue, 36 views), ``temple``/``dino`` (Middlebury sparse
rings), ``herzjesu`` (Strecha), ``buddha`` (AliceVision subset, estimated cameras) and
``sakharov`` (32 outdoor photos of a bronze monument, the course's Metashape cameras as a
check, not ground truth), ``kermit`` and ``et`` (Bundler's
plush-figure examples, 640x480; kermit with Bundler's own reconstruction as the reference
cameras, et with none: registered views only), ``wide``: the sparse wide-baseline case, 7 portrait 1080x1920 views of the scanned Lucy
statue rendered with outdoor-like randomised surroundings and lighting, 30-60 deg apart over
about 250 deg of azimuth (synth's ring cameras turned to fixed azimuths); ``wide-real``: the
same views as a phone would give them (:func:`realistic_copy`: lens distortion k = -0.06,
exposure and tone changes, noise, JPEG 82, no EXIF, so the focal length is unknown).

``--sfm-methods sift,aliked,...`` also runs the SfM stage alone with each ``--features``
value and prints registered views, median relative rotation error and time per method.

Usage: python benchmarks/reconstruct.py [--datasets synth,temple,dino,herzjesu,buddha,sakharov,kermit,et,wide,wide-real]
       [--views 36] [--size 800x600] [--work DIR] [--sfm-methods M,...] [--sfm-only] [--markdown]
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from heritage3d.core.colmap_io import read_array, read_views
from heritage3d.core.geometry import camera_rays, relative_rotation_errors
from heritage3d.core.io import read_json
from heritage3d.core.workspace import Workspace
from heritage3d.reconstruct import STAGES as STEPS  # the finished steps in WS/report/stages.json
from heritage3d.synth import SynthConfig, gt_depth_path, gt_labels_path, main as synth

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
try:  # the shared --markdown helper, where this checkout has it
    import _markdown
except ImportError:
    _markdown = None


# --- ground-truth cameras -------------------------------------------------------------
def middlebury_rotations(par: Path) -> dict[str, np.ndarray]:
    """``name k11..k33 r11..r33 t1 t2 t3`` per line (first line: count); R world-to-camera."""
    out = {}
    for line in par.read_text().split("\n")[1:]:
        f = line.split()
        if len(f) == 22:
            out[f[0]] = np.array(f[10:19], float).reshape(3, 3)
    return out


def strecha_rotations(folder: Path) -> dict[str, np.ndarray]:
    """``<name>.camera``: K (3 lines), distortion, R camera-to-world (3 lines), C, W H."""
    out = {}
    for p in sorted(folder.glob("*.camera")):
        rows = [list(map(float, ln.split())) for ln in p.read_text().split("\n") if ln.strip()]
        out[p.name[: -len(".camera")]] = np.array(rows[4:7]).T
    return out


def projection_rotations(folder: Path) -> dict[str, np.ndarray]:
    """``<stem>_P.txt`` 3x4 projection matrices (AliceVision): R of K[R|t] by RQ decomposition."""
    out = {}
    for p in sorted(folder.glob("*_P.txt")):
        P = np.loadtxt(p).reshape(3, 4)
        K, R = cv2.RQDecomp3x3(P[:, :3])[1:3]  # (euler angles, upper-triangular K, rotation, ...)
        D = np.diag(np.sign(np.diag(K)))  # positive focal lengths
        R = D @ R
        if np.linalg.det(R) < 0:
            R = -R
        name = p.name[: -len("_P.txt")] + "._c.png"
        out[name] = R
    return out


def bundler_rotations(bundle: Path, names: list[str]) -> dict[str, np.ndarray]:
    """Bundler v0.3 ``bundle.out`` (per camera ``f k1 k2``, R in 3 rows, t; cameras in the
    order of the sorted image names; f = 0: not registered) -> world-to-camera R in
    COLMAP's convention (Bundler's cameras look down -z with y up: R_colmap = diag(1, -1,
    -1) R_bundler)."""
    lines = [ln for ln in bundle.read_text().split("\n") if ln.strip() and not ln.startswith("#")]
    n = int(lines[0].split()[0])
    flip = np.diag([1.0, -1.0, -1.0])
    out = {}
    for i, name in enumerate(names[:n]):
        rows = [list(map(float, ln.split())) for ln in lines[1 + 5 * i:6 + 5 * i]]
        if rows[0][0] > 0:
            out[name] = flip @ np.array(rows[1:4])
    return out


# label -> reference rotations of the stored (not upright) images, for pycolmap's defaults
STORED_FRAME_GT: dict[str, dict[str, np.ndarray]] = {}

WIDE_AZIMUTHS = (0, 40, 85, 130, 170, 210, 250)  # deg: 40-45 deg apart, 250 deg in all


def _wide_views(ring_views):
    """synth's ring_views with the 7 ring cameras turned about the statue's vertical axis
    to WIDE_AZIMUTHS (their elevation, distance, aim and intrinsics stay synth's)."""
    from dataclasses import replace

    def views(rng, conf, top, bottom=0.0):
        out = []
        for i, v in enumerate(ring_views(rng, conf, top, bottom)):
            d = np.radians(WIDE_AZIMUTHS[i] - 360.0 * i / conf.views)
            c, s_ = np.cos(d), np.sin(d)
            Rz = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])  # world turned by +d about z
            out.append(replace(v, R=v.R @ Rz.T))  # camera centre turned by +d, same aim
        return out
    return views


def wide_baseline(work: Path, seed: int) -> tuple[Path, dict[str, np.ndarray]]:
    """The sparse wide-baseline case (module docstring): images folder and GT rotations."""
    import heritage3d.synth as synth_mod
    out = work / "wide"
    lucy = SHARED / "mesh_stanford_lucy_decimated"
    if not (out / "images").exists():
        original = synth_mod.ring_views
        synth_mod.ring_views = _wide_views(original)
        try:
            synth(SynthConfig(views=len(WIDE_AZIMUTHS), width=1080, height=1920, seed=seed, meshes=(str(lucy),),
                              only_meshes=("lucy",), dr_materials=True, dr_lighting=True, dr_backgrounds=True,
                              surface_points=50_000), out)
        finally:
            synth_mod.ring_views = original
    views = read_views(out / "gt" / "sparse")
    az = sorted(float(np.degrees(np.arctan2(v.center[1], v.center[0])) % 360) for v in views.values())
    print("wide-baseline case: azimuths " + ", ".join(f"{a:.0f}" for a in az) + " deg")
    return out / "images", {n: v.R for n, v in views.items()}


# realistic_copy: what a phone adds to a render (the GT cameras stay valid: distortion
# moves pixels about the principal point, exposure and noise only change values)
REAL_K1 = -0.06  # barrel distortion of the normalised radius (SIMPLE_RADIAL's k)
REAL_GAIN = (0.7, 1.35)  # per-photo exposure factor
REAL_GAMMA = (0.85, 1.15)  # per-photo tone curve
REAL_NOISE = 2.0  # grey levels, Gaussian, before JPEG
REAL_JPEG = 82  # quality


def realistic_copy(src: Path, out: Path, gt_sparse: Path, seed: int) -> Path:
    """JPEG copies of the rendered photos in ``src`` with lens distortion (REAL_K1 about
    each GT camera's principal point), exposure changes, sensor noise and JPEG
    compression, and no EXIF (so the focal length is unknown to SfM). Returns ``out``."""
    if out.exists():
        return out
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    views = read_views(gt_sparse)
    for name in sorted(views):
        v = views[name]
        img = cv2.imread(str(src / name), cv2.IMREAD_COLOR)
        h, w = img.shape[:2]
        grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
        # each distorted output pixel samples the render where its undistorted ray lands
        und = cv2.undistortPoints(grid, v.K, np.array([REAL_K1, 0, 0, 0.0]), P=v.K).reshape(h, w, 2)
        img = cv2.remap(img, und[..., 0].astype(np.float32), und[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REFLECT)
        x = (img.astype(np.float64) / 255) ** rng.uniform(*REAL_GAMMA) * rng.uniform(*REAL_GAIN)
        x = 255 * x + rng.normal(0, REAL_NOISE, x.shape)
        cv2.imwrite(str(tmp / (Path(name).stem + ".jpg")), np.clip(x, 0, 255).astype(np.uint8),
                    [cv2.IMWRITE_JPEG_QUALITY, REAL_JPEG])
    tmp.rename(out)
    return out


# --- SfM figures ----------------------------------------------------------------------
def rotations(rec: pycolmap.Reconstruction | None) -> dict[str, np.ndarray]:
    if rec is None:
        return {}
    return {img.name: img.cam_from_world().rotation.matrix() for img in rec.images.values() if img.has_pose}


def sfm_figures(rec, gt: dict[str, np.ndarray]) -> dict:
    est = rotations(rec)
    err = relative_rotation_errors(est, gt)
    return {"registered": len(est), "rot_err_deg": float(np.median(err)) if len(err) else float("nan"),
            "reproj_px": rec.compute_mean_reprojection_error() if rec else float("nan"),
            "points": rec.num_points3D() if rec else 0}


def pycolmap_default(images: Path, work: Path) -> tuple[pycolmap.Reconstruction | None, float]:
    work.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    db = work / "database.db"
    pycolmap.extract_features(db, images)
    pycolmap.match_exhaustive(db)
    models = pycolmap.incremental_mapping(db, images, work / "sparse")
    rec = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    return rec, time.perf_counter() - t


def sfm_method(images: Path, method: str, out: Path, models: dict) -> tuple[pycolmap.Reconstruction | None, float,
                                                                           dict | str]:
    """The SfM stage alone with ``--features method`` (our defaults otherwise): model, wall
    seconds, and the run's record or the error; ``models`` receives every attempt's model
    (auto: sift, the learned method and the union where they ran)."""
    from heritage3d.core.errors import InputError
    from heritage3d.reconstruct.config import ReconstructConfig
    from heritage3d.reconstruct.sfm.mapper import list_images, run_sfm
    from heritage3d.testing.sfm import mapped_models
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    names, infos = list_images(images)
    t = time.perf_counter()
    try:
        with mapped_models(models):
            record = run_sfm(ReconstructConfig(features=method), images, names, infos, out)
    except InputError as exc:
        return None, time.perf_counter() - t, str(exc)
    return pycolmap.Reconstruction(str(out / "sparse")), time.perf_counter() - t, record


def _reset_peak_rss() -> None:
    # A spawned child's ru_maxrss starts at the parent's RSS when it forked (Linux keeps
    # the high-water mark across exec), so after a large in-process run every child would
    # report the parent's peak; clear_refs 5 resets the mark.
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _child(conf, images, ws, q):
    import logging
    logging.basicConfig(level=logging.WARNING)
    _reset_peak_rss()
    from heritage3d.reconstruct import main
    t = time.perf_counter()
    try:
        main(conf, images, ws, overwrite=True)
        err = None
    except Exception as exc:  # noqa: BLE001 - reported in the table
        err = f"{type(exc).__name__}: {exc}"
    from fuse import peak_memory_mb  # benchmarks/fuse.py: VmHWM, here since _reset_peak_rss
    ru = resource.getrusage(resource.RUSAGE_SELF)
    q.put((time.perf_counter() - t, peak_memory_mb(), ru.ru_utime + ru.ru_stime, err))


def ours(images: Path, ws: Path, conf: dict | None = None) -> tuple[float, float, float, str | None]:
    """Our pipeline in a child process: (wall s, peak RSS MiB, CPU s, error or None). On a
    shared machine the CPU time / cores bounds what the wall time would be on idle cores."""
    q = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=_child, args=(conf or {}, images, ws, q))
    p.start()
    out = q.get()
    p.join()
    return out


# --- depth accuracy -------------------------------------------------------------------
def depth_accuracy(ws: Path, gt_dir: Path, kind: str = "geometric", names: list[str] | None = None) -> dict:
    """Filtered (``kind`` geometric) or raw (photometric) depth maps of ``ws`` against the
    synth ground truth in ``gt_dir``."""
    est = read_views(Workspace(ws).sparse)
    gt = read_views(gt_dir / "sparse")
    common = sorted(set(est) & set(gt))
    sim = pycolmap.estimate_sim3d(np.array([est[n].center for n in common]), np.array([gt[n].center for n in common]))
    M = sim.matrix()
    s = float(np.cbrt(np.linalg.det(M[:, :3])))
    Rs, ts = M[:, :3] / s, M[:, 3]
    rel_all, n_statue, n_good, n_valid = [], 0, 0, 0
    for n in names or common:
        e, g = est[n], gt[n]
        depth = read_array(Workspace(ws).stereo / "depth_maps" / f"{n}.{kind}.bin")
        H, W = depth.shape
        rays = camera_rays(e.K, W, H).reshape(-1, 3)
        # the pixel's ray in the GT camera (centres coincide after alignment)
        dirs = rays @ e.R @ Rs.T @ g.R.T
        gt_depth = np.load(gt_depth_path(gt_dir, n))
        labels = cv2.imread(str(gt_labels_path(gt_dir, n)), cv2.IMREAD_UNCHANGED)
        Hg, Wg = gt_depth.shape

        def lookup(cam):
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = (cam @ g.K.T)[:, :2] / cam[:, 2:3]
            ok = (cam[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < Wg) & (uv[:, 1] >= 0) & (uv[:, 1] < Hg)
            ui = np.clip(np.nan_to_num(uv[:, 0]).astype(int), 0, Wg - 1)
            vi = np.clip(np.nan_to_num(uv[:, 1]).astype(int), 0, Hg - 1)
            return ok, vi, ui

        ok, vi, ui = lookup(dirs)
        statue = ok & (labels[vi, ui] != 255)
        d = depth.reshape(-1)
        valid = d > 0
        world = ((rays[valid] * d[valid, None]) - e.t) @ e.R
        cam = (s * world @ Rs.T + ts) @ g.R.T + g.t
        okp, vp, up = lookup(cam)
        z_gt = gt_depth[vp, up]
        rel = np.full(len(d), np.inf)
        rel[np.nonzero(valid)[0]] = np.where(okp & np.isfinite(z_gt), np.abs(cam[:, 2] - z_gt) / z_gt, np.inf)
        m = statue & valid
        rel_all.append(rel[m])
        n_statue += statue.sum()
        n_valid += m.sum()
        n_good += (rel[statue] < 0.01).sum()
    rel = np.concatenate(rel_all)
    return {"median_rel": float(np.median(rel)), "within_1pct": n_good / max(n_statue, 1),
            "statue_coverage": n_valid / max(n_statue, 1), "sim3_scale": s}


# --- datasets -------------------------------------------------------------------------
def datasets(args, work: Path):
    for name in args.datasets.split(","):
        if name == "synth":
            w, h = map(int, args.size.split("x"))
            out = work / "synth"
            if not (out / "images").exists():
                synth(SynthConfig(views=args.views, width=w, height=h, seed=args.seed), out)
            gt = {n: v.R for n, v in read_views(out / "gt" / "sparse").items()}
            yield f"synthetic {args.views} views {args.size}", out / "images", gt, out / "gt"
        elif name in ("temple", "dino"):
            folder = SHARED / f"middlebury_{name}SparseRing"
            if not folder.exists():
                print(f"{name}: skipped ({folder} absent)")
                continue
            yield f"middlebury {name} sparse ring", folder, middlebury_rotations(next(folder.glob("*_par.txt"))), None
        elif name == "buddha":
            folder = SHARED / "alicevision_buddha_subset" / "buddha"
            if not folder.exists():
                print(f"{name}: skipped ({folder} absent)")
                continue
            yield "alicevision buddha subset (2736x1540, estimated cameras)", folder, projection_rotations(folder), None
        elif name in ("kermit", "et"):
            folder = SHARED / f"bundler_{'ET' if name == 'et' else name}"
            if not folder.exists():
                print(f"{name}: skipped ({folder} absent)")
                continue
            bundle = folder / "results.example" / "bundle.out"
            names = sorted(p.name for p in folder.glob("*.jpg"))
            gt = bundler_rotations(bundle, names) if bundle.exists() else {}
            yield (f"bundler {name} (640x480, {'Bundler' if gt else 'no'} reference cameras)", folder, gt,
                   None)
        elif name == "sakharov":
            folder = SHARED / "photogrammetrycourse_saharov32"
            if not folder.exists():
                print(f"{name}: skipped ({folder} absent)")
                continue
            order = (folder / "ordered_filenames.txt").read_text().split()[1:]
            # Metashape's cameras are of the stored 1092x728 images; ours of the upright
            # photos (EXIF orientation 8): a quarter turn about the optical axis apart
            quarter = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
            raw = bundler_rotations(folder / "cameras.out", order)
            label = "sakharov 32 photos (728x1092, Metashape cameras as a check)"
            STORED_FRAME_GT[label] = raw  # pycolmap's defaults ignore the EXIF orientation
            yield label, folder, {n: quarter @ R for n, R in raw.items()}, None
        elif name == "wide":
            if not (SHARED / "mesh_stanford_lucy_decimated").exists():
                print(f"{name}: skipped (no Lucy scan in {SHARED})")
                continue
            images, gt = wide_baseline(work, args.seed)
            yield "wide-baseline 7 portrait views of the Lucy scan (1080x1920)", images, gt, None
        elif name == "wide-real":
            if not (SHARED / "mesh_stanford_lucy_decimated").exists():
                print(f"{name}: skipped (no Lucy scan in {SHARED})")
                continue
            images, gt = wide_baseline(work, args.seed)
            real = realistic_copy(images, work / "wide_real" / "images", work / "wide" / "gt" / "sparse", args.seed)
            gt = {Path(n).stem + ".jpg": R for n, R in gt.items()}
            yield ("wide-real: the wide-baseline views with lens distortion, exposure changes, noise, JPEG, no EXIF",
                   real, gt, work / "wide" / "gt")
        elif name == "herzjesu":
            folder = SHARED / "strecha_HerzJesu_P8"
            if not folder.exists():
                print(f"{name}: skipped ({folder} absent)")
                continue
            yield "strecha Herz-Jesu P8 (3072x2048)", folder / "images", strecha_rotations(folder / "gt_dense_cameras"), None
        else:
            raise SystemExit(f"unknown dataset {name!r}")


def sfm_vs_defaults(label: str, images: Path, gt: dict, work: Path, key: str) -> list:
    """Our SfM stage (defaults) and then pycolmap's defaults on the same photos, in this
    process: a table row with wall and CPU seconds of each (on a shared machine the CPU
    time is the steadier figure; both runs use all cores)."""
    c = time.process_time()
    rec_o, t_o, record = sfm_method(images, "auto", work / f"sfm_{key}_auto", {})
    c_o = time.process_time() - c
    f_o = sfm_figures(rec_o, gt)
    c = time.process_time()
    rec_d, t_d = pycolmap_default(images, work / f"default_{key}")
    c_d = time.process_time() - c
    f_d = sfm_figures(rec_d, STORED_FRAME_GT.get(label, gt))
    pairs = record["attempts"][0].get("pairs", {}) if isinstance(record, dict) else {}
    n = len(gt) or "?"
    print(f"SfM ours:     registered {f_o['registered']}/{n}, median rel. rotation error {f_o['rot_err_deg']:.4f} deg, "
          f"{t_o:.1f} s wall, {c_o:.1f} s CPU ({pairs.get('mode', '?')} pairs: {pairs.get('pairs', '?')})\n"
          f"SfM defaults: registered {f_d['registered']}/{n}, median rel. rotation error {f_d['rot_err_deg']:.4f} deg, "
          f"{t_d:.1f} s wall, {c_d:.1f} s CPU; ours / defaults: wall {t_o / t_d:.2f}x, CPU {c_o / c_d:.2f}x", flush=True)
    return [label, f"{f_o['registered']}/{n}", f_o["rot_err_deg"], t_o, c_o, f"{f_d['registered']}/{n}",
            f_d["rot_err_deg"], t_d, c_d, c_o / c_d]


def write_sfm_vs_defaults(args, rows: list) -> None:
    """The --sfm-vs-defaults table as a section of its own (the whole-stage section stays)."""
    _markdown.write_section("reconstruct_sfm", [
        "SfM stage alone (default options) against pycolmap's defaults (extract_features, match_exhaustive, "
        "incremental_mapping), one after the other in one process on the same machine; rotation errors against each "
        "set's reference cameras (Sakharov's are Metashape's, a check). On a shared machine the CPU seconds are the "
        "steadier figure.",
        _markdown.md_table(["dataset", "ours: registered", "ours: median rel. rot. err (deg)", "ours: wall s",
                            "ours: CPU s", "defaults: registered", "defaults: median rel. rot. err (deg)",
                            "defaults: wall s", "defaults: CPU s", "CPU ours / defaults"], rows, floatfmt="{:.3f}")],
        title="Reconstruct: SfM against pycolmap's defaults", path=args.markdown, notes=args.markdown_note)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", default="synth,temple,dino,herzjesu")
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None, help="Keep workspaces here (default: a temp folder).")
    ap.add_argument("--sfm-methods", default="", help="Also run the SfM stage alone with each of these --features "
                    "values (comma-separated: sift,aliked,disk,xfeat,auto,union).")
    ap.add_argument("--sfm-only", action="store_true", help="Skip the whole pipeline and pycolmap's defaults.")
    ap.add_argument("--sfm-vs-defaults", action="store_true",
                    help="Only our SfM stage (default options) and pycolmap's defaults, one after the other per set.")
    if _markdown:
        _markdown.add_markdown_arg(ap)
    args = ap.parse_args()
    rows, sfm_rows, sfm_rows_vs = [], [], []
    work = args.work or Path(tempfile.mkdtemp(prefix="h3d_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        for label, images, gt, gt_dir in datasets(args, work):
            key = label.split()[1] if label.startswith(("middlebury", "bundler")) else label.split()[0]
            print(f"\n== {label}: {len(gt)} GT views")
            for method in filter(None, args.sfm_methods.split(",")):
                attempts = {}
                rec_m, secs, record = sfm_method(images, method, work / f"sfm_{key}_{method}", attempts)
                f = sfm_figures(rec_m, gt)
                chosen = record["chosen"] if isinstance(record, dict) else f"failed: {record}"
                each = "; ".join(f"{k} {sfm_figures(r, gt)['registered']} views {sfm_figures(r, gt)['rot_err_deg']:.3f} deg"
                                 for k, r in attempts.items())
                print(f"SfM --features {method:<6}: registered {f['registered']}/{len(gt)}, median rel. rotation "
                      f"error {f['rot_err_deg']:.4f} deg, {secs:.1f} s (kept: {chosen}; attempts before the last "
                      f"views and refinement: {each})", flush=True)
                sfm_rows.append([label, method, f"{f['registered']}/{len(gt)}", f["rot_err_deg"], secs, chosen, each])
                if isinstance(record, dict) and record["last_views"]:
                    last = record["last_views"]
                    chain = last.get("chain", {})
                    print("          last views: relaxed kept " + (", ".join(last.get("kept", [])) or "none")
                          + f" (model moved {last.get('model_shift_deg', 0):.3f} deg); along a pair kept "
                          + (", ".join(f"{n} via {c['via']} ({c['scale_from']}, {c['support']} agree, model moved "
                                       f"{c['model_shift_deg']:.3f} deg)" for n, c in chain.get("kept", {}).items())
                             or "none") + f"; rejected {len(last.get('rejected', {}))}")
            if args.sfm_vs_defaults:
                sfm_rows_vs.append(sfm_vs_defaults(label, images, gt, work, key))
                if _markdown and args.markdown:  # after each set: a long run keeps what it measured
                    write_sfm_vs_defaults(args, sfm_rows_vs)
                continue
            if args.sfm_only:
                continue
            ws = work / f"ws_{key}"
            wall, rss, cpu, err = ours(images, ws)
            ro = {}
            if err:
                print(f"ours: FAILED ({err})")
            else:
                rec = pycolmap.Reconstruction(str(Workspace(ws).sfm))
                ro = rotations(rec)
                f = sfm_figures(rec, gt)
                stages = read_json(Workspace(ws).reconstruct_record)
                rep = read_json(Workspace(ws).sfm_report)
                print(f"ours:     registered {f['registered']}/{len(gt)}, median rel. rotation error "
                      f"{f['rot_err_deg']:.4f} deg, reproj {f['reproj_px']:.3f} px, {f['points']} points; "
                      f"SfM settings used: {stages['sfm']['record']['chosen']} "
                      f"(attempts: {', '.join(str(a['registered']) for a in stages['sfm']['record']['attempts'])} registered)")
                rows.append([label, f"{f['registered']}/{len(gt)}", f["rot_err_deg"],
                             stages["sfm"]["seconds"], wall])
                print("          stage times: " + ", ".join(f"{s} {stages[s]['seconds']:.1f} s" for s in STEPS if s in stages)
                      + f"; total wall {wall:.1f} s, CPU {cpu:.1f} s; peak RSS {rss:.0f} MiB; mean depth coverage "
                      f"{100 * rep['totals']['mean_depth_coverage']:.1f} %")
                if gt_dir is not None:
                    a = depth_accuracy(ws, gt_dir)
                    print(f"          depth vs GT: median |dz|/z {100 * a['median_rel']:.3f} %, statue pixels within 1 %: "
                          f"{100 * a['within_1pct']:.1f} %, statue pixels with a depth {100 * a['statue_coverage']:.1f} %")
            rec_d, t_d = pycolmap_default(images, work / f"default_{key}")
            f = sfm_figures(rec_d, STORED_FRAME_GT.get(label, gt))
            print(f"defaults: registered {f['registered']}/{len(gt)}, median rel. rotation error "
                  f"{f['rot_err_deg']:.4f} deg, reproj {f['reproj_px']:.3f} px, {f['points']} points; SfM {t_d:.1f} s")
            if ro:
                rd = rotations(rec_d)
                common = set(ro) & set(rd)
                e_o = relative_rotation_errors({n: ro[n] for n in common}, gt)
                e_d = relative_rotation_errors({n: rd[n] for n in common}, gt)
                if len(e_o):
                    print(f"on the {len(common)} views both registered: median rel. rotation error ours "
                          f"{np.median(e_o):.4f} deg, defaults {np.median(e_d):.4f} deg")
        if _markdown and args.markdown:
            body = []
            if rows:
                body.append(_markdown.md_table(["dataset", "registered", "median rel. rot. err (deg)", "SfM s",
                                                "total s"], rows, floatfmt="{:.3f}"))
            if sfm_rows:
                body += ["SfM stage alone, per `--features`:",
                         _markdown.md_table(["dataset", "features", "registered", "median rel. rot. err (deg)",
                                             "s", "kept", "attempts (before last views, refinement)"], sfm_rows,
                                            floatfmt="{:.3f}")]
            if body or not sfm_rows_vs:
                _markdown.write_section("reconstruct", body or ["(no dataset ran)"], title="Reconstruct (SfM + dense)",
                                        path=args.markdown, notes=args.markdown_note)
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
