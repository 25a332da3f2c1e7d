"""FuseConfig: the index step's options are a section of the object, spelled beside
fuse's own in mappings and on the command line."""
from __future__ import annotations

import pytest

from heritage3d.core.errors import InputError
from heritage3d.fuse.config import FuseConfig
from heritage3d.index import IndexConfig


def test_index_options_go_to_the_section_flat_or_nested():
    flat = FuseConfig.from_dict({"meshes": False, "sor_std": 2.0, "part_share": 0.2})
    nested = FuseConfig.from_dict({"index": {"meshes": False, "sor_std": 2.0}, "part_share": 0.2})
    assert flat == nested and isinstance(flat.index, IndexConfig)
    assert flat.index.meshes is False and flat.index.sor_std == 2.0 and flat.part_share == 0.2
    assert FuseConfig.from_dict({"index": {"meshes": True}, "meshes": False}).index.meshes is False  # flat wins
    d = flat.to_dict()
    assert "index" not in d and d["meshes"] is False and d["part_share"] == 0.2
    assert FuseConfig.from_dict(d) == flat and FuseConfig.from_dict(flat) == flat
    assert not set(IndexConfig.option_names()) & set(FuseConfig.option_names())  # one home per key


def test_index_options_are_checked_and_misspelt_keys_refused():
    with pytest.raises(InputError, match="min_part_share"):
        FuseConfig.from_dict({"min_part_share": 1.5})
    with pytest.raises(InputError, match=r"unknown option\(s\) meshs"):
        FuseConfig.from_dict({"meshs": False})


def test_the_rerun_record_leaves_out_what_changes_only_speed():
    out = FuseConfig.outcome(FuseConfig(view_chunk=3).to_dict())
    assert "view_chunk" not in out and out["meshes"] is True
