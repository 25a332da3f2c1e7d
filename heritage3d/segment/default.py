"""The default segmenter: what ``run`` uses without ``--model``, what ``make demo`` trains,
and what ``train --weights default`` fine-tunes from.

It is trained on first use, on synthetic museum photos (procedural statues, see
``photo_config``) with the CPU
recipe ``recipes/cpu_demo.yaml`` (package data), and cached under ``~/.cache/heritage3d``
(``$XDG_CACHE_HOME``). The cache key covers the recipe, the photo set, the label schema
and the heritage3d version, so a change to any of them trains a new one.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import yaml

from .. import __version__, logger
from ..core.labels import load_schema
from .config import TrainConfig

RECIPE = Path(__file__).with_name("recipes") / "cpu_demo.yaml"


def default_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "heritage3d"


def _key(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:12]


def photo_config():
    """The synthetic photo set the default segmenter trains on (``SynthConfig``): plain
    procedural statues in rooms, a quarter of the photos busts (so that its head pass
    tells a face from the back of a head). Scans and domain randomisation are left out:
    within the CPU budget they cost the plain scenes their parts (docs/notes/segment.md);
    train your own with ``synth --meshes ... --dr-fraction`` and ``train --weights default``
    when you need them."""
    from ..synth.config import SynthConfig

    return SynthConfig(mode="photos", statues=40, views=4, width=320, height=240, seed=1000, dr_fraction=0.0,
                       bust_fraction=0.25)


def render_is_current(out: Path) -> bool:
    """Whether ``out`` holds a complete render (synth writes atomically) of today's statues."""
    from ..synth import STATUE_VERSION

    record = Path(out) / "gt" / "scene.json"
    return record.exists() and json.loads(record.read_text()).get("statue_version") == STATUE_VERSION


def synth_once(conf, out: Path) -> Path:
    """Render ``conf`` into ``out`` unless :func:`render_is_current`."""
    from ..synth import main as synth

    if render_is_current(out):
        logger.info("reusing the render %s", out)
        return out
    return synth(conf, out, overwrite=True)


def fine_tune_conf(cfg: TrainConfig | dict | None, cache: Path | None = None) -> TrainConfig:
    """A train config with ``weights: default`` -> the same with the default segmenter's
    checkpoint (trained first if needed) and its recipe's architecture, which a fine-tune
    must keep (options the model's weights do not fix, such as ``image_size``, stay the
    caller's where they differ from train's defaults); other configs unchanged. Resolved
    here, not in train.main, because the default segmenter is itself trained by train.main
    (imports run one way)."""
    from .model import ARCH_OF_WEIGHTS, default_arch

    cfg = TrainConfig.from_dict(cfg)
    if cfg.weights != "default":
        return cfg
    recipe, defaults = yaml.safe_load(RECIPE.read_text()), TrainConfig()
    arch = {k: v for k, v in recipe.items() if k in {*default_arch, "image_size", "max_size"}
            and (k in ARCH_OF_WEIGHTS or getattr(cfg, k) == getattr(defaults, k))}
    return TrainConfig.from_dict({**cfg.to_dict(), **arch, "weights": str(segmenter(cache))})


def _unreadable(model: Path) -> str | None:
    """Why ``model`` is not a loadable checkpoint, or None when it is."""
    from ..core.errors import InputError
    from .model import load_checkpoint

    try:
        load_checkpoint(model)
    except InputError as exc:
        return str(exc).split(": ", 1)[-1]
    return None


def _run_dir(cache: Path) -> tuple[Path, dict, object, dict, tuple]:
    """The default segmenter's cache folder, with its recipe, photo set, schema and maker."""
    from ..synth import STATUE_VERSION

    recipe = yaml.safe_load(RECIPE.read_text())
    photos_conf = photo_config()
    schema = load_schema(recipe.get("labels")).to_dict()
    # threads and device change the speed of training, not the model
    made_by = (__version__, STATUE_VERSION)
    key = _key({k: v for k, v in recipe.items() if k not in ("threads", "device")}, asdict(photos_conf),
               schema, *made_by)
    return cache / f"segmenter-{key}", recipe, photos_conf, schema, made_by


def cached_segmenter(cache: Path | None = None) -> Path | None:
    """The default segmenter's ``model.pth`` when it is trained already, else None."""
    run = _run_dir(Path(cache) if cache else default_cache())[0]
    return run / "model.pth" if (run / "model.pth").exists() and not _unreadable(run / "model.pth") else None


def segmenter(cache: Path | None = None) -> Path:
    """Path of the default segmenter's ``model.pth``, trained (and cached) on first use."""
    from .train import main as train

    cache = Path(cache) if cache else default_cache()
    run, recipe, photos_conf, schema, made_by = _run_dir(cache)
    if (run / "model.pth").exists():
        broken = _unreadable(run / "model.pth")
        if not broken:
            logger.info("default segmenter: %s", run / "model.pth")
            return run / "model.pth"
        # a cache is ours to rebuild: a truncated copy (a full disk, a killed copy) is trained again
        logger.warning("default segmenter: the cached %s is unreadable (%s); training it again", run / "model.pth",
                       broken)
        shutil.rmtree(run)
    logger.warning("default segmenter: training it once (minutes on a CPU) into %s", run)
    photos = synth_once(photos_conf, cache / f"photos-{_key(asdict(photos_conf), schema, *made_by)}")
    tmp = cache / f".{run.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    train(recipe, photos / "images", photos / "train.json", tmp, val_annotations=photos / "val.json")
    tmp.rename(run)
    logger.warning("default segmenter: %s", run / "model.pth")
    return run / "model.pth"
