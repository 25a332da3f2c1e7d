"""``make demo`` / ``heritage3d demo OUT``: the main job on the bundled sample.

The sample is the synthetic statue scene of seed 0 (36 views, 800x600), rendered
on first use. Unless a segmenter is given, the default segmenter is used: trained once
on synthetic museum photos with the CPU recipe ``heritage3d/segment/recipes/cpu_demo.yaml``
and cached outside the repository (``~/.cache/heritage3d``, see ``segment/default.py``),
so later demos and ``heritage3d run`` without ``--model`` reuse it. Then
``heritage3d run`` (reconstruct -> segment -> fuse -> export) and ``evaluate``
against the scene's exact ground truth.
"""
from __future__ import annotations

from pathlib import Path

from . import logger
from .core.errors import ChangedOptions
from .segment import default
from .synth import SynthConfig

SCENE = SynthConfig(views=36, width=800, height=600, seed=0)


def main(out: Path, model: Path | None = None, cache: Path | None = None, conf=None) -> dict:
    """Run the demo into ``out`` (``scene/`` and ``workspace/``), with ``conf`` the run's
    options (a :class:`heritage3d.pipeline.RunConfig` or its mapping); returns the
    evaluation report."""
    from .evaluate import format_report, main as evaluate
    from .pipeline import run, summary

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    logger.info("demo -> %s (model=%s)", out, model)
    # a scene rendered anew (first demo, or the statues changed) makes the old workspace stale
    stale = not default.render_is_current(out / "scene")
    scene = default.synth_once(SCENE, out / "scene")
    model = Path(model) if model else default.segmenter(cache)
    print(f"segmenter: {model}")
    try:
        parts = run(scene / "images", out / "workspace", model=model, conf=conf, overwrite=stale)
    except ChangedOptions as exc:  # made by an earlier heritage3d: the demo owns its workspace
        logger.warning("demo: %s; recomputing it", exc)
        parts = run(scene / "images", out / "workspace", model=model, conf=conf, overwrite=True)
    report = evaluate(None, out / "workspace", scene / "gt")
    print("\nParts of the indexed model (workspace/model/parts.csv):")
    print(summary(parts))
    print("\nAgainst the scene's ground truth (workspace/report/evaluate.json):")
    print(format_report(report))
    from .texture import TextureConfig, main as texture  # textured, part-labelled mesh for AR (ar budget)
    tex = TextureConfig(images=str(scene / "images"))
    try:
        glb = texture(tex, out / "workspace")
    except ChangedOptions:  # the model was made anew: so is its texture
        glb = texture(tex, out / "workspace", overwrite=True)
    print(f"Textured mesh: {glb}")
    from .viewer import main as view  # last, so that it shows the textured mesh; rewritten each run
    print(f"\nViewer (open in a browser, no server needed): {view(None, out / 'workspace', overwrite=True)}")
    return report
