"""The synth stage's typed config (no numpy import: the CLI builds its options from it at
start-up)."""
from __future__ import annotations

from typing import Literal

from ..core.config import Config, setting
from ..core.errors import InputError

MODE_DEFAULTS = {  # mode -> (views, statues, width, height) where the config leaves them None
    "scene": (36, 1, 800, 600), "photos": (4, 20, 640, 480), "video": (300, 1, 800, 600)}


def _randomised(doc: str):
    """A domain-randomisation switch (synth/randomise.py): None is on in photos mode only."""
    return setting(None, f"{doc} Default: on in photos mode.")


class SynthConfig(Config, name="synth"):
    """Options of ``heritage3d synth`` (the rendered set is a function of them and the seed)."""

    mode: Literal["scene", "photos", "video"] = setting(
        "scene", "scene: one statue, many views; photos: many statues, a few views each (COCO split); video: a "
                 "hand-held orbit with blurred, out-of-frame and redundant frames.")
    views: int | None = setting(None, "Views of the statue (scene, default 36), per statue (photos, default 4) or "
                                      "frames (video, default 300).")
    statues: int | None = setting(None, "Statues to render (photos mode, default 20).")
    width: int | None = setting(None, "Image width in pixels (default 800 scene/video, 640 photos).", cli=False)
    height: int | None = setting(None, "Image height in pixels (default 600 scene/video, 480 photos).", cli=False)
    seed: int = setting(0, "Random seed; same seed, same output.")
    handheld: bool = setting(False, "Hand-held jitter on the scene cameras.")
    val_fraction: float = setting(0.2, "Photos mode: share of statues held out for validation.", cli=False)
    surface_points: int = setting(200_000, "Statue surface samples tested for visibility to build gt/points.ply.",
                                  cli=False)
    labels: str | None = setting(None, "Label schema file (default: the bundled heritage3d/core/labels.yaml).")
    blur_fraction: float = setting(0.2, "Video mode: share of motion-blurred frames.")
    moving_object: bool = setting(False, "Video mode: a visitor walks through the background.")
    meshes: tuple[str, ...] = setting((), "Folder of scanned meshes (PLY/OBJ) with region files (repeatable or "
                                          "comma-separated), e.g. training/meshes.")
    regions: str | None = setting(None, "Folder of region files, searched after each mesh's own folder "
                                        "(default: annotations/meshes).")
    scanned_fraction: float | None = setting(None, "Photos mode: share of statues that are scans (default 0.5 with "
                                                   "--meshes).")
    only_meshes: tuple[str, ...] = setting((), "Use only this scan (mesh file stem; repeatable). Scene/video mode: "
                                               "the statue to render.", option="mesh")
    exclude_meshes: tuple[str, ...] = setting((), "Leave this scan out (repeatable): leave-one-statue-out training.",
                                              option="exclude_mesh")
    dr_materials: bool | None = _randomised("Randomise materials (marble, limestone, bronzes, terracotta, plaster).")
    dr_lighting: bool | None = _randomised("Randomise lighting (sun + sky, overcast, museum spots, flash).")
    dr_backgrounds: bool | None = _randomised("Randomise surroundings (rooms, streets, photo backdrops, plinths).")
    dr_camera: bool | None = _randomised("Randomise the camera (24-85 mm eq., portrait, roll, exposure, white "
                                         "balance, blur, noise, JPEG).")
    dr_occluders: bool | None = _randomised("Posts, barriers and visitors in front of the statue.")
    backgrounds: tuple[str, ...] = setting((), "Folder of non-statue photos used as backdrops (repeatable; needs "
                                               "background randomisation).")
    bust_fraction: float = setting(0.0, "Photos mode: share of views framed on the head and shoulders, from any "
                                        "side (a head the size segment's head pass sees).")
    dr_fraction: float = setting(1.0, "Photos mode: share of statues rendered with the randomisation on; the rest "
                                      "are plain.")

    def __post_init__(self):
        # the mode's defaults fill what is left None, so a config always says what it renders
        for name, value in zip(("views", "statues", "width", "height"), MODE_DEFAULTS.get(self.mode, ())):
            if getattr(self, name) is None:
                setattr(self, name, value)
        for name in ("meshes", "only_meshes", "exclude_meshes", "backgrounds"):
            value = getattr(self, name)
            setattr(self, name, (value,) if isinstance(value, str) else tuple(str(v) for v in value))

    def check(self):
        if self.mode == "scene" and self.views < 2:
            raise InputError(f"views must be at least 2 for a scene, got {self.views}")
        if self.views < 1 or self.statues < 1:
            raise InputError("views and statues must be positive")
        for name in ("blur_fraction", "dr_fraction", "bust_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"{name} must be between 0 and 1, got {getattr(self, name)}")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise InputError(f"size must be between 16x16 and 8192x8192, got {self.width}x{self.height}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise InputError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.scanned_fraction is not None and not 0.0 <= self.scanned_fraction <= 1.0:
            raise InputError(f"scanned_fraction must be between 0 and 1, got {self.scanned_fraction}")
        if (self.only_meshes or self.exclude_meshes or self.scanned_fraction) and not self.meshes:
            raise InputError("only_meshes (--mesh), exclude_meshes and scanned_fraction need meshes (--meshes DIR)")
        from .randomise import active

        if self.backgrounds and not active(self)["backgrounds"]:
            raise InputError("backgrounds needs background randomisation (on in photos mode, or dr_backgrounds)")
