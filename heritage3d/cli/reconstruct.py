"""Command ``reconstruct``: photos -> calibrated cameras and filtered depth maps."""
from __future__ import annotations

from pathlib import Path

import click

from ..reconstruct.config import ReconstructConfig
from .options import configured, workspace_option

_PRINCIPAL = {"auto": "auto", "fixed": False, "refine": True}


@click.command("reconstruct", short_help="Photos -> calibrated cameras and filtered depth maps.")
@click.argument("images", type=click.Path(path_type=Path))
@workspace_option("Workspace folder (database.db, sparse/, dense/, report/). [required]", exists=False)
@click.option("--max-size", type=int, default=None,
              help="Longest image side in px for SIFT and dense stereo both (--max-image-size and "
                   "--dense-max-size, unless given).")
@click.option("--principal-point", type=click.Choice(list(_PRINCIPAL)), default=None,
              help="Principal point in the final bundle adjustment: auto (default) frees it only where that "
                   "clearly fits better, fixed keeps the image centre, refine always frees it (mapping too).")
@click.option("--camera-per-image", is_flag=True, help="One camera per photo (--no-single-camera).")
@click.option("--mask-background", is_flag=True,
              help="Drop keypoints off the statue: masks made from --masks (a segment folder, label maps or "
                   "binary masks), dilated by --mask-margin, written to WS/keypoint_masks/.")
@click.option("--masks", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Statue masks for --mask-background (default WS/segments).")
@click.option("--mask-margin", type=int, default=None,
              help="Dilation of the statue mask in px (default 20 %% of the image's longer side).")
@click.option("--overwrite", is_flag=True, help="Redo every stage.")
@configured(ReconstructConfig)
def reconstruct(images, workspace, max_size, principal_point, camera_per_image, mask_background, masks,
                mask_margin, overwrite, conf):
    """Structure from motion (pycolmap), undistortion and per-view dense depth maps of the
    photos in IMAGES, written into a COLMAP-compatible workspace; completed stages are
    skipped on a rerun. Prints the SfM/depth diagnostics at the end."""
    from ..core.errors import InputError
    from ..core.io import read_json
    from ..reconstruct import main
    from ..reconstruct.report import table

    given = click.get_current_context().get_parameter_source
    if max_size is not None:
        for key in ("max_image_size", "dense_max_size"):
            if given(f"opt__{key}") != click.core.ParameterSource.COMMANDLINE:
                conf[key] = max_size
    if principal_point is not None:
        conf["refine_principal_point"] = _PRINCIPAL[principal_point]
    if camera_per_image:
        conf["single_camera"] = False
    if mask_background:
        from ..capture.masks import statue_masks
        from ..core.workspace import Workspace

        if conf["mask_dir"]:
            raise InputError("give --mask-dir or --mask-background, not both")
        paths = Workspace(workspace)
        source = masks or paths.segments
        if not source.is_dir():
            raise InputError(f"{source}: no statue masks for --mask-background (run segment or give --masks)")
        conf["mask_dir"] = str(statue_masks(source, paths.keypoint_masks, mask_margin, images=Path(images),
                                            overwrite=True))
    ws = main(conf, images, workspace, overwrite=overwrite)
    click.echo(table(read_json(ws / "report" / "sfm.json")))
    click.echo(f"wrote {ws}")


COMMANDS = [reconstruct]
