"""Command ``texture``: the indexed model -> textured, part-labelled GLB and OBJ."""
from __future__ import annotations

import click

from ..texture import TextureConfig
from .options import configured, workspace_option


@click.command("texture", short_help="Textured, part-labelled mesh (GLB, OBJ) from the indexed model.")
@workspace_option("Workspace with the indexed model (from fuse). [required]")
@click.option("--overwrite", is_flag=True, help="Replace a textured mesh made with other options or another model.")
@configured(TextureConfig)
def texture(workspace, overwrite, conf):
    """Write WS/exports/textured.glb, textured.obj/.mtl/.png and WS/report/texture.json
    (the report, and the record of the options and model the mesh was made from)."""
    from ..texture import main

    click.echo(f"wrote {main(conf, workspace, overwrite=overwrite)}")


COMMANDS = [texture]
