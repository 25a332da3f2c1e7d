"""Options of ``heritage3d texture`` (:class:`TextureConfig`) and its face budgets."""
from __future__ import annotations

from typing import Literal

from ..core.config import Config, setting
from ..core.errors import InputError

BUDGETS = {"ar": (100_000, 2048), "archive": (None, 4096)}
MIN_FACES = 1000


class TextureConfig(Config, name="texture"):
    """Options of ``heritage3d texture``."""

    budget: str | int = setting("ar", "ar (~100 k faces, 2048 atlas), archive (full resolution, 4096 atlas) or a "
                                      "face count (>= 1000).")
    texture_size: int | None = setting(None, "Atlas side in pixels (default: from the budget).")
    views_per_face: int = setting(8, "Candidate views per face (the best by quality).")
    method: Literal["mrf", "best"] = setting(
        "mrf", "mrf: graph-cut view selection with seam levelling; best: best view per face, no levelling.")
    levelling: bool = setting(True, "Global seam levelling (off with --method best).")
    blending: bool = setting(True, "Local blending at seams (off with --method best).")
    images: str | None = setting(None, "The original photos (full resolution; used when their camera model has "
                                       "no distortion; default: the dense images).")
    masks: str = setting("auto", "Statue masks at the surface's outline, so no background pixel textures it: "
                                 "auto (WS/segments when it has probs/), off, or a segments folder.")
    mask_band: int = setting(12, "Masks count within this many photo px of the surface's outline in a view.",
                             cli=False)
    trim_quantile: float = setting(0.1, "Poisson vertices of the lowest density share (and far from the points) "
                                        "are removed.", cli=False)
    min_component: float = setting(0.01, "Surface pieces with fewer faces than this share are removed.", cli=False)
    poisson_depth: int | None = setting(None, "Poisson octree depth (default: one cell per fused voxel, 5..10).",
                                        cli=False)
    visibility_max_size: int = setting(1600, "Visibility is ray cast at most this many px per side.", cli=False)
    depth_tolerance: float = setting(0.02, "Relative: MVS depth this much nearer occludes the face.", cli=False)
    visibility_tolerance: float = setting(0.005, "Relative: the surface's own depth (+ 2 px of slant).", cli=False)
    min_share: float = setting(0.5, "A view must see this share of a face's 4 test points.", cli=False)
    min_cos: float = setting(0.1, "... at a viewing angle below ~84 degrees.", cli=False)
    level_mode: Literal["view", "vertex", "view+vertex"] = setting(
        "view", "Levelling: view (one colour gain per photo, from all its seams), vertex (an offset per seam "
                "vertex; costs detail where photos differ by texture, not exposure) or both.", cli=False)
    sharpness_weight: float = setting(0.5, "Exponent of relative sharpness in the view quality.", cli=False)
    smoothness: float = setting(3.0, "Potts weight per shared edge (data costs are in [0, 1]).", cli=False)
    level_smooth: float = setting(1.0, "Levelling: weight of offset differences along patch edges.", cli=False)
    level_blur_px: float = setting(1.0, "Levelling: Gaussian sigma of the photos sampled at vertices.", cli=False)
    level_robust: float = setting(0.0, "Levelling: drop seam pairs with steps > this x median (0 = keep).",
                                  cli=False)
    padding: int = setting(4, "Atlas texels between charts (and grown around them).", cli=False)
    label_neighbors: int = setting(8, "Model points voting for a face's part.", cli=False)

    def check(self):
        if self.views_per_face < 1:
            raise InputError(f"views_per_face must be >= 1, got {self.views_per_face}")
        budget(self.budget)  # a one-line error for a bad budget
        if not 64 <= self.atlas_size <= 16384:
            raise InputError(f"--texture-size must be 64..16384, got {self.atlas_size}")

    @property
    def faces(self) -> int | None:
        """The budget's target face count (None: full resolution)."""
        return budget(self.budget)[0]

    @property
    def atlas_size(self) -> int:
        """The atlas side in pixels: ``texture_size``, else the budget's."""
        return int(self.texture_size or budget(self.budget)[1])


def budget(value) -> tuple[int | None, int]:
    """(target faces or None for full resolution, atlas side) of a budget name or count."""
    if str(value) in BUDGETS:
        return BUDGETS[str(value)]
    try:
        faces = int(value)
    except (TypeError, ValueError):
        raise InputError(f"--budget must be ar, archive or a face count, got {value!r}") from None
    if faces < MIN_FACES:
        raise InputError(f"--budget {faces}: below the minimum of {MIN_FACES} faces")
    return faces, 2048 if faces <= 200_000 else 4096
