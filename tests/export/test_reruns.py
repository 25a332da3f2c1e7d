"""``heritage3d export`` reruns through its record ``WS/exports/export.json``: the same
options keep the files, another option is refused in one line naming it."""
from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from heritage3d import __version__, export
from heritage3d.cli import main as cli
from heritage3d.core.errors import ChangedOptions


def test_changed_option_is_refused_and_overwrite_redoes(ws):
    export.main({"formats": ["ply"], "scale": 2.0}, ws)
    ply = ws / "exports" / "points.ply"
    stamp = ply.stat().st_mtime_ns
    rec = json.loads((ws / "exports" / "export.json").read_text())
    assert rec["stage"] == "export" and rec["version"] == __version__ and rec["config"]["scale"] == 2.0
    assert "formats" not in rec["config"] and rec["files"] == {"ply": ["exports/points.ply"]}
    r = CliRunner().invoke(cli, ["export", "-w", str(ws), "--format", "ply", "--scale", "2"])
    assert r.exit_code == 0 and ply.stat().st_mtime_ns == stamp, r.output
    with pytest.raises(ChangedOptions, match=r"scale \(2\.0 -> 3\.0\)"):
        export.main({"formats": ["ply"], "scale": 3.0}, ws)
    assert ply.stat().st_mtime_ns == stamp
    export.main({"formats": ["ply"], "scale": 3.0}, ws, overwrite=True)
    assert json.loads((ws / "exports" / "export.json").read_text())["config"]["scale"] == 3.0
