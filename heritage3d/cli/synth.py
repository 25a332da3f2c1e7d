from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from .common import parse_size


@click.command("synth", short_help="Render procedural statue scenes with exact ground truth.")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--mode", type=click.Choice(["scene", "photos", "video"]), default="scene", show_default=True,
              help="scene: one statue, many views; photos: many statues, a few views each (COCO split); "
                   "video: a hand-held orbit with blurred, out-of-frame and redundant frames.")
@click.option("--views", type=int, default=None,
              help="Views of the statue (scene, default 36), per statue (photos, default 4) or frames (video, "
                   "default 300).")
@click.option("--statues", type=int, default=None, help="Statues to render (photos mode, default 20).")
@click.option("--size", default=None, help="Image size WxH (default 800x600 scene, 640x480 photos).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed; same seed, same output.")
@click.option("--handheld", is_flag=True, help="Hand-held jitter on the scene cameras.")
@click.option("--blur-fraction", type=float, default=0.2, show_default=True,
              help="Video mode: share of motion-blurred frames.")
@click.option("--moving-object", is_flag=True, help="Video mode: a visitor walks through the background.")
@click.option("--meshes", "meshes", multiple=True, type=click.Path(path_type=Path),
              help="Folder of scanned meshes (PLY/OBJ) with region files (repeatable), e.g. training/meshes.")
@click.option("--regions", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder of region files, searched after each mesh's own folder "
                   "(default: annotations/meshes).")
@click.option("--scanned-fraction", type=float, default=None,
              help="Photos mode: share of statues that are scans (default 0.5 with --meshes).")
@click.option("--mesh", "only_meshes", multiple=True, metavar="NAME",
              help="Use only this scan (mesh file stem; repeatable). Scene/video mode: the statue to render.")
@click.option("--exclude-mesh", "exclude_meshes", multiple=True, metavar="NAME",
              help="Leave this scan out (repeatable): leave-one-statue-out training.")
@click.option("--backgrounds", "backgrounds", multiple=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder of non-statue photos used as backdrops (repeatable; needs background randomisation).")
@click.option("--dr-materials/--no-dr-materials", default=None,
              help="Randomise materials (marble, limestone, bronzes, terracotta, plaster). Default: on in photos mode.")
@click.option("--dr-lighting/--no-dr-lighting", default=None,
              help="Randomise lighting (sun + sky, overcast, museum spots, flash). Default: on in photos mode.")
@click.option("--dr-backgrounds/--no-dr-backgrounds", default=None,
              help="Randomise surroundings (rooms, streets, photo backdrops, plinths). Default: on in photos mode.")
@click.option("--dr-camera/--no-dr-camera", default=None,
              help="Randomise the camera (24-85 mm eq., portrait, roll, exposure, white balance, blur, noise, "
                   "JPEG). Default: on in photos mode.")
@click.option("--dr-occluders/--no-dr-occluders", default=None,
              help="Posts, barriers and visitors in front of the statue. Default: on in photos mode.")
@click.option("--dr-fraction", type=float, default=1.0, show_default=True,
              help="Photos mode: share of statues rendered with the randomisation on; the rest are plain.")
@click.option("--bust-fraction", type=float, default=0.0, show_default=True,
              help="Photos mode: share of views framed on the head and shoulders, from any side.")
@click.option("--labels", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Label schema file (default: the bundled heritage3d/core/labels.yaml).")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty OUT.")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="YAML file of SynthConfig fields (heritage3d.synth); options on the command line override it.")
@click.pass_context
def synth(ctx, out, mode, views, statues, size, seed, handheld, blur_fraction, moving_object, meshes, regions,
          scanned_fraction, only_meshes, exclude_meshes, backgrounds, dr_materials, dr_lighting, dr_backgrounds,
          dr_camera, dr_occluders, dr_fraction, bust_fraction, labels, overwrite, config_file):
    """Render a synthetic statue dataset into OUT: images/ and gt/ (cameras as a COLMAP
    model, z-depth, label maps, COCO annotations, labelled visible surface)."""
    from ..synth import SynthConfig, main

    if config_file is not None:
        base = _from_file(config_file)
        given = {p for p in ctx.params if ctx.get_parameter_source(p) == click.core.ParameterSource.COMMANDLINE}
        mode = mode if "mode" in given else base.mode

    photos = mode == "photos"
    w, h = parse_size(size or ("640x480" if photos else "800x600"))
    default_views = {"scene": 36, "photos": 4, "video": 300}[mode]
    conf = SynthConfig(mode=mode, views=views or default_views, statues=statues or (20 if photos else 1),
                       width=w, height=h, seed=seed, handheld=handheld, labels=labels,
                       blur_fraction=blur_fraction, moving_object=moving_object,
                       meshes=tuple(str(m) for m in meshes), regions=str(regions) if regions else None,
                       scanned_fraction=scanned_fraction, only_meshes=tuple(only_meshes),
                       exclude_meshes=tuple(exclude_meshes), backgrounds=tuple(str(b) for b in backgrounds),
                       dr_materials=dr_materials, dr_lighting=dr_lighting, dr_backgrounds=dr_backgrounds,
                       dr_camera=dr_camera, dr_occluders=dr_occluders, dr_fraction=dr_fraction,
                       bust_fraction=bust_fraction)
    if config_file is not None:  # the file's values, except where the command line gave one
        fields = {"size": ("width", "height")}
        keep = {f for p in given for f in fields.get(p, (p,))}
        conf = dataclasses.replace(base, **{f: getattr(conf, f) for f in keep if hasattr(conf, f)})
    path = main(conf, out, overwrite=overwrite)
    click.echo(f"wrote {path}")


def _from_file(path: Path):
    """SynthConfig from a --config file; its errors name the file."""
    from ..core.config import read_config_file
    from ..core.errors import InputError
    from ..synth import config_from_dict

    try:
        return config_from_dict(read_config_file(path))
    except (InputError, TypeError) as exc:
        raise InputError(f"{path}: {exc}") from None


@click.command("synth-preview", short_help="Check a scanned mesh's region file: a picture in part colours.")
@click.argument("region_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--mesh", type=click.Path(exists=True, path_type=Path), default=None,
              help="The mesh file, or the folder holding it (default: the region file's folder).")
@click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="PNG to write (default: beside the region file, <stem>.png).")
@click.option("--size", type=click.IntRange(64, 2048), default=360, show_default=True,
              help="Side of each of the four panels (front, left side, back, right side), pixels.")
@click.option("--labels", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Label schema file (default: the bundled heritage3d/core/labels.yaml).")
def synth_preview(region_file, mesh, out, size, labels):
    """Render REGION_FILE's mesh from the front, the statue's left side, the back and its
    right side, coloured by the label schema's palette (anatomical sides are the statue's own)."""
    from ..synth.preview import write_preview

    path = write_preview(region_file, mesh, out or region_file.with_suffix(".png"), labels, size)
    click.echo(f"wrote {path}")


COMMANDS = [synth, synth_preview]
