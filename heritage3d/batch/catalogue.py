"""The collection catalogue ``OUT/catalogue/``: Parquet tables over every finished statue.

Each finished statue writes its own files, once, so there is never more than one
writer per file (statues finish on different workers at the same time)::

    catalogue/views/<statue_id>.parquet     one row per registered view (SfM report)
    catalogue/parts/<statue_id>.parquet     statue_id + every column of WS/model/parts.parquet
    catalogue/statues/<statue_id>.parquet   one row: id, metadata, views, cloud size, runtime, masks hash

``statues`` is written last: a statue is in the catalogue when its ``statues`` file
exists. :func:`connect` opens the three tables as DuckDB views over the files, so
SQL sees one table each (``union_by_name``: statues with other metadata columns mix).
"""
from __future__ import annotations

import time
from pathlib import Path

from .. import __version__
from ..core.errors import InputError
from ..core.io import atomic_file, read_json
from ..core.labels import load_schema
from ..core.reruns import file_sha256
from ..core.workspace import Workspace

TABLES = ("statues", "parts", "views")


def catalogue_dir(out: Path) -> Path:
    return Path(out) / "catalogue"


def statue_file(out: Path, table: str, statue_id: str) -> Path:
    return catalogue_dir(out) / table / f"{statue_id}.parquet"


def catalogued(out: Path) -> set[str]:
    """Ids of the statues whose catalogue rows are complete."""
    d = catalogue_dir(out) / "statues"
    return {p.stem for p in d.glob("*.parquet")} if d.is_dir() else set()


def _write(df, path: Path) -> Path:
    with atomic_file(path) as tmp:
        df.to_parquet(tmp, index=False)
    return path


def write_statue(out: Path, statue, workspace: Path, masks: dict, runtime_s: float,
                 stage_seconds: dict) -> Path:
    """Write the three catalogue tables of one finished statue (``statues`` last);
    returns its ``statues`` file. ``masks``: {"kind": "segmenter"|"annotations", "path"}."""
    import pandas as pd

    from ..index import PART_COLUMNS

    ws = Workspace(workspace)
    if not (ws.model / "manifest.json").exists():
        raise InputError(f"{ws.model}: no indexed model (fuse did not finish)")
    manifest = read_json(ws.model / "manifest.json")  # not the points: the catalogue needs no cloud
    parts = pd.read_parquet(ws.model / "parts.parquet") if (ws.model / "parts.parquet").exists() \
        else pd.read_csv(ws.model / "parts.csv")
    parts = parts.reindex(columns=PART_COLUMNS)
    parts.insert(0, "statue_id", statue.statue_id)
    sfm = read_json(ws.sfm_report) if ws.sfm_report.exists() else {}
    views = pd.DataFrame([{"statue_id": statue.statue_id, "name": n, **{k: v for k, v in s.items()
                                                                          if k != "neighbors"}}
                          for n, s in sorted(sfm.get("views", {}).items())],
                         columns=["statue_id", "name", "reprojection_error_px", "observations",
                                  "mean_track_length", "depth_coverage"])
    totals = sfm.get("totals", {})
    named = parts[parts["part_id"] != 0]
    row = {"statue_id": statue.statue_id, **statue.metadata,
           "images": str(statue.images) if statue.images else None,
           "video": str(statue.video) if statue.video else None,
           "views": totals.get("images", len(manifest.get("views", []))),
           "views_registered": totals.get("registered", len(manifest.get("views", []))),
           "points": int(manifest.get("points", 0)),
           "parts": int(len(named)), "labels": ",".join(sorted(set(named["label"]))),
           "runtime_s": round(float(runtime_s), 2),
           **{f"seconds_{k}": round(float(v), 2) for k, v in stage_seconds.items()},
           "masks": masks["kind"], "masks_path": str(masks["path"]),
           "masks_sha256": file_sha256(masks["path"]) if masks["path"] and Path(masks["path"]).is_file()
           else None,
           "workspace": str(Path("statues") / statue.statue_id),
           "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "heritage3d": __version__}
    _write(views, statue_file(out, "views", statue.statue_id))
    _write(parts, statue_file(out, "parts", statue.statue_id))
    return _write(pd.DataFrame([row]), statue_file(out, "statues", statue.statue_id))


def connect(out: Path):
    """A DuckDB connection with the views ``statues``, ``parts`` and ``views`` over
    ``OUT/catalogue`` (a table no statue has written yet is an empty view)."""
    import duckdb

    cat = catalogue_dir(out)
    if not (cat / "statues").is_dir() or not any((cat / "statues").glob("*.parquet")):
        raise InputError(f"{cat}: no catalogue (no finished statue; run heritage3d batch first)")
    con = duckdb.connect()
    for table in TABLES:
        files = sorted((cat / table).glob("*.parquet")) if (cat / table).is_dir() else []
        # only statues whose `statues` row exists: a half-written statue stays out of every table
        done = catalogued(out)
        files = [str(f) for f in files if f.stem in done]
        if files:
            con.execute(f"CREATE VIEW {table} AS SELECT * FROM read_parquet({files!r}, union_by_name = true)")
        else:
            con.execute(f"CREATE VIEW {table} AS SELECT NULL::VARCHAR AS statue_id WHERE false")
    return con


def query(out: Path, sql: str):
    """Run ``sql`` over the catalogue; returns a pandas DataFrame. A SQL error is one
    line naming the catalogue."""
    import duckdb

    con = connect(out)
    try:
        return con.execute(sql).df()
    except duckdb.Error as exc:
        raise InputError(f"{catalogue_dir(out)}: SQL error: {str(exc).splitlines()[0]}") from None
    finally:
        con.close()


def summary(out: Path, labels: Path | None = None) -> dict:
    """Counts per label over the catalogue and the statues lacking each named part:
    {"statues": n, "labels": DataFrame(label, instances, statues, points), "missing":
    {label: [statue ids]}}. Named parts come from the label schema (default bundled)."""
    import pandas as pd

    con = connect(out)
    try:
        ids = [r[0] for r in con.execute("SELECT statue_id FROM statues ORDER BY statue_id").fetchall()]
        per = con.execute("""SELECT label, count(*) AS instances, count(DISTINCT statue_id) AS statues,
                             CAST(sum(points) AS BIGINT) AS points FROM parts GROUP BY label ORDER BY label""").df()
        have = con.execute("SELECT DISTINCT statue_id, label FROM parts WHERE part_id <> 0").fetchall()
    finally:
        con.close()
    names = load_schema(labels).part_names
    by_label = {}
    for sid, lab in have:
        by_label.setdefault(lab, set()).add(sid)
    missing = {lab: [s for s in ids if s not in by_label.get(lab, set())] for lab in names}
    per = pd.concat([per, pd.DataFrame([{"label": n, "instances": 0, "statues": 0, "points": 0}
                                        for n in names if n not in set(per["label"])])], ignore_index=True)
    return {"statues": len(ids), "labels": per, "missing": missing}


def format_summary(s: dict) -> str:
    lines = [f"{s['statues']} statue(s) in the catalogue", "",
             s["labels"].to_string(index=False), "", "statues lacking a part:"]
    for lab, ids in s["missing"].items():
        lines.append(f"  {lab}: {len(ids)}" + (f" ({', '.join(ids[:20])}{' ...' if len(ids) > 20 else ''})"
                                               if ids else ""))
    return "\n".join(lines)
